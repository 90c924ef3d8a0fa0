"""Names, overrides and what RViz sees: -p beats config/nodes.yaml in every node, a namespace moves
a whole swarm (two on one domain give the batch engine's trials), the markers match the trial,
cmd_vel is in the robot's frame, and a controller of one's own that follows only the contract
drives a lockstep trial. Each test has its own ROS domain and ends every process it starts."""
import json
import os
import math
import subprocess
import sys

import numpy as np
import pytest
import yaml

from kilobot_controllers.specs import LMCRWSpec
from kilobot_sim import nodes as N
from kilobot_sim.config import DEFAULT_PROFILE, load_profile
from kilobot_sim.engine import simulate
from kilobot_sim.world import TrialWorld
from tests.ros_cli import ROOT
from tests.ros_graph import collect_events, fresh_domain, listener, node_processes, spin_until

NODES_YAML = ROOT / "config" / "nodes.yaml"


NODE_CLASSES = (("kilobot_sim.nodes.simulator", "SimulatorNode"),
                ("kilobot_sim.nodes.controller", "ControllerNode"),
                ("kilobot_sim.nodes.evaluator", "EvaluatorNode"),
                ("kilobot_sim.nodes.ga_driver", "GADriverNode"),
                ("kilobot_sim.nodes.worker", "WorkerNode"))
#: parameters that name one instance (or are rclpy's own), so the shared file cannot set them
PER_INSTANCE = {"use_sim_time", "robot_id", "start_type_description_service"}


def test_nodes_yaml_sets_every_key_that_some_node_declares_and_no_other(tmp_path):
    """Every parameter a node declares (but those naming one instance) has its line in
    config/nodes.yaml, and every line there is declared by some node: the file is the nodes'
    whole shared configuration, with no stale key."""
    import importlib

    import rclpy

    data = yaml.safe_load(NODES_YAML.read_text())
    assert list(data) == ["/**"] and list(data["/**"]) == ["ros__parameters"]
    in_file = set(data["/**"]["ros__parameters"])
    args = ["--ros-args", "--params-file", str(NODES_YAML), "-p", "robot_id:=0",
            "-p", f"checkpoint:={tmp_path / 'ck.jsonl'}",
            "-p", f"log_path:={tmp_path / 'log.jsonl'}"]
    declared = {}
    ctx = rclpy.Context()
    rclpy.init(args=args, context=ctx, domain_id=fresh_domain())
    try:
        for module, cls in NODE_CLASSES:
            node = getattr(importlib.import_module(module), cls)(context=ctx)
            declared[cls] = set(node.get_parameters_by_prefix("")) - PER_INSTANCE
            node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    for cls, names in declared.items():
        assert names <= in_file, (cls, sorted(names - in_file))
    assert in_file == set().union(*declared.values()), sorted(in_file - set().union(*declared.values()))


@pytest.mark.parametrize("module, cls, key, in_file, on_command_line, extra", [
    ("kilobot_sim.nodes.simulator", "SimulatorNode", "trial_length_s", 30.0, 60.0, {}),
    ("kilobot_sim.nodes.simulator", "SimulatorNode", "seed", 5, 9, {}),
    ("kilobot_sim.nodes.controller", "ControllerNode", "rho", 0.25, 0.5, {"robot_id": 3}),
    ("kilobot_sim.nodes.controller", "ControllerNode", "profile", "argos", "paper",
     {"robot_id": 3}),
    ("kilobot_sim.nodes.evaluator", "EvaluatorNode", "log_path", "LOG1", "LOG2", {}),
    ("kilobot_sim.nodes.ga_driver", "GADriverNode", "generations", 7, 3,
     {"checkpoint": "CHECKPOINT"}),
])
def test_a_command_line_parameter_beats_the_params_file_in_every_node(
        tmp_path, module, cls, key, in_file, on_command_line, extra):
    """rcl's own argument parsing, as `ros2 run ... --ros-args --params-file config/nodes.yaml
    -p key:=value` gives it: the file's /** section reaches the node, and -p beats it."""
    import importlib

    import rclpy

    subs = {"LOG1": str(tmp_path / "a.jsonl"), "LOG2": str(tmp_path / "b.jsonl"),
            "CHECKPOINT": str(tmp_path / "ck.jsonl")}
    in_file, on_command_line = subs.get(in_file, in_file), subs.get(on_command_line, on_command_line)
    # the shipped file with this key changed, so that the file's value is not the code's default
    data = yaml.safe_load(NODES_YAML.read_text())
    data["/**"]["ros__parameters"][key] = in_file
    params = tmp_path / "nodes.yaml"
    params.write_text(yaml.safe_dump(data))
    base = ["--ros-args", "--params-file", str(params)]
    for k, v in extra.items():
        base += ["-p", f"{k}:={subs.get(v, v)}"]
    for args, expected in ((base, in_file), (base + ["-p", f"{key}:={on_command_line}"],
                                             on_command_line)):
        ctx = rclpy.Context()
        rclpy.init(args=args, context=ctx, domain_id=fresh_domain())
        try:
            node = getattr(importlib.import_module(module), cls)(context=ctx)
            assert node.get_parameter(key).value == expected, args
            node.destroy_node()
        finally:
            rclpy.shutdown(context=ctx)


