"""Helpers for tests that use the package as a ROS user does: the real ros2 CLI from
../shared/tools/ros2-cli (skipped, saying why, where that folder is absent) and colcon from PyPI."""
import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
KIT = ROOT.parent / "shared" / "tools" / "ros2-cli"


def install_kit(prefix: Path) -> dict:
    """Install the kit into prefix (about a minute); return the environment that uses it."""
    if not (KIT / "install.sh").is_file():
        pytest.skip(f"the ros2 CLI kit is absent (looked for {KIT.relative_to(ROOT.parent)} "
                    "beside the checkout): no ros2 run / ros2 launch tests")
    proc = subprocess.run(["bash", str(KIT / "install.sh"), sys.executable, str(prefix)],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return kit_environment(prefix)


def kit_environment(prefix: Path, ament_prefix: Path | None = None) -> dict:
    """os.environ plus what the kit's env.sh exports (PATH, PYTHONPATH, AMENT_PREFIX_PATH), with
    this checkout first on PYTHONPATH."""
    args = [str(prefix)] + ([str(ament_prefix)] if ament_prefix else [])
    script = subprocess.run(["bash", str(KIT / "env.sh"), *args], capture_output=True, text=True,
                            check=True).stdout
    shown = subprocess.run(["bash", "-c", script + "\nenv -0"], capture_output=True,
                           env={k: v for k, v in os.environ.items() if k != "AMENT_PREFIX_PATH"},
                           check=True).stdout.decode()
    env = dict(line.split("=", 1) for line in shown.split("\0") if "=" in line)
    env["PYTHONPATH"] = f"{ROOT}{os.pathsep}{env.get('PYTHONPATH', '')}"
    env["KILOBOT_KIT_PREFIX"] = str(prefix)
    return env


#: what docs/ros.md tells a colcon user to add: the interface packages nested in interfaces/ (colcon
#: stops at the package at the checkout's root) and cmake's Python, the interpreter with rclpy
COLCON_BUILD_ARGS = ("--base-paths", "src", "src/kilobot_swarm/interfaces",
                     "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}",
                     "-DPython3_FIND_VIRTUALENV=ONLY", "-DBUILD_TESTING=OFF",
                     "-DPYTHON_INSTALL_DIR="
                     + str(Path(sysconfig.get_path("purelib")).relative_to(sys.prefix)))


def build_workspace(base: Path, kit_env: dict) -> Path:
    """colcon build of this package and its interface packages in a workspace under base; the
    install/ folder."""
    colcon = base / "colcon"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--prefix", str(colcon),
                    "-r", str(ROOT / "tests" / "colcon-requirements.txt")],
                   check=True, capture_output=True, timeout=900)
    site = colcon / Path(sysconfig.get_path("purelib")).relative_to(sys.prefix)
    ws = base / "ws"
    (ws / "src").mkdir(parents=True)
    # the package as a user's checkout holds it (no build outputs of this one)
    shutil.copytree(ROOT, ws / "src" / "kilobot_swarm", ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "install", "log", "runs", "__pycache__", "*.egg-info",
        ".pytest_cache"))
    # the venv is the underlay: the build wheels (ament_cmake, rosidl) and the message packages
    env = {**kit_env, "PYTHONPATH": f"{site}{os.pathsep}{kit_env['PYTHONPATH']}",
           "AMENT_PREFIX_PATH": f"{sys.prefix}{os.pathsep}{kit_env['AMENT_PREFIX_PATH']}",
           "CMAKE_PREFIX_PATH": sys.prefix}
    proc = subprocess.run([sys.executable, str(colcon / "bin" / "colcon"), "build",
                           *COLCON_BUILD_ARGS, "--event-handlers", "console_direct-"],
                          cwd=ws, env=env, capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return ws / "install"


def sourced(install: Path, command: str) -> list[str]:
    """A bash command line run after `source install/setup.bash`, as the README says."""
    return ["bash", "-c", f"source {shlex.quote(str(install / 'setup.bash'))} && exec {command}"]
