"""The ROS 2 shells: thin nodes around the model (simulator, controller, evaluator, GA driver,
worker), the worker pool, the launcher, and `launch_files` (what the package's launch files
share; it alone needs the `launch` packages). They may import rclpy and msg_tools; the model never imports them.

Each node module runs as `python -m <module>` (what the launcher starts) and as the executable of
the same name under lib/kilobot_swarm/ (what `ros2 run kilobot_swarm <name>` starts).
"""
SIMULATOR = "kilobot_sim.nodes.simulator"
CONTROLLER = "kilobot_sim.nodes.controller"
EVALUATOR = "kilobot_sim.nodes.evaluator"
GA_DRIVER = "kilobot_sim.nodes.ga_driver"
WORKER = "kilobot_sim.nodes.worker"


def steady_clock():
    """rclpy's steady clock: a timer on it runs in wall time whatever use_sim_time says (the
    nodes' timers are wall-time duties: fsync, refits, heartbeats)."""
    from rclpy.clock import Clock, ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)


def spin_in_background(executor, name: str):
    """Spin `executor` on a daemon thread of its own (a helper node kept off a node's main
    executor); the thread ends quietly when the context shuts down under it."""
    import threading

    def spin() -> None:
        try:
            executor.spin()
        except Exception:  # noqa: BLE001 - the context shut down under it: the process is ending
            pass

    thread = threading.Thread(target=spin, name=name, daemon=True)
    thread.start()
    return thread


def node_options(prog: str, description: str, argv: list[str], add_options=None):
    """A node's own command-line options (those outside --ros-args): --help, --version and
    whatever add_options(parser) adds. Exits for --help and --version, 2 for a bad option."""
    import argparse

    import rclpy.utilities

    from kilobot_sim._version import VERSION

    parser = argparse.ArgumentParser(
        prog=prog, description=description,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        epilog="ROS arguments follow --ros-args, e.g. --ros-args --params-file "
               "config/nodes.yaml -p key:=value -r __ns:=/arena_a")
    parser.add_argument("--version", action="version", version=f"%(prog)s {VERSION}")
    if add_options is not None:
        add_options(parser)
    return parser.parse_args(rclpy.utilities.remove_ros_args(argv)[1:])


def note_interrupts() -> list:
    """Ctrl-C as Python's default does it (KeyboardInterrupt), but noted in the list returned.
    Installed before rclpy.init, which chains its own handler to it. A KeyboardInterrupt raised
    while rclpy's C++ code calls back into Python (creating a message it takes) comes out as a
    RuntimeError, with the context not yet shut down; the note tells that apart from a fault."""
    import signal
    import threading

    noted: list = []
    if threading.current_thread() is not threading.main_thread():
        return noted  # only the main thread may set handlers; Python's default stays

    def on_interrupt(signum, frame):
        noted.append(signum)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, on_interrupt)
    # SIGHUP (a closed terminal) stops a node as Ctrl-C does: rclpy shuts down cleanly and
    # Fast DDS removes its shared memory (the default action left it behind)
    signal.signal(signal.SIGHUP, on_interrupt)
    return noted


def ignore_further_interrupts() -> None:
    """For a node's last cleanup: Ctrl-C in a terminal reaches every process of the group and
    ros2 launch then sends its own SIGINT, which must not break the cleanup with a traceback."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)


def parameter_type_error(prog: str, exc: Exception) -> int:
    """One line for a parameter override of the wrong type (-p trial_length_s:=60 for a
    floating-point parameter), exit code 2, no traceback."""
    import sys

    hint = ""
    if "DOUBLE" in str(exc):
        hint = " (a floating-point parameter needs a decimal point, e.g. 60.0)"
    sys.stderr.write(f"{prog}: error: {exc}{hint}\n")
    return 2


def run_node(prog: str, description: str, body, args=None, add_options=None, stopped: int = 0,
             one_line_errors: tuple = ()) -> int:
    """Every node's main(): its own options, rclpy.init, body(opts, cleanup) -> exit code (None
    is 0), and the same ending for all. A ConfigError or a parameter of the wrong type is one
    line and exit 2; an exception in one_line_errors, or kilobot_interfaces missing (the typed
    topics' messages, contract.InterfacesMissing), is one line and exit 1; Ctrl-C, SIGTERM, or
    the context shut down under a call is a clean stop (exit `stopped`). The body appends
    callables to `cleanup` (its nodes' destroy_node); they run last to first."""
    import os
    import sys

    import rclpy
    from rclpy.exceptions import InvalidParameterTypeException
    from rclpy.executors import ExternalShutdownException

    from kilobot_sim.config import ConfigError
    from msg_tools.contract import InterfacesMissing

    from kilobot_sim.nodes.processes import fastdds_profiles

    argv = sys.argv if args is None else args
    opts = node_options(prog, description, argv, add_options)
    interrupted = note_interrupts()
    fastdds_profiles(os.environ)  # read by Fast DDS when rclpy.init makes the participant
    rclpy.init(args=argv)
    cleanup: list = []
    try:
        rc = body(opts, cleanup)
        return 0 if rc is None else rc
    except InvalidParameterTypeException as exc:
        return parameter_type_error(prog, exc)
    except ConfigError as exc:
        sys.stderr.write(f"{prog}: error: {exc}\n")
        return 2
    except (InterfacesMissing, *one_line_errors) as exc:
        if interrupted or not rclpy.ok():  # Ctrl-C or SIGTERM stopped the node under a call
            return stopped
        sys.stderr.write(f"{prog}: error: {exc}\n")
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        return stopped
    except Exception:
        if rclpy.ok() and not interrupted:
            raise
        # Ctrl-C or SIGTERM shut the context down under a call (a publish, a wait), or Ctrl-C
        # came inside one of rclpy's own calls, which turns its KeyboardInterrupt into a
        # RuntimeError (pybind11: "Unable to convert call argument"): a clean stop
        return stopped
    finally:
        ignore_further_interrupts()
        for done in reversed(cleanup):
            done()
        if rclpy.ok():
            rclpy.shutdown()