def _sub(node, msg_type, topic, out, qos=None):
    from msg_tools import contract as C

    return node.create_subscription(msg_type, topic, out.append, qos or C.reliable_qos())


def test_two_namespaced_swarms_on_one_domain_give_the_batch_engines_trials(tmp_path):
    from msg_tools import contract as C
    from msg_tools import markers as M

    seconds = 30.0
    seeds = {"/arena_a": 3, "/arena_b": 4}
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        events = {ns: collect_events(node, f"{ns}/{C.TOPIC_TRIAL_EVENTS}", C.latched_qos())
                  for ns in seeds}
        markers, cmds = [], []
        _sub(node, C.MarkersMsg, f"/arena_a/{C.TOPIC_MARKERS}", markers, C.markers_qos())
        cmd_sub = _sub(node, C.CmdMsg, f"/arena_a/{C.cmd_vel_topic(7)}", cmds)
        procs = []
        for ns in seeds:
            procs.append(nodes.start(f"ctrl{ns[1:]}", N.CONTROLLER, "--robots", "0-19",
                                     "--ros-args", "-p", "controller:=lmcrw", "-r",
                                     f"__ns:={ns}"))
        # the simulators wait for this listener's event subscriptions, not for its cmd_vel
        # one: a trial of a few wall seconds could end before that one is matched
        assert spin_until(ex, lambda: cmd_sub.get_publisher_count() >= 1, 120, procs)
        for ns, seed in seeds.items():
            remap = ["-r", f"__ns:={ns}"]
            procs.append(nodes.start(f"sim{ns[1:]}", N.SIMULATOR, "--ros-args", "-p",
                                     f"seed:={seed}", "-p", f"trial_length_s:={seconds}",
                                     "-p", "reply_timeout_s:=30.0",
                                     "-p", "event_subscribers:=1", *remap))  # this listener
        # the graph's names over the whole run: a simulator that has ended its trial leaves the
        # graph, and its publisher-only topics (tf, tf_static) with it
        names: set = set()

        def done():
            names.update(name for name, _ in node.get_topic_names_and_types())
            return all(any(e["event"] == "end" for e in ev) for ev in events.values())

        assert spin_until(ex, done, 300, procs)
        spin_until(ex, lambda: markers and markers[-1].markers[0].header.stamp.sec >= seconds, 10)
        # nothing of either swarm in the root namespace, no TF without tf2_msgs; each swarm's
        # tree in its own namespace
        assert not any(n.startswith("/kilobot") for n in names), sorted(names)
        assert ("/arena_a/kilobot/tick" in names) and ("/arena_b/kilobot/tick" in names)
        import importlib.util

        has_tf2 = importlib.util.find_spec("tf2_msgs") is not None
        for topic in ("tf_static", "tf"):  # published only where it can be
            assert (f"/arena_a/{topic}" in names) == (f"/arena_b/{topic}" in names) == has_tf2
        assert not {"/tf", "/tf_static"} & names
    cfg = load_profile(DEFAULT_PROFILE, trial_length_s=seconds)
    for ns, seed in seeds.items():
        end = next(e for e in events[ns] if e["event"] == "end")
        batch = simulate(cfg, LMCRWSpec(0.75, 1.8), seed, [0])
        assert end["status"] == "completed"
        assert np.array_equal(end["first_passage_steps"], batch.first_passage_steps[0])
        assert np.array_equal(np.array(end["final_poses"]), batch.final_poses[0])
    # cmd_vel in the robot's own frame
    assert cmds and {m.header.frame_id for m in cmds} <= {"kilobot_7/base_link", C.PING_FRAME}
    # the last markers: the trial's end, robots coloured by whether they found the target
    end = next(e for e in events["/arena_a"] if e["event"] == "end")
    last = {(m.ns, m.id): m for m in markers[-1].markers}
    assert {m.header.frame_id for m in last.values()} == {C.FRAME}
    assert len([k for k in last if k[0] == "robots"]) == 20
    wall = last[("arena", 0)]
    assert math.isclose(max(math.hypot(p.x, p.y) for p in wall.points), cfg.arena_radius_m)
    start = next(e for e in events["/arena_a"] if e["event"] == "start")
    rng = last[("target", 1)]
    assert math.isclose(rng.scale.x, 2 * cfg.detection_range_m)
    assert np.allclose([rng.pose.position.x, rng.pose.position.y], start["target"])
    for i, steps in enumerate(end["first_passage_steps"]):
        colour = tuple(round(c, 3) for c in (last[("robots", i)].color.r,
                                               last[("robots", i)].color.g,
                                               last[("robots", i)].color.b))
        expected = M.COLOUR_FOUND if steps >= 0 else M.COLOUR_SEARCHING
        assert colour == tuple(round(c, 3) for c in expected[:3]), i
        x, y, yaw = end["final_poses"][i]
        body = last[("robots", i)].pose.position
        assert math.isclose(body.x, x + cfg.body_offset_m * math.cos(yaw), abs_tol=1e-9)
        assert math.isclose(body.y, y + cfg.body_offset_m * math.sin(yaw), abs_tol=1e-9)


