"""The model: config, world kernels, batch engine, random streams, survival analysis, run folders
and the GA core, at the top of this package; it imports numpy, numba and scipy, never rclpy or
msg_tools. The ROS shells live in `nodes/`, the studies in `studies/`; the command line,
`commands/`, sits on top of them all.
"""
import os
import signal
import sys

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

# after the start-up handler: importing numba takes seconds
from kilobot_controllers.base import (  # noqa: E402, F401 - re-exported
    KERNEL_CACHE_DIR, KERNEL_FILES, kernel, kernel_cache_dir)
