"""The ament_python layout: `colcon build` puts executables under lib/<pkg>/ with the index marker."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_install_into_a_prefix_gives_the_ros2_run_layout(tmp_path):
    prefix, build = tmp_path / "install", tmp_path / "build"
    build.mkdir()
    # what colcon's ament_python build runs
    subprocess.run([sys.executable, "setup.py", "-q", "egg_info", "--egg-base", str(build),
                    "build", "--build-base", str(build / "build"), "install", "--prefix", str(prefix),
                    "--record", str(build / "record.txt"), "--single-version-externally-managed"],
                   cwd=ROOT, check=True, capture_output=True, timeout=300)
    assert (prefix / "share/ament_index/resource_index/packages/kilobot_swarm").is_file()
    assert (prefix / "share/kilobot_swarm/package.xml").is_file()
    assert (prefix / "share/kilobot_swarm/config/paper.yaml").is_file()
    assert (prefix / "share/kilobot_swarm/config/argos.yaml").is_file()
    for exe in ("kilobot-swarm", "simulator", "controller", "evaluator", "ga_driver"):
        assert (prefix / "lib/kilobot_swarm" / exe).is_file(), exe
    site = next((prefix / "lib").glob("python3*/site-packages"))
    for pkg in ("kilobot_sim", "kilobot_controllers", "msg_tools"):
        assert (site / pkg / "__init__.py").is_file()


def test_core_imports_no_ros():
    code = ("import sys, kilobot_sim.engine, kilobot_sim.survival, kilobot_sim.cli, "
            "kilobot_controllers.specs, kilobot_controllers.boolean_network; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('rclpy', 'std_msgs', 'geometry_msgs', 'rosgraph_msgs', 'std_srvs')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         timeout=300).stdout
    assert out.strip() == "[]"
