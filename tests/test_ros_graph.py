"""The node graph over DDS: lockstep equals the batch engine, failures are named, bad requests
are refused, the evaluator's log survives a restart. Each test has its own ROS domain and
localhost-only discovery, and ends every process it starts."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from kilobot_controllers.specs import LMCRWSpec, rbn_spec
from kilobot_sim import nodes as N
from kilobot_sim.config import load_profile
from kilobot_sim.engine import simulate
from tests.ros_graph import (call, collect_events, listener, node_processes,
                              set_string_parameter, spin_until)

SIM = N.SIMULATOR
CTRL = N.CONTROLLER


def ros_args(**params):
    out = ["--ros-args"]
    for k, v in params.items():
        out += ["-p", f"{k}:={json.dumps(v) if isinstance(v, (list, bool)) else v}"]
    return out


@pytest.mark.parametrize("profile, controller", [("paper", "lmcrw"), ("argos", "rbn")])
def test_lockstep_trial_with_20_controller_nodes_equals_the_batch_engine(tmp_path, profile,
                                                                         controller):
    seconds = 120.0
    ctrl = {"controller": controller, "profile": profile, "rho": 0.75, "alpha": 1.8,
            "nodes": 20, "network_seed": 3}
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        events = collect_events(node)
        procs = [nodes.start("ctrl_a", CTRL, "--robots", "0-9", *ros_args(**ctrl)),
                 nodes.start("ctrl_b", CTRL, "--robots", "10-19", *ros_args(**ctrl)),
                 nodes.start("sim", SIM, *ros_args(profile=profile, trial_length_s=seconds, seed=7,
                                                   evaluation=2, first_trial=3, trials=1))]
        assert spin_until(ex, lambda: any(e["event"] == "end" for e in events), 300, procs)
    end = next(e for e in events if e["event"] == "end")
    assert end["status"] == "completed" and end["trial"] == 3
    cfg = load_profile(profile, trial_length_s=seconds)
    spec = LMCRWSpec(0.75, 1.8) if controller == "lmcrw" else rbn_spec(20, 3)
    batch = simulate(cfg, spec, 7, [3], evaluation=2)
    assert np.array_equal(end["first_passage_steps"], batch.first_passage_steps[0])
    assert (batch.first_passage_steps[0] >= 0).any()  # the short trial still records hits
    assert np.array_equal(np.array(end["final_poses"]), batch.final_poses[0])


def test_a_killed_controller_fails_the_trial_and_is_named(tmp_path):
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        events = collect_events(node)
        ctrl = ros_args(controller="lmcrw", profile="paper")
        keep = nodes.start("ctrl_a", CTRL, "--robots", "0-9,11-19", *ctrl)
        doomed = nodes.start("ctrl_b", CTRL, "--robots", "10", *ctrl)
        sim = nodes.start("sim", SIM, *ros_args(profile="paper", seed=1, trials=1,
                                                reply_timeout_s=1.5))
        assert spin_until(ex, lambda: any(e["event"] == "start" for e in events), 120,
                          [keep, doomed, sim])
        nodes.stop(doomed, signal.SIGKILL)
        t0 = time.monotonic()
        assert spin_until(ex, lambda: any(e["event"] == "end" for e in events), 30)
        waited = time.monotonic() - t0
    end = next(e for e in events if e["event"] == "end")
    assert end["status"] == "failed" and end["failed_robots"] == ["kilobot_10"]
    assert waited < 1.5 + 10
    assert "kilobot_10" in sim.log_path.read_text()


def test_stop_robot_option_continues_without_the_dead_robot(tmp_path):
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        events = collect_events(node)
        ctrl = ros_args(controller="lmcrw", profile="argos")
        keep = nodes.start("ctrl_a", CTRL, "--robots", "1-19", *ctrl)
        doomed = nodes.start("ctrl_b", CTRL, "--robots", "0", *ctrl)
        sim = nodes.start("sim", SIM, *ros_args(profile="argos", trial_length_s=400.0, trials=1,
                                                reply_timeout_s=1.0, on_timeout="stop_robot"))
        assert spin_until(ex, lambda: any(e["event"] == "start" for e in events), 120,
                          [keep, doomed, sim])
        nodes.stop(doomed, signal.SIGKILL)
        assert spin_until(ex, lambda: any(e["event"] == "end" for e in events), 120)
    end = next(e for e in events if e["event"] == "end")
    assert end["status"] == "completed" and end["stopped_robots"] == ["kilobot_0"]
    assert end["steps_done"] == 4000


def test_bad_evaluate_requests_are_refused_and_the_worker_keeps_serving(tmp_path):
    from msg_tools import contract as C
    from msg_tools.evaluate import parse_result, request_text

    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        nodes.start("worker", SIM, *ros_args(lockstep=False), "-r", "__node:=worker_1")
        bad = [
            (request_text("a", {"name": "ppo"}, seed=1, trials=5), "controller.name"),
            (request_text("b", {"name": "bn", "genome": [0] * 779}, seed=1, trials=5), "genome"),
            (request_text("c", {"name": "lmcrw", "rho": 0.5, "alpha": 1.5}, seed=1,
                          trials=10**9), "trials"),
            ("{not json", "JSON"),
        ]
        for text, word in bad:
            result = set_string_parameter(node, ex, "worker_1", C.PARAM_EVALUATE_REQUEST, text)
            assert not result.successful and word in result.reason
        good = request_text("d", {"name": "lmcrw", "rho": 0.75, "alpha": 1.8}, seed=4, trials=3,
                            overrides={"trial_length_s": 60.0})
        assert set_string_parameter(node, ex, "worker_1", C.PARAM_EVALUATE_REQUEST, good).successful
        reply = call(node, ex, C.EvaluateSrv, "/worker_1/evaluate", C.EvaluateSrv.Request(), 300)
    assert reply.success
    result = parse_result(reply.message)
    batch = simulate(load_profile("paper", trial_length_s=60.0), LMCRWSpec(0.75, 1.8), 4, 3)
    assert result["job"] == "d"
    assert np.array_equal(result["first_passage_steps"], batch.first_passage_steps)


def test_evaluator_log_survives_a_restart(tmp_path):
    from msg_tools import contract as C

    log = tmp_path / "log.jsonl"
    ends = [C.trial_event("end", trial=t, seed=1, evaluation=0, status="completed", robots=2,
                          n_steps=100, step_s=1.0, first_passage_steps=[10 * (t + 1), -1])
            for t in range(3)]
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        events_pub = node.create_publisher(C.EventMsg, C.TOPIC_TRIAL_EVENTS, C.latched_qos())
        summaries = []
        node.create_subscription(C.SummaryMsg, C.TOPIC_SUMMARY,
                                 lambda m: summaries.append(json.loads(m.data)), C.latched_qos())
        ev = nodes.start("evaluator", N.EVALUATOR, *ros_args(log_path=str(log)))
        assert spin_until(ex, lambda: events_pub.get_subscription_count() > 0, 60, [ev])
        for end in ends[:2]:
            events_pub.publish(C.json_msg(end))
        assert spin_until(ex, lambda: summaries and summaries[-1]["trials"] == 2, 60, [ev])
        nodes.stop(ev, signal.SIGKILL)  # a crash
        node.destroy_publisher(events_pub)
        summaries.clear()
        ev2 = nodes.start("evaluator2", N.EVALUATOR, *ros_args(log_path=str(log)))
        # the restarted evaluator announces what it read back from its log
        assert spin_until(ex, lambda: summaries and summaries[-1]["trials"] == 2, 60, [ev2])
        reply = call(node, ex, C.SummarySrv, C.SERVICE_SUMMARY, C.SummarySrv.Request())
        assert json.loads(reply.message)["trials"] == 2
        events_pub = node.create_publisher(C.EventMsg, C.TOPIC_TRIAL_EVENTS, C.latched_qos())
        assert spin_until(ex, lambda: events_pub.get_subscription_count() > 0, 60, [ev2])
        events_pub.publish(C.json_msg(ends[2]))
        summaries.clear()
        assert spin_until(ex, lambda: summaries and summaries[-1]["trials"] == 3, 60, [ev2])
    assert summaries[-1]["n"] == 6 and summaries[-1]["fraction_found"] == 0.5


GA = dict(nodes=6, population=6, trials_per_individual=2, seed=3, generations=2,
          profile="argos", trial_length_s=120.0)


def run_driver(nodes, tmp_path, name, workers, kill_one=False, **extra):
    started = [nodes.start(f"{name}_worker{w}", SIM, *ros_args(lockstep=False), "-r",
                           f"__node:={name}_worker_{w}") for w in range(workers)]
    checkpoint = tmp_path / f"{name}.jsonl"
    driver = nodes.start(f"{name}_driver", N.GA_DRIVER,
                         *ros_args(checkpoint=str(checkpoint), **{**GA, **extra}))
    if kill_one:
        # once generation 0 is done both workers are busy with generation 1's jobs
        deadline = time.monotonic() + 120
        while "generation 0:" not in driver.log_path.read_text() and time.monotonic() < deadline:
            time.sleep(0.02)  # polling the driver's own log, not waiting for DDS
        nodes.stop(started[-1], signal.SIGKILL)
    driver.wait(300)
    for w in started:
        nodes.stop(w)
    assert driver.returncode == 0, driver.log_path.read_text()[-3000:]
    lines = checkpoint.read_text().splitlines()[1:]
    return [json.loads(line) for line in lines], driver.log_path.read_text()


def test_ga_driver_gives_the_same_generations_with_one_or_two_workers(tmp_path):
    from kilobot_sim.evolution import Evolution, EvolutionSettings, evaluate_locally

    with node_processes(tmp_path) as nodes:
        one, _ = run_driver(nodes, tmp_path, "one", 1)
        two, out = run_driver(nodes, tmp_path, "two", 2)
    assert [g["t_f"] for g in one] == [g["t_f"] for g in two]
    assert "generation 1: best t_f" in out
    # and the same as evolving without DDS on the batch engine
    settings = EvolutionSettings(nodes=6, population=6, trials_per_individual=2, seed=3)
    ev = Evolution(settings)
    cfg = load_profile("argos", trial_length_s=120.0)
    for _ in range(2):
        ev.tell(*evaluate_locally(cfg, ev.ask()))
    assert [h["t_f"] for h in ev.history] == [g["t_f"] for g in one]


def test_ga_driver_survives_a_killed_worker(tmp_path):
    slow = dict(profile="paper", trial_length_s=3000.0, trials_per_individual=8)
    with node_processes(tmp_path) as nodes:
        ref, _ = run_driver(nodes, tmp_path, "ref", 1, **slow)
        got, out = run_driver(nodes, tmp_path, "kill", 2, kill_one=True, job_timeout_s=5.0, **slow)
    assert [g["t_f"] for g in got] == [g["t_f"] for g in ref]
    assert "did not answer job" in out and "re-sending" in out


def _parent(pid: int) -> int:
    try:
        return int(open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return -1


def _children_cmdlines(pid: int) -> list[str]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()
                if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(open(f"/proc/{entry}/cmdline").read().replace("\0", " "))
            except (OSError, ValueError, IndexError):
                continue
    return out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_launch_leaves_no_process_and_no_shared_memory(tmp_path, sig):
    from msg_tools.contract import fastdds_shm_files
    from tests.ros_graph import fresh_domain, ros_env

    before = fastdds_shm_files()
    launch = subprocess.Popen([sys.executable, "-m", "kilobot_sim.cli", "launch", "swarm",
                               "--robots", "20", "--processes", "2", "--no-progress",
                               "--log", str(tmp_path / "log.jsonl")],
                              env=ros_env(fresh_domain()), stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 120
    while not any(N.SIMULATOR in c for c in _children_cmdlines(launch.pid)):
        assert time.monotonic() < deadline and launch.poll() is None
        time.sleep(0.1)  # polling the process table, not waiting for DDS
    # the launcher's own node processes (not those of other test runs on the machine)
    children = [int(e) for e in os.listdir("/proc") if e.isdigit() and _parent(int(e)) == launch.pid
                and "kilobot_sim." in open(f"/proc/{e}/cmdline").read()]
    assert len(children) >= 3  # evaluator, controllers, simulator
    launch.send_signal(sig)
    out, _ = launch.communicate(timeout=60)
    assert launch.returncode == 130 and "stopping every node" in out
    for pid in children:
        assert not os.path.exists(f"/proc/{pid}") or "zombie" in open(f"/proc/{pid}/status").read().lower()
    assert _orphan_shm_files(before) == set()


def _orphan_shm_files(before: set[str]) -> set[str]:
    """Fast DDS segments new since `before` that no live process maps (segments of other test
    runs on the machine are mapped by their live processes)."""
    from msg_tools.contract import _mapped_shm_files, fastdds_shm_files

    used = _mapped_shm_files()

    def owned(name):
        base = name[4:] if name.startswith("sem.") else name
        base = base.removesuffix("_mutex")
        return name in used or base in used or base.removesuffix("_el") in used

    return {n for n in fastdds_shm_files() - before if not owned(n)}
