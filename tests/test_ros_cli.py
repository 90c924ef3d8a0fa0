"""The package the ROS way: the venv install and a colcon workspace both give the ament layout,
`ros2 run` and `ros2 launch` run the nodes, overrides win, Ctrl-C ends a launch cleanly. The
ros2 CLI is the real one from ../shared/tools/ros2-cli (these tests skip, saying why, without it);
each test has its own ROS domain and ends every process it starts."""
import json
import os
import re
import signal
import subprocess
import sys
import sysconfig

import numpy as np
import pytest

from kilobot_controllers.specs import LMCRWSpec
from kilobot_sim.config import DEFAULT_PROFILE, load_profile
from kilobot_sim.engine import simulate
from tests.ros_cli import ROOT, kit_environment, sourced
from tests.ros_graph import collect_events, fresh_domain, listener, spin_until

NODES = ("simulator", "controller", "evaluator", "ga_driver", "worker")
COMMANDS = ("kilobot-swarm", "kilobot-simulator", "kilobot-controller", "kilobot-evaluator",
            "kilobot-ga-driver", "kilobot-worker")
SETUP_INSTALL = ["pip", "install", "-q", "--no-deps", "-e", "."]  # the README's last step


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    """A fresh virtual environment with the package installed by the README's command. The
    pinned requirements are not installed again: a .pth file lends it this interpreter's
    site-packages (what `pip install -r requirements.txt` would have put there)."""
    venv = tmp_path_factory.mktemp("venv") / ".venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    site = next((venv / "lib").glob("python3*/site-packages"))
    (site / "zz_requirements.pth").write_text(sysconfig.get_path("purelib") + "\n")
    proc = subprocess.run([str(venv / "bin" / SETUP_INSTALL[0]), *SETUP_INSTALL[1:]], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return venv


def _ros_env(base: dict, domain: int) -> dict:
    env = dict(base)
    env["ROS_DOMAIN_ID"] = str(domain)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def test_the_readme_venv_install_gives_the_ament_layout(venv):
    """ament_index_python finds the package prefix, share/ and the node executables."""
    code = ("import json; from ament_index_python.packages import get_package_prefix, "
            "get_package_share_directory as share; "
            "print(json.dumps([get_package_prefix('kilobot_swarm'), share('kilobot_swarm')]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "AMENT_PREFIX_PATH": str(venv)}).stdout
    prefix, share = json.loads(out)
    assert prefix == str(venv) and share == str(venv / "share" / "kilobot_swarm")
    for rel in ("package.xml", "config/nodes.yaml", "config/paper.yaml", "config/argos.yaml",
                "launch/swarm.launch.py", "launch/evolve.launch.py", "launch/workers.launch.py",
                "rviz/kilobots.rviz"):
        assert (venv / "share" / "kilobot_swarm" / rel).is_file(), rel
    for name in NODES:
        exe = venv / "lib" / "kilobot_swarm" / name
        assert exe.is_file() and os.access(exe, os.X_OK), name
    # on PATH: only the prefixed commands, which work
    for name in COMMANDS:
        assert (venv / "bin" / name).is_file(), name
    assert not any((venv / "bin" / name).exists() for name in NODES)
    out = subprocess.run([str(venv / "bin" / "kilobot-swarm"), "--version"], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.startswith("kilobot-swarm 0.")
    # and a node executable runs under the environment's own Python
    out = subprocess.run([str(venv / "lib" / "kilobot_swarm" / "simulator"), "--version"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip().startswith("simulator 0."), out.stderr


def test_ros2_pkg_and_run_find_the_venv_install(venv, ros2_kit):
    env = kit_environment(ros2_kit["KILOBOT_KIT_PREFIX"], venv)
    out = subprocess.run(["ros2", "pkg", "prefix", "kilobot_swarm"], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.stdout.strip() == str(venv), out.stderr
    out = subprocess.run(["ros2", "pkg", "executables", "kilobot_swarm"], env=env,
                         capture_output=True, text=True, timeout=120)
    expected = sorted(["kilobot_swarm"] * len(NODES) + list(NODES))
    assert sorted(out.stdout.split()) == expected, out.stderr
    out = subprocess.run(["ros2", "run", "kilobot_swarm", "controller", "--version"], env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.startswith("controller 0."), out.stderr


def _ros2_interface_shows_the_typed_interfaces(command, env):
    """`ros2 interface` lists kilobot_interfaces' types and shows the Evaluate action's three
    parts with their documented fields, and tf2_msgs' TFMessage as upstream defines it; command
    turns a ros2 command line into argv."""
    def ros2(line):
        out = subprocess.run(command(line), env=env, capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stdout + out.stderr
        return out.stdout

    listed = set(ros2("ros2 interface package kilobot_interfaces").split())
    assert {f"kilobot_interfaces/msg/{m}" for m in ("Tick", "Hit", "TrialEvent", "Summary")} \
        | {"kilobot_interfaces/action/Evaluate"} <= listed
    shown = ros2("ros2 interface show kilobot_interfaces/action/Evaluate")
    goal, result, feedback = shown.split("\n---\n")
    assert "string controller" in goal and "int64 trials " in goal
    assert "int64[] first_passage_steps" in result and "FirstPassageFit fit" in result
    assert "int64 trials_done" in feedback and "# trials finished so far" in feedback
    shown = ros2("ros2 interface show tf2_msgs/msg/TFMessage")
    assert shown.splitlines()[0] == "geometry_msgs/TransformStamped[] transforms"


def test_ros2_interface_shows_the_typed_interfaces_of_the_readme_venv(ros2_kit):
    """The README's set-up built them into this interpreter's environment."""
    env = kit_environment(ros2_kit["KILOBOT_KIT_PREFIX"], sys.prefix)
    _ros2_interface_shows_the_typed_interfaces(str.split, env)


def test_ros2_action_send_goal_runs_a_typed_goal_on_a_worker(ros2_kit, tmp_path):
    """The README venv's worker answers `ros2 action send_goal` with the batch engine's trial."""
    domain = fresh_domain()
    env = _ros_env(kit_environment(ros2_kit["KILOBOT_KIT_PREFIX"], sys.prefix), domain)
    goal = ("{controller: lmcrw, rho: 0.75, alpha: 1.8, seed: 6, trials: 1, overrides: "
            "[{name: trial_length_s, value: {type: 3, double_value: 40.0}}]}")
    log = open(tmp_path / "worker.log", "w")
    worker = subprocess.Popen([sys.executable, "-m", "kilobot_sim.nodes.simulator", "--ros-args",
                               "-p", "lockstep:=false", "-r", "__node:=worker_1"], env=env,
                              stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        out = subprocess.run(["ros2", "action", "send_goal", "/worker_1/evaluate",
                              "kilobot_interfaces/action/Evaluate", goal], env=env,
                             capture_output=True, text=True, timeout=300)
    finally:
        _stop([worker])
    assert "Goal finished with status: SUCCEEDED" in out.stdout, out.stdout + out.stderr
    batch = simulate(load_profile(DEFAULT_PROFILE, trial_length_s=40.0), LMCRWSpec(0.75, 1.8), 6, [0])
    shown = []  # the YAML list under first_passage_steps: one "- <step>" line per robot
    for line in out.stdout.split("first_passage_steps:", 1)[1].splitlines()[1:]:
        if not re.fullmatch(r"\s*- -?[0-9]+", line):
            break
        shown.append(int(line.split("- ", 1)[1]))
    assert shown == batch.first_passage_steps[0].tolist(), out.stdout


def test_ros2_topic_echo_shows_a_typed_trial_event_and_the_evaluators_summary(ros2_kit,
                                                                               tmp_path):
    """`ros2 topic echo` of the trial events and of the summary an evaluator made of them shows
    their fields (they were JSON strings, cut at 128 characters)."""
    from tests.ros_graph import collect_summaries, end_event

    domain = fresh_domain()
    env = _ros_env(kit_environment(ros2_kit["KILOBOT_KIT_PREFIX"], sys.prefix), domain)
    log = open(tmp_path / "evaluator.log", "w")
    evaluator = subprocess.Popen([sys.executable, "-m", "kilobot_sim.nodes.evaluator",
                                  "--ros-args", "-p", f"log_path:={tmp_path / 'log.jsonl'}"],
                                 env=env, stdout=log, stderr=subprocess.STDOUT,
                                 start_new_session=True)

    def echo(topic, msg_type):  # both are transient local: echo reads what was sent before
        out = subprocess.run(["ros2", "topic", "echo", "--once", "--qos-durability",
                              "transient_local", "--qos-reliability", "reliable", topic,
                              msg_type], env=env, capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stdout + out.stderr
        return out.stdout

    try:
        with listener(domain) as (node, ex):
            from msg_tools import contract as C

            summaries = collect_summaries(node)
            events = node.create_publisher(C.EventMsg, C.TOPIC_TRIAL_EVENTS, C.events_qos())
            assert spin_until(ex, lambda: events.get_subscription_count() > 0, 120, [evaluator])
            events.publish(end_event(4, [5, -1, 17], n_steps=100, step_s=0.1))
            assert spin_until(ex, lambda: summaries and summaries[-1]["trials"] == 1, 120,
                              [evaluator])
            event = echo("/kilobot/trial_events", "kilobot_interfaces/msg/TrialEvent")
            summary = echo("/kilobot/summary", "kilobot_interfaces/msg/Summary")
    finally:
        _stop([evaluator])
    assert "event: 2\n" in event and "trial: 4\n" in event and "status: completed\n" in event
    assert "first_passage_steps:\n- 5\n- -1\n- 17\n" in event, event
    assert "trials: 1\n" in summary and "has_fit: true\n" in summary, summary
    assert "n: 3\n" in summary and "n_found: 2\n" in summary and "least_squares:\n" in summary
    fraction = re.search(r"fraction_found: (\S+)", summary)
    assert fraction and float(fraction.group(1)) == summaries[-1]["fraction_found"], summary


def test_colcon_build_then_ros2_run_gives_the_batch_engines_trial(colcon_workspace, ros2_kit,
                                                                  tmp_path):
    install = colcon_workspace
    share = install / "kilobot_swarm" / "share" / "kilobot_swarm"
    assert (share / "launch" / "swarm.launch.py").is_file() and (share / "package.xml").is_file()
    out = subprocess.run(sourced(install, "ros2 pkg executables kilobot_swarm"), env=ros2_kit,
                         capture_output=True, text=True, timeout=120)
    listed = {line.split()[1] for line in out.stdout.splitlines()}
    assert set(NODES) <= listed, out.stdout + out.stderr
    out = subprocess.run(sourced(install, "ros2 pkg prefix kilobot_swarm"), env=ros2_kit,
                         capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == str(install / "kilobot_swarm")  # the workspace's, not the venv's
    domain = fresh_domain()
    env = _ros_env(ros2_kit, domain)
    seconds, seed = 40.0, 6
    procs = []
    try:
        with listener(domain) as (node, ex):
            events = collect_events(node)
            for cmd in ("ros2 run kilobot_swarm controller --robots 0-19 --ros-args "
                        "-p controller:=lmcrw -p rho:=0.75 -p alpha:=1.8",
                        f"ros2 run kilobot_swarm simulator --ros-args -p seed:={seed} "
                        f"-p trial_length_s:={seconds} -p reply_timeout_s:=30.0"):
                log = open(tmp_path / f"{len(procs)}.log", "w")
                procs.append(subprocess.Popen(sourced(install, cmd), env=env, stdout=log,
                                              stderr=subprocess.STDOUT, start_new_session=True))
            assert spin_until(ex, lambda: any(e["event"] == "end" for e in events), 300), \
                (tmp_path / "1.log").read_text()[-3000:]
    finally:
        _stop(procs)
    end = next(e for e in events if e["event"] == "end")
    batch = simulate(load_profile(DEFAULT_PROFILE, trial_length_s=seconds), LMCRWSpec(0.75, 1.8), seed, [0])
    assert end["status"] == "completed" and end["n_steps"] == batch.n_steps
    assert np.array_equal(end["first_passage_steps"], batch.first_passage_steps[0])
    assert np.array_equal(np.array(end["final_poses"]), batch.final_poses[0])


def test_colcon_builds_the_interface_packages_that_ros2_interface_shows(colcon_workspace,
                                                                         ros2_kit):
    install = colcon_workspace
    for pkg in ("kilobot_interfaces", "tf2_msgs"):
        assert (install / pkg / "share" / pkg / "package.xml").is_file(), pkg
    # the venv is the workspace's underlay (it has rcl_interfaces, which Evaluate's goal uses)
    underlay = kit_environment(ros2_kit["KILOBOT_KIT_PREFIX"], sys.prefix)
    _ros2_interface_shows_the_typed_interfaces(lambda line: sourced(install, line), underlay)
    # the workspace's generated module, not the venv's, once its setup.bash is sourced
    out = subprocess.run(sourced(install, f"{sys.executable} -c 'import kilobot_interfaces.action"
                                          " as a; print(a.__file__)'"),
                         env=ros2_kit, capture_output=True, text=True, timeout=120)
    assert out.stdout.startswith(str(install / "kilobot_interfaces")), out.stdout + out.stderr


def _ros2_launch(install, cmd: str, env: dict) -> subprocess.Popen:
    """`ros2 launch ...` of the workspace in a session of its own, its output on a pipe."""
    return subprocess.Popen(sourced(install, cmd), env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)


def _stop(procs, sig=signal.SIGINT):
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, sig)
    for p in procs:
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(5)


def test_swarm_launch_file_runs_the_batch_engines_trial_and_its_arguments_win(colcon_workspace,
                                                                               ros2_kit, tmp_path):
    """ros2 launch swarm.launch.py: a 60 s trial (the argument beats nodes.yaml's 3000 s) whose
    first passage times and final poses are the batch engine's, then the launch ends itself."""
    domain = fresh_domain()
    env = _ros_env(ros2_kit, domain)
    seed = 5
    # (a generous reply timeout: the machine may be busy; it changes no result)
    cmd = (f"ros2 launch kilobot_swarm swarm.launch.py trial_length_s:=60 seed:={seed} "
           f"processes:=2 reply_timeout_s:=30 log:={tmp_path / 'evaluator.jsonl'}")
    with listener(domain) as (node, ex):
        events = collect_events(node)
        launch = _ros2_launch(colcon_workspace, cmd, env)
        try:
            assert spin_until(ex, lambda: any(e["event"] == "end" for e in events), 300)
            out, _ = launch.communicate(timeout=120)
        finally:
            _stop([launch])
    assert launch.returncode == 0, out[-3000:]
    assert "Traceback" not in out
    end = next(e for e in events if e["event"] == "end")
    assert end["status"] == "completed" and end["n_steps"] == load_profile(
        DEFAULT_PROFILE, trial_length_s=60.0).n_steps, out[-3000:]  # override won
    batch = simulate(load_profile(DEFAULT_PROFILE, trial_length_s=60.0), LMCRWSpec(0.75, 1.8), seed, [0])
    assert np.array_equal(end["first_passage_steps"], batch.first_passage_steps[0])
    assert np.array_equal(np.array(end["final_poses"]), batch.final_poses[0])
    # the evaluator logged the trial before the launch shut it down
    records = [json.loads(line) for line in (tmp_path / "evaluator.jsonl").read_text().splitlines()]
    assert [r["trial"] for r in records if r.get("type") == "trial"] == [0]


def test_ctrl_c_ends_ros2_launch_without_a_traceback(colcon_workspace, ros2_kit, tmp_path):
    domain = fresh_domain()
    env = _ros_env(ros2_kit, domain)
    cmd = f"ros2 launch kilobot_swarm swarm.launch.py processes:=1 log:={tmp_path / 'log.jsonl'}"
    with listener(domain) as (node, ex):
        events = collect_events(node)
        launch = _ros2_launch(colcon_workspace, cmd, env)
        try:
            assert spin_until(ex, lambda: any(e["event"] == "start" for e in events), 300)
            os.killpg(launch.pid, signal.SIGINT)  # what Ctrl-C sends to the terminal's group
            out, _ = launch.communicate(timeout=60)
        finally:
            _stop([launch], signal.SIGKILL)
    assert "Traceback" not in out, out[-3000:]
    assert not any(e["event"] == "end" for e in events)  # stopped mid-trial (3000 s)
    leftover = subprocess.run(["pgrep", "-g", str(launch.pid)], capture_output=True, text=True)
    assert leftover.stdout.strip() == ""


def test_launch_files_declare_the_thin_launchers_arguments(colcon_workspace, ros2_kit):
    from kilobot_sim.nodes.launcher import EVOLVE_ARGS, SWARM_ARGS, WORKERS_ARGS

    for name, table in (("swarm", SWARM_ARGS), ("evolve", EVOLVE_ARGS),
                        ("workers", WORKERS_ARGS)):
        out = subprocess.run(sourced(colcon_workspace, f"ros2 launch kilobot_swarm "
                                                       f"{name}.launch.py --show-args"),
                             env=ros2_kit, capture_output=True, text=True, timeout=120)
        shown = {line.strip().strip("'").rstrip("':") for line in out.stdout.splitlines()
                 if line.startswith("    '")}
        assert {a.name for a in table} | {"params_file", "namespace"} == shown, out.stdout


def test_evolve_launch_file_gives_the_local_evolution(colcon_workspace, ros2_kit, tmp_path):
    from kilobot_sim.evolution import Evolution, EvolutionSettings, evaluate_locally

    domain = fresh_domain()
    checkpoint = tmp_path / "ck.jsonl"
    cmd = (f"ros2 launch kilobot_swarm evolve.launch.py nodes:=6 population:=6 "
           f"trials_per_individual:=2 seed:=3 generations:=2 profile:=argos trial_length_s:=120 "
           f"workers:=2 checkpoint:={checkpoint}")
    launch = _ros2_launch(colcon_workspace, cmd, _ros_env(ros2_kit, domain))
    try:
        out, _ = launch.communicate(timeout=400)
    finally:
        _stop([launch], signal.SIGKILL)
    assert launch.returncode == 0 and "generation 1: best t_f" in out, out[-3000:]
    got = [json.loads(line)["t_f"] for line in checkpoint.read_text().splitlines()[1:]]
    ev = Evolution(EvolutionSettings(nodes=6, population=6, trials_per_individual=2, seed=3))
    cfg = load_profile("argos", trial_length_s=120.0)
    for _ in range(2):
        ev.tell(*evaluate_locally(cfg, ev.ask()))
    assert [h["t_f"] for h in ev.history] == got


def test_ros2_param_reads_every_robot_and_sets_only_the_rates(ros2_kit, tmp_path):
    """The real `ros2 param` against a controller process and a simulator: each robot answers
    get, list and describe; the simulator's pose rate is set, or refused in one line naming the
    allowed rates; what changes results is read-only."""
    import time

    from kilobot_sim import nodes as N
    from tests.ros_graph import node_processes

    with node_processes(tmp_path) as nodes:
        env = {**ros2_kit, "ROS_DOMAIN_ID": str(nodes.domain),
               "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
        nodes.start("controllers", N.CONTROLLER, "--robots", "0-1",
                    "--ros-args", "-p", "rho:=0.5")
        nodes.start("simulator", N.SIMULATOR, "--ros-args", "-p", "robots:=2", "-p", "trials:=0")

        deadline = time.monotonic() + 120

        def ros2(*args):
            # the first call starts the CLI's daemon but answers from a node of its own; the
            # daemon may not know a node yet on the next call: ask again until it does
            while True:
                out = subprocess.run(["ros2", *args], env=env, capture_output=True, text=True,
                                     timeout=120)
                said = out.stdout.strip() + out.stderr.strip()
                if said != "Node not found" or time.monotonic() > deadline:
                    return said

        try:  # the CLI's daemon (of this domain) holds the graph between calls; stopped last
            while not {"/kilobot_1", "/kilobot_simulator"} <= set(ros2("node", "list").split()):
                assert time.monotonic() < deadline, "nodes not discovered"
            assert ros2("param", "get", "/kilobot_1", "rho") == "Double value is: 0.5"
            assert {"rho", "alpha", "robot_id"} <= set(ros2("param", "list", "/kilobot_0").split())
            assert "Read only: true" in ros2("param", "describe", "/kilobot_0", "alpha")
            refused = ros2("param", "set", "/kilobot_simulator", "pose_rate_hz", "3.0")
            assert refused.startswith("Setting parameter failed: pose_rate_hz = 3.0 is not "
                                      "allowed") and "10, 5, 3.33333" in refused
            assert "\n" not in refused
            assert ros2("param", "set", "/kilobot_simulator", "pose_rate_hz", "5.0") == \
                "Set parameter successful"
            assert ros2("param", "get", "/kilobot_simulator", "pose_rate_hz") == \
                "Double value is: 5.0"
            for node, name, value in (("/kilobot_1", "rho", "0.3"),
                                      ("/kilobot_simulator", "seed", "4")):
                assert "read-only" in ros2("param", "set", node, name, value)
        finally:
            ros2("daemon", "stop")


def _ros2_lifecycle(env):
    """`ros2 lifecycle ...` against the domain of env: its output, stdout and stderr."""
    def lifecycle(*args):
        out = subprocess.run(["ros2", "lifecycle", *args], env=env, capture_output=True,
                             text=True, timeout=120)
        return (out.stdout + out.stderr).strip()

    return lifecycle


def _wait_for_state(lifecycle, node: str, state: str, procs) -> None:
    """`ros2 lifecycle get` until it names `state`, and `ros2 lifecycle nodes` until it lists
    the node (discovery: the CLI's daemon learns the graph), failing at once if a process
    ends."""
    import time

    deadline = time.monotonic() + 120
    while (got := lifecycle("get", node)) != state:
        assert all(p.poll() is None for p in procs), got
        assert time.monotonic() < deadline, got
    # the first call spawned the CLI's daemon but answered from a node of its own: wait until
    # the daemon, which answers every later call, lists the node too
    while node not in (listed := lifecycle("nodes")).split():
        assert all(p.poll() is None for p in procs), listed
        assert time.monotonic() < deadline, f"the ros2 CLI's daemon lists no {node}: {listed!r}"


def test_ros2_lifecycle_drives_the_simulator_of_a_ros2_launch_swarm(colcon_workspace, ros2_kit,
                                                                   tmp_path):
    """swarm.launch.py configures and activates the simulator by its lifecycle events; the real
    `ros2 lifecycle` then lists it, reads its state, deactivates and activates it."""
    domain = fresh_domain()
    env = _ros_env(ros2_kit, domain)
    lifecycle = _ros2_lifecycle(env)
    cmd = (f"ros2 launch kilobot_swarm swarm.launch.py processes:=1 trials:=3 "
           f"log:={tmp_path / 'log.jsonl'}")  # 3000 s trials: still running at the end
    with listener(domain) as (node, ex):
        events = collect_events(node)
        launch = _ros2_launch(colcon_workspace, cmd, env)
        try:
            # the launch activated it: its first trial runs
            assert spin_until(ex, lambda: any(e["event"] == "start" for e in events), 300)
            _wait_for_state(lifecycle, "/kilobot_simulator", "active [3]", [launch])
            assert "/kilobot_simulator" in lifecycle("nodes").split()
            assert "- deactivate [4]" in lifecycle("list", "/kilobot_simulator")
            assert lifecycle("set", "/kilobot_simulator", "deactivate") == \
                "Transitioning successful"
            assert lifecycle("get", "/kilobot_simulator") == "inactive [2]"
            assert lifecycle("set", "/kilobot_simulator", "activate") == \
                "Transitioning successful"
            assert lifecycle("get", "/kilobot_simulator") == "active [3]"
        finally:
            subprocess.run(["ros2", "daemon", "stop"], env=env, capture_output=True, timeout=120)
            _stop([launch])
        out = launch.stdout.read()
    assert "Traceback" not in out, out[-3000:]


def test_ros2_lifecycle_drives_a_worker_started_by_ros2_run_from_the_venv(ros2_kit, tmp_path):
    """`ros2 run kilobot_swarm worker` of the README venv with autostart:=false waits
    unconfigured; `ros2 lifecycle set` configures, activates and shuts it down (exit 0)."""
    domain = fresh_domain()
    env = _ros_env(kit_environment(ros2_kit["KILOBOT_KIT_PREFIX"], sys.prefix), domain)
    lifecycle = _ros2_lifecycle(env)
    log = open(tmp_path / "worker.log", "w")
    worker = subprocess.Popen(["ros2", "run", "kilobot_swarm", "worker", "--ros-args", "-p",
                               "autostart:=false"], env=env, stdout=log,
                              stderr=subprocess.STDOUT, start_new_session=True)
    try:
        _wait_for_state(lifecycle, "/kilobot_worker", "unconfigured [1]", [worker])
        for transition, state in (("configure", "inactive [2]"), ("activate", "active [3]"),
                                  ("deactivate", "inactive [2]")):
            assert lifecycle("set", "/kilobot_worker", transition) == "Transitioning successful"
            assert lifecycle("get", "/kilobot_worker") == state
        assert lifecycle("set", "/kilobot_worker", "shutdown") == "Transitioning successful"
        assert worker.wait(60) == 0, (tmp_path / "worker.log").read_text()[-3000:]
    finally:
        subprocess.run(["ros2", "daemon", "stop"], env=env, capture_output=True, timeout=120)
        _stop([worker])
