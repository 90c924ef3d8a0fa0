import os
import signal

import numba
import pytest

# Tests that start ROS nodes keep discovery on this host and use their own domain.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

# A test run started as a background job of a non-interactive shell (`pytest &`, nohup) inherits
# SIGINT ignored, and so would every process it starts: the tests that stop a launch or a node
# with Ctrl-C's SIGINT would wait on processes that never see it. A caught signal is reset to its
# default on exec, so catching it here gives every child the default (Python's KeyboardInterrupt).
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)



def pytest_collection_modifyitems(config, items):
    if config.getoption("-m"):
        return
    skip = pytest.mark.skip(reason="heavy statistical check: run with -m slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def threads():
    """Set numba's thread count for a test and restore it afterwards."""
    before = numba.get_num_threads()
    yield numba.set_num_threads
    numba.set_num_threads(before)


# ---- the real ros2 CLI and colcon, installed once per test session ---------------------------------
@pytest.fixture(scope="session")
def ros2_kit(tmp_path_factory):
    """The environment for the real Jazzy ros2 CLI (ros2cli, launch, launch_ros), installed from
    ../shared/tools/ros2-cli into a prefix of its own next to this interpreter's rclpy."""
    from tests.ros_cli import install_kit

    return install_kit(tmp_path_factory.mktemp("ros2-cli"))


@pytest.fixture(scope="session")
def colcon_workspace(tmp_path_factory, ros2_kit):
    """A colcon workspace with this package built and installed (colcon from PyPI, pinned in
    tests/colcon-requirements.txt, in a prefix of its own); yields its install/ folder."""
    from tests.ros_cli import build_workspace

    return build_workspace(tmp_path_factory.mktemp("colcon"), ros2_kit)
