"""The ament_python layout: `colcon build` puts executables under lib/<pkg>/ with the index marker."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.packaging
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
    for rel in ("config/paper.yaml", "config/argos.yaml", "config/nodes.yaml",
                "launch/swarm.launch.py", "launch/evolve.launch.py", "launch/workers.launch.py",
                "rviz/kilobots.rviz"):
        assert (prefix / "share/kilobot_swarm" / rel).is_file(), rel
    # colcon's layout: every executable under lib/<pkg>/ (setup.cfg), nothing in bin/
    for exe in ("kilobot-swarm", "kilobot-simulator", "simulator", "controller", "evaluator",
                "ga_driver", "worker"):
        assert (prefix / "lib/kilobot_swarm" / exe).is_file(), exe
    assert not (prefix / "bin").exists()
    # the Fast DDS profiles every node starts with (package data, kilobot_sim.nodes.processes)
    assert list(prefix.glob("lib/python3*/site-packages/kilobot_sim/nodes/fastdds_profiles.xml"))
    site = next((prefix / "lib").glob("python3*/site-packages"))
    for pkg in ("kilobot_sim", "kilobot_sim/commands", "kilobot_sim/nodes", "kilobot_sim/studies",
                "kilobot_controllers", "msg_tools"):
        assert (site / pkg / "__init__.py").is_file()


ROS_PACKAGES = ("rclpy", "rcl_interfaces", "std_msgs", "std_srvs", "geometry_msgs", "rosgraph_msgs",
                "builtin_interfaces", "visualization_msgs", "tf2_msgs", "kilobot_interfaces",
                "msg_tools")
MODEL_DIRS = (ROOT / "kilobot_sim", ROOT / "kilobot_controllers")


def model_modules() -> list[str]:
    """Every module at the top of kilobot_sim/ and in kilobot_controllers/ (not nodes/, studies/)."""
    return sorted(f"{d.name}.{p.stem}" if p.stem != "__init__" else d.name
                  for d in MODEL_DIRS for p in d.glob("*.py"))


def imported_names(path: Path, absolute_only: bool = False) -> list[str]:
    """Every module a file imports, at its top or inside a function (`from a import b` gives a
    and a.b: b may be a module)."""
    import ast

    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not (absolute_only and node.level):
            names += [node.module] + [f"{node.module}.{a.name}" for a in node.names]
    return names


def import_blocked(modules: list[str], blocked: tuple) -> subprocess.CompletedProcess:
    """Import modules in a fresh interpreter where the top-level packages `blocked` cannot be
    found; it prints which of them got imported anyway (none, or the import fails)."""
    code = f"""
import importlib, importlib.abc, sys
BLOCKED = {blocked!r}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError("blocked for this test: " + name)
sys.meta_path.insert(0, Block())
for m in {modules!r}:
    importlib.import_module(m)
