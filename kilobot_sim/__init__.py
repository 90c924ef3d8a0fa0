"""The model: config, world kernels, batch engine, random streams, survival analysis, run folders
and the GA core, at the top of this package; it imports numpy, numba and scipy, never rclpy or
msg_tools. The ROS shells live in `nodes/`, the studies in `studies/`; `cli` dispatches to them.
"""
import hashlib
import os
import signal
import sys
from pathlib import Path

#: what this package's commands and nodes are started as (python -m, console scripts, ros2 run)
_STARTED_AS = ("-m", "simulator", "controller", "evaluator", "ga_driver")


def _interrupted_while_starting(signum, frame):
    sys.stderr.write("interrupted while starting\n")
    sys.stderr.flush()
    os._exit(130)


def _quiet_start_up() -> None:
    """Ctrl-C while a command or node of this package is still importing (seconds of numba,
    scipy and rclpy) ends it with one line, not a traceback; its main() then puts Python's own
    handler back (end_quiet_start_up). A process that ignores SIGINT keeps ignoring it."""
    import threading

    name = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    if not (name in _STARTED_AS or name.startswith("kilobot-")):
        return
    if (threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
        signal.signal(signal.SIGINT, _interrupted_while_starting)


def end_quiet_start_up() -> None:
    """Python's own Ctrl-C (KeyboardInterrupt) again, once a main() has started."""
    import threading

    if (threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGINT) is _interrupted_while_starting):
        signal.signal(signal.SIGINT, signal.default_int_handler)


_quiet_start_up()

import numba  # noqa: E402 - after the start-up handler: the import takes seconds

_HERE = Path(__file__).resolve().parent
#: the files whose numba kernels call one another. numba's on-disk cache checks only the file of
#: the function it loads, so a kernel that inlines an edited callee from another file would load
#: stale code; keying the cache folder by all of them makes any edit or upgrade recompile.
KERNEL_FILES = (_HERE / "rng.py", _HERE / "world.py", _HERE / "engine.py",
                _HERE.parent / "kilobot_controllers" / "kernels.py",
                _HERE.parent / "kilobot_controllers" / "boolean_network.py")


def kernel_cache_dir() -> str:
    digest = hashlib.sha256()
    for path in KERNEL_FILES:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "kilobot_swarm")
    return os.path.join(base, f"numba-{numba.__version__}-{digest.hexdigest()[:16]}")


KERNEL_CACHE_DIR = kernel_cache_dir()


def kernel(borrows: bool = False, **options):
    """numba.njit for the project's kernels: cached in KERNEL_CACHE_DIR, numpy error model.

    borrows=True is for a small kernel on the hot path that allocates nothing and only reads
    and writes arrays its caller holds: numba then emits no reference counting for it. Without
    it, every array argument of every call costs an atomic increment and decrement, which made
    up 8% of a trial's time in the controller ticks alone (11 array arguments each).

    numba picks a function's cache folder when it is decorated; the user's own setting is put
    back at once, so other numba code in the process keeps its cache where it was.
    """
    def decorate(function):
        users = numba.config.CACHE_DIR
        numba.config.CACHE_DIR = KERNEL_CACHE_DIR
        try:
            if borrows:
                options["_nrt"] = False
            return numba.njit(cache=True, error_model="numpy", **options)(function)
        finally:
            numba.config.CACHE_DIR = users

    return decorate
