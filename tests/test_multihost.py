"""A study across "hosts": network namespaces on this machine, joined by veth pairs to a bridge
in a namespace of their own. Each worker host runs one evaluate worker; the study, driven from
a third namespace with `--workers discover`, finds them across the links (DDS discovery on the
namespaces' own subnet, never a real network) and stores the units a local run stores.

The namespaces and links are made here and removed at the end; without root or iproute2 the
test is skipped, saying why."""
import json
import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from kilobot_sim.studies.runner import Local, StudyRunner, make_scale

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=30)


class Hosts:
    """Namespaces <tag>sw (a bridge) and <tag>h0.. (one veth each, 10.<a>.<b>.<k+1>/24)."""

    def __init__(self, count: int):
        self.tag = f"kb{os.getpid() % 100000}t"
        self.count = count
        self.made: list[str] = []
        self.procs: list[subprocess.Popen] = []
        octet = 200 + os.getpid() % 50
        self.net = f"10.{octet}.{os.getpid() % 250}"

    def ns(self, k) -> str:
        return f"{self.tag}{k}"

    def __enter__(self):
        sw = self.ns("sw")
        try:
            _ip("netns", "add", sw)
            self.made.append(sw)
            _ip("-n", sw, "link", "add", "br0", "type", "bridge")
            _ip("-n", sw, "link", "set", "br0", "up")
            for k in range(self.count):
                host = self.ns(f"h{k}")
                _ip("netns", "add", host)
                self.made.append(host)
                a, b = f"{self.tag}{k}a", f"{self.tag}{k}b"
                _ip("link", "add", a, "type", "veth", "peer", "name", b)
                _ip("link", "set", a, "netns", host)
                _ip("link", "set", b, "netns", sw)
                _ip("-n", sw, "link", "set", b, "master", "br0")
                _ip("-n", sw, "link", "set", b, "up")
                _ip("-n", host, "addr", "add", f"{self.net}.{k + 1}/24", "dev", a)
                _ip("-n", host, "link", "set", a, "up", "multicast", "on")
                _ip("-n", host, "link", "set", "lo", "up")
                # DDS discovery is multicast: route it over the host's one link
                _ip("-n", host, "route", "add", "224.0.0.0/4", "dev", a)
        except (subprocess.CalledProcessError, OSError) as exc:
            self.remove()
            reason = getattr(exc, "stderr", "") or str(exc)
            pytest.skip(f"cannot make network namespaces here: {reason.strip()}")
        return self

    def start(self, k, args, env, log):
        proc = subprocess.Popen(["ip", "netns", "exec", self.ns(f"h{k}"), sys.executable, *args],
                                env=env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
        self.procs.append(proc)
        return proc

    def remove(self):
        for proc in self.procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait(5)
        for name in reversed(self.made):
            _ip("netns", "del", name, check=False)  # takes its links with it
        self.made = []

    def __exit__(self, *exc):
        self.remove()
        return False


def test_a_study_on_one_host_uses_the_workers_on_two_others(tmp_path):
    if os.geteuid() != 0:
        pytest.skip("making network namespaces needs root")
    if shutil.which("ip") is None:
        pytest.skip("making network namespaces needs iproute2 (the `ip` command)")
    from kilobot_sim.nodes.processes import clean_fastdds_shm, fastdds_shm_files
    from tests.ros_graph import fresh_domain

    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain()), PYTHONUNBUFFERED="1",
               ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    before = fastdds_shm_files()
    names = []
    try:
        with Hosts(3) as hosts:
            for k in (1, 2):
                hosts.start(k, ["-m", "kilobot_sim.nodes.simulator", "--ros-args", "-p",
                                "lockstep:=false", "-r", f"__node:=host{k}_worker"], env,
                            open(tmp_path / f"host{k}.log", "w"))
            study = hosts.start(
                0, ["-m", "kilobot_sim.cli", "study", "lmcrw-sweep", "--scale", "tiny",
                    "--workers", "discover", "--world", "trial_length_s=120", "--no-progress",
                    "--verbose", "--results", str(tmp_path / "ros")],  # verbose: the node's log
                env, open(tmp_path / "study.log", "w"))
            deadline = time.monotonic() + 600
            while study.poll() is None:  # the process, not DDS: the study ends by itself
                assert time.monotonic() < deadline, "the study did not end"
                assert all(p.poll() is None for p in hosts.procs[:2]), "a worker died"
                time.sleep(0.2)
            log = (tmp_path / "study.log").read_text()
            assert study.returncode == 0, log[-2000:]
            names = sorted(set(re.findall(r"worker (/\S+) discovered", log)))
    finally:
        clean_fastdds_shm(before)
    assert names == ["/host1_worker", "/host2_worker"]  # both found across the links
    local = StudyRunner(tmp_path / "local", make_scale("tiny", {}), "tiny", "argos", 1, Local(),
                        progress=False, overrides={"trial_length_s": 120.0})
    local.lmcrw_sweep()
    ros = sqlite3.connect(tmp_path / "ros" / "results.sqlite").execute(
        "SELECT key, result FROM units").fetchall()
    assert {k: json.loads(r)["first_passage_steps"] for k, r in ros} == {
        u["key"]: u["result"]["first_passage_steps"] for u in local.store.units("lmcrw-sweep")}