print(sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED))
"""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, cwd=ROOT)


def test_the_model_imports_without_ros_available():
    """Import every model module while rclpy, the message packages and msg_tools cannot be found."""
    modules = model_modules()
    assert {"kilobot_sim.engine", "kilobot_sim.world", "kilobot_controllers.specs"} <= set(modules)
    proc = import_blocked(modules, ROS_PACKAGES)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "[]"


def test_no_model_module_imports_ros_even_inside_a_function():
    offenders = [f"{path.name}: {n}" for d in MODEL_DIRS for path in d.glob("*.py")
                 for n in imported_names(path) if n.split(".")[0] in ROS_PACKAGES]
    assert offenders == []


#: third-party imports of the package and the package.xml key that provides each
IMPORT_KEYS = {"numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
               "numba": "python3-numba", "matplotlib": "python3-matplotlib", "tqdm": "python3-tqdm",
               "lifelines": "python3-lifelines-pip", "pymoo": "python3-pymoo-pip",
               "pandas": "python3-pandas", "markdown_it": "python3-markdown-it",
               "PIL": "python3-pil"}


def test_package_xml_declares_every_runtime_dependency():
    """Every module the package or its launch files import is the standard library, the package
    itself, or an exec_depend of package.xml (ROS packages by name, Python libraries by key)."""
    import xml.etree.ElementTree as ET

    declared = {e.text for e in ET.parse(ROOT / "package.xml").getroot().iter("exec_depend")}
    own = {"kilobot_sim", "kilobot_controllers", "msg_tools"}
    missing = set()
    files = [p for d in own for p in (ROOT / d).rglob("*.py")] + list((ROOT / "launch").glob("*.py"))
    for path in files:
        for name in imported_names(path, absolute_only=True):
            top = name.split(".")[0]
            if top in sys.stdlib_module_names or top in own:
                continue
            if IMPORT_KEYS.get(top, top) not in declared:
                missing.add(f"{path.relative_to(ROOT)}: {top}")
    assert missing == set()


def test_the_controllers_import_nothing_of_the_model():
    """kilobot_sim imports kilobot_controllers; the other way round would be a package cycle
    (it was one: the kernel decorator, the random streams and ConfigError lived in the model)."""
    code = ("import sys, importlib, pkgutil, kilobot_controllers\n"
            "for m in pkgutil.iter_modules(kilobot_controllers.__path__):\n"
            "    importlib.import_module('kilobot_controllers.' + m.name)\n"
            "print(sorted(n for n in sys.modules if n.split('.')[0] == 'kilobot_sim'))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=ROOT).stdout
    assert out.strip() == "[]"


def test_the_protocol_core_and_its_payloads_import_without_rclpy():
    """The evaluate protocol's state machines and payloads are tested without DDS: they must not
    need rclpy or a message package (msg_tools.evaluate did, for two schema names)."""
    blocked = tuple(p for p in ROS_PACKAGES if p != "msg_tools")
    proc = import_blocked(["kilobot_sim.nodes.protocol", "msg_tools.evaluate"], blocked)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "[]"


def test_process_hygiene_lives_outside_the_contract_and_imports_no_ros():
    """The DDS environment and the Fast DDS segment cleanup moved from msg_tools.contract (which
    keeps names, QoS, payloads and conversions) to kilobot_sim.nodes.processes: it and the
    launcher that uses it import without rclpy, a message package or msg_tools."""
    proc = import_blocked(["kilobot_sim.nodes.processes", "kilobot_sim.nodes.launcher"],
                          ROS_PACKAGES)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "[]"
    contract = (ROOT / "msg_tools" / "contract.py").read_text()
    assert "shm" not in contract and "dds_environment" not in contract


def test_no_model_module_imports_the_command_line_or_the_other_wings():
    """The model at the top of kilobot_sim/ imports neither the command line nor the ROS shells
    nor the studies, even inside a function: trajectories.py and the command line imported each
    other before the trajectories command moved out of the model."""
    wings = ("kilobot_sim.commands", "kilobot_sim.nodes", "kilobot_sim.studies")
    offenders = [f"{path.name}: {n}" for path in (ROOT / "kilobot_sim").glob("*.py")
                 for n in imported_names(path) if n.startswith(wings)]
    assert offenders == []


def project_modules() -> dict[str, Path]:
    """{dotted name: file} of every module and package of the project."""
    out = {}
    for top in ("kilobot_sim", "kilobot_controllers", "msg_tools"):
        for path in (ROOT / top).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def import_graph() -> dict[str, set[str]]:
    """{module: the project's modules it imports, at its top or inside a function}."""
    modules = project_modules()
    return {m: {n for n in imported_names(path) if n in modules and n != m}
            for m, path in modules.items()}


def package_of(module: str) -> str:
    """The package a module belongs to: kilobot_sim's wings (commands, nodes, studies) are
    packages of their own, apart from the model at the top of kilobot_sim/."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "kilobot_sim" and len(parts) > 1 and (
        parts[1] in ("commands", "nodes", "studies")) else parts[0]


def cycles(graph: dict[str, set[str]]) -> set[frozenset]:
    """The import cycles of a graph: each strongly connected set of two or more nodes."""
    order, low, stack, found, counter = {}, {}, [], set(), iter(range(10**9))

    def visit(v):
        order[v] = low[v] = next(counter)
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in order:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], order[w])
        if low[v] == order[v]:
            part = set()
            while not part or v not in part:
                part.add(stack.pop())
            if len(part) > 1:
                found.add(frozenset(part))

    for v in list(graph):
        if v not in order:
            visit(v)
    return found


def test_cycles_finds_a_loop_and_only_a_loop():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == {frozenset("abc")}
    assert cycles({"a": {"b"}, "b": set()}) == set()


def test_no_import_cycle_between_files_or_packages():
    graph = import_graph()
    assert {"kilobot_sim.commands.main", "kilobot_sim.studies.runner"} <= set(graph)
    assert cycles(graph) == set()
    packages = {}
    for module, names in graph.items():
        packages.setdefault(package_of(module), set()).update(
            package_of(n) for n in names if package_of(n) != package_of(module))
    assert cycles(packages) == set(), packages


def test_only_the_command_line_imports_the_command_line():
    """The application wing sits on top: the model, the ROS shells, the studies, the
    controllers and the contract never import it, even inside a function."""
    offenders = [f"{m}: {n}" for m, names in import_graph().items()
                 if not m.startswith("kilobot_sim.commands")
                 for n in names if n.startswith("kilobot_sim.commands")]
    assert offenders == []
