import os
import signal

import numba
import pytest

# Tests that start ROS nodes keep discovery on this host (each uses its own domain) and the
# package's Fast DDS profiles, as its nodes do (the tests' own servers answer too): the
# environment the launcher gives its children.
from kilobot_sim.nodes.processes import dds_environment  # noqa: E402

os.environ.update(dds_environment(os.environ))

# A test run started as a background job of a non-interactive shell (`pytest &`, nohup) inherits
# SIGINT ignored, and so would every process it starts: the tests that stop a launch or a node
# with Ctrl-C's SIGINT would wait on processes that never see it. A caught signal is reset to its
# default on exec, so catching it here gives every child the default (Python's KeyboardInterrupt).
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)



# The test layers. The README's command (no -m) runs the model and protocol suite; .ci/run then
# runs the marked layers: -m "ros or packaging or multihost", then -m slow.
LAYERS = {
    "ros": "starts ROS nodes over DDS",
    "packaging": "builds a venv, a colcon workspace or a prefix install, or installs the ros2 CLI kit",
    "multihost": "runs hosts in network namespaces",
    "slow": "heavy statistical check",
}
#: modules whose every test belongs to one layer
MODULE_LAYERS = {"test_ros_graph": "ros", "test_ros_names": "ros", "test_ros_cli": "packaging",
                 "test_multihost": "multihost"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        layer = MODULE_LAYERS.get(item.module.__name__.rpartition(".")[2])
        if layer:
            item.add_marker(getattr(pytest.mark, layer))
    if config.getoption("-m"):
        return
    for item in items:
        for layer, what in LAYERS.items():
            if layer in item.keywords:
                item.add_marker(pytest.mark.skip(reason=f"{what}: run with -m {layer}"))
                break


def pytest_collection_finish(session):
    """Compile (or load from numba's cache) the simulation kernels once, before the first test,
    and say how long it took: otherwise --durations blames the first compile on whichever test
    happens to run first. (A hook, not a fixture: a fixture's output is captured.)"""
    if session.config.option.collectonly or not session.items:
        return
    import time

    from kilobot_controllers.specs import LMCRWSpec, rbn_spec
    from kilobot_sim.config import load_profile
    from kilobot_sim.engine import Unit, simulate_many

    t0 = time.perf_counter()
    for profile in ("paper", "argos"):
        cfg = load_profile(profile, trial_length_s=load_profile(profile).step_s)
        simulate_many(cfg, [Unit(LMCRWSpec(0.75, 1.8), 0, 1), Unit(rbn_spec(6, 2), 0, 1)])
    seconds = time.perf_counter() - t0
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        reporter.write_line(f"simulation kernels compiled or loaded from numba's cache in "
                            f"{seconds:.1f} s (before the first test)")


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


@pytest.fixture(scope="session", autouse=True)
def each_mle_fit_once():
    """lifelines' Weibull MLE (Nelder-Mead through autograd, about a second a fit on this
    machine) is most of a study test's time, and the tests fit the same first passages again
    and again: a unit in its whole and its sharded run, again in the report, in a rerun of a
    damaged store. The fit is a pure function of its durations and events, so within a test
    session each distinct input is fitted once and its result handed to the later fits."""
    from kilobot_sim.survival import FirstPassageFit

    fit_mle, fitted = FirstPassageFit._fit_mle, {}

    def once(self, durations, found):
        key = (durations.dtype.str, durations.tobytes(), found.dtype.str, found.tobytes())
        if key not in fitted:
            fit_mle(self, durations, found)
            fitted[key] = (self.mle_lambda_, self.mle_k_, self.mle_t_f_)
        self.mle_lambda_, self.mle_k_, self.mle_t_f_ = fitted[key]

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(FirstPassageFit, "_fit_mle", once)
        yield
