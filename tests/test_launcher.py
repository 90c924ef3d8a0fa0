"""The launcher's process group without ROS: children that ignore a stop, or are stopped
(SIGSTOP), still end, both when the launcher stops them and when it is SIGKILLed."""
import os
import signal
import subprocess
import sys
import time

import pytest

from kilobot_sim.nodes import guardian
from kilobot_sim.nodes.launcher import ProcessGroup

CHILD = "tests.stubborn_child"


def _env():
    return {**os.environ, "PYTHONUNBUFFERED": "1"}


def _wait_ready(log_paths, procs=(), timeout=60.0):
    deadline = time.monotonic() + timeout
    while not all(p.is_file() and "ready" in p.read_text() for p in log_paths):
        assert time.monotonic() < deadline and all(p.poll() is None for p in procs)
        time.sleep(0.05)  # the children's start, read from their logs


def _wait_gone(pids, timeout):
    deadline = time.monotonic() + timeout
    while any(guardian.alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)  # their exit, not a guess at how long it takes
    return [p for p in pids if guardian.alive(p)]


def _kill_all(pids):
    for pid in pids:
        if guardian.alive(pid):
            os.kill(pid, signal.SIGKILL)


def test_stop_kills_children_that_ignore_it_or_are_stopped(tmp_path):
    group = ProcessGroup(_env(), tmp_path, grace_s=1.0)
    stubborn = group.start("stubborn", CHILD, ["ignore"])
    stopped_stubborn = group.start("stopped_stubborn", CHILD, ["ignore"])
    stopped = group.start("stopped", CHILD, [])
    plain = group.start("plain", CHILD, [])
    try:
        _wait_ready([tmp_path / f"{n}.log" for n in ("stubborn", "stopped_stubborn", "stopped",
                                                      "plain")], group.procs)
        os.kill(stopped_stubborn.pid, signal.SIGSTOP)
        os.kill(stopped.pid, signal.SIGSTOP)
        guard = group.guardian.pid
        group.stop()
    finally:
        _kill_all([p.pid for p in group.procs])
    assert stubborn.returncode == -signal.SIGKILL
    assert stopped_stubborn.returncode == -signal.SIGKILL
    assert stopped.returncode == -signal.SIGTERM  # resumed, it acted on the SIGTERM
    assert plain.returncode == -signal.SIGTERM
    assert _wait_gone([guard], 10) == []  # told that none is left, the guardian ended too
    group.failed()
    assert group.guardian is None  # asking after the stop starts no new guardian


LAUNCHER = """
import os, sys
from pathlib import Path
from kilobot_sim.nodes.launcher import ProcessGroup
group = ProcessGroup(dict(os.environ), Path(sys.argv[1]), grace_s=2.0)
for name, args in (("a", ["ignore"]), ("b", []), ("c", ["ignore"]), ("d", [])):
    group.start(name, "tests.stubborn_child", args)
print(" ".join(str(p.pid) for p in group.procs), flush=True)
sys.stdin.read()
"""


@pytest.mark.parametrize("stop_children", [False, True])
def test_a_sigkilled_launcher_leaves_no_child_even_a_stopped_one(tmp_path, stop_children):
    """Before, a stopped child kept the SIGTERM of its parent's death pending, for good."""
    launcher = subprocess.Popen([sys.executable, "-c", LAUNCHER, str(tmp_path)], env=_env(),
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    children = []
    try:
        children = [int(p) for p in launcher.stdout.readline().split()]
        assert len(children) == 4, launcher.wait(30)
        _wait_ready([tmp_path / f"{n}.log" for n in "abcd"])
        if stop_children:
            for pid in children[:2]:  # one that ignores SIGTERM, one that would act on it
                os.kill(pid, signal.SIGSTOP)
        launcher.kill()
        launcher.wait(10)
        survivors = _wait_gone(children, 2.0 + 10)
    finally:
        _kill_all(children)
        launcher.stdin.close()
        launcher.stdout.close()
    assert survivors == []


def test_the_guardian_forgets_reaped_children_and_skips_other_lines():
    assert guardian.read_groups(["+10\n", "+11\n", "-10\n", "junk\n", "+x\n", "-99\n",
                                 "+12"]) == [11, 12]