def test_a_controller_of_ones_own_drives_a_lockstep_trial(tmp_path):
    """examples/own_controller.py follows only the contract; the trial it drives is the world
    stepped directly with its modes."""
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        from own_controller import mode_at
    finally:
        sys.path.remove(str(ROOT / "examples"))
    from msg_tools import contract as C

    seconds, seed = 20.0, 2
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        events = collect_events(node, qos=C.latched_qos())
        own = nodes.start("own", "examples.own_controller", "--robots", "20")
        sim = nodes.start("sim", N.SIMULATOR, "--ros-args", "-p", f"seed:={seed}",
                          "-p", f"trial_length_s:={seconds}", "-p", "reply_timeout_s:=30.0",
                          "-p", "event_subscribers:=1")  # this test's listener
        assert spin_until(ex, lambda: any(e["event"] == "end" for e in events), 300, [own, sim])
    end = next(e for e in events if e["event"] == "end")
    cfg = load_profile(DEFAULT_PROFILE, trial_length_s=seconds)
    world = TrialWorld(cfg, seed, 0, 0)
    while not world.done:
        step = world.step_index
        world.step(np.array([mode_at(step, r) for r in range(cfg.robots)], np.int64))
    assert end["status"] == "completed"
    assert np.array_equal(np.array(end["final_poses"]), world.poses())
    assert np.array_equal(end["first_passage_steps"], world.first_passage_steps)
    # it really turned: nobody's heading is its start heading
    start = TrialWorld(cfg, seed, 0, 0).poses()
    assert not np.allclose(start[:, 2], world.poses()[:, 2])


def test_launch_swarm_prints_a_sentence_and_only_json_on_request(tmp_path):
    from tests.ros_graph import ros_env

    cmd = [sys.executable, "-m", "kilobot_sim.commands", "launch", "swarm", "--trial-length-s", "20",
           "--reply-timeout-s", "30",
           "--processes", "1", "--no-progress", "--log", str(tmp_path / "log.jsonl")]
    out = subprocess.run(cmd, env=ros_env(fresh_domain()), capture_output=True, text=True,
                         timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    # a clean run removes its node logs (before, kilobot-launch-* folders piled up)
    logs = out.stderr.split(", logs in ", 1)[1].split()[0]
    assert not os.path.exists(logs)
    lines = out.stdout.strip().splitlines()
    assert lines[0].startswith("trial 0 completed: ") and lines[0].endswith(
        "of 20 robots found the target within 20 s (profile argos)")
    assert lines[-1].startswith("evaluator: ") and "(profile argos)" in lines[-1]
    assert "null" not in out.stdout
    out = subprocess.run(cmd + ["--json"], env=ros_env(fresh_domain()), capture_output=True,
                         text=True, timeout=300, cwd=ROOT)
    summary = json.loads(out.stdout)  # stdout is the JSON alone (the trial lines on stderr)
    assert summary["schema"] == "kilobot-summary/1" and summary["profile"] == DEFAULT_PROFILE
    # the same trial again: the evaluator's log already holds it and counts it once
    assert summary["trials"] == 1 and summary["n"] == 20
    batch = simulate(load_profile(DEFAULT_PROFILE, trial_length_s=20.0), LMCRWSpec(0.75, 1.8), 1, [0])
    assert summary["n_found"] == int((batch.first_passage_steps[0] >= 0).sum())


def test_summary_sentence():
    from kilobot_sim.nodes.launcher import summary_sentence

    s = {"trials": 2, "n": 40, "n_found": 0, "t_f": None}
    assert summary_sentence(s, 20, 60.0, "paper") == \
        "0 of 40 robots found the target within 60 s over 2 trials; t_f undefined (profile paper)"
    s = {"trials": 1, "n": 20, "n_found": 12, "t_f": 812.34, "lambda": 900.0, "k": 0.9}
    # the evaluator fits simulated seconds: the sentence gives the paper's unit (31/32 of them)
    assert "t_f = 787.0 s (Weibull lambda = 871.9 s" in summary_sentence(s, 20, 3000.0, "argos",
                                                                         31 / 32)
    assert summary_sentence(s, 20, 3000.0, "argos") == (
        "12 of 20 robots found the target within 3000 s over 1 trial; t_f = 812.3 s (Weibull "
        "lambda = 900.0 s, k = 0.900, least squares on the Kaplan-Meier CDF) (profile argos)")


def test_an_integer_for_a_floating_point_parameter_is_one_line_not_a_traceback(tmp_path):
    """The issue's own example, `-p trial_length_s:=60`: refused in one line, exit 2."""
    from tests.ros_graph import ros_env

    out = subprocess.run([sys.executable, "-m", N.SIMULATOR, "--ros-args", "--params-file",
                          str(NODES_YAML), "-p", "trial_length_s:=60"],
                         env=ros_env(fresh_domain()), capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    lines = [ln for ln in out.stderr.splitlines() if "error" in ln]
    assert len(lines) == 1 and "trial_length_s" in lines[0] and "60.0" in lines[0]
