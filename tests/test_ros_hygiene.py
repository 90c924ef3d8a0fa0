"""What a ROS 2 user expects of the graph: settable rates that validate their values, parameter
services on every node, the evaluator's log keyed by its namespace, sensor QoS for poses and
markers, /clock at every tick, a DELETEALL per trial, a worker that advertises only the Evaluate
action and logs each goal, and a GA driver kept to its own namespace. The tests marked `ros`
start nodes, each on a ROS domain of its own, and end every process they start."""
import json
import signal

import pytest
import yaml

from kilobot_sim import nodes as N
from kilobot_sim.config import ConfigError, load_profile
from msg_tools import contract as C
from tests.ros_cli import ROOT
from tests.ros_graph import call, collect_summaries, end_event, fresh_domain, listener, \
    node_processes, spin_until


def ros_args(**params):
    out = ["--ros-args"]
    for k, v in params.items():
        out += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
    return out


# ---- the model of the rates, the markers and the .rviz file (no DDS) ----------------------------
@pytest.mark.parametrize("profile, rate, every", [("argos", 0.0, 1), ("argos", 10.0, 1),
                                                  ("argos", 5.0, 2), ("paper", 16.0, 2),
                                                  ("paper", 32 / 3, 3), ("paper", 10.667, 3)])
def test_a_pose_rate_that_divides_the_tick_rate_gives_poses_every_whole_number_of_ticks(
        profile, rate, every):
    from kilobot_sim.nodes.simulator import pose_interval

    assert pose_interval(rate, load_profile(profile).step_s) == every


@pytest.mark.parametrize("profile, rate, named", [("paper", 10.0, "32, 16, 10.6667, 8, 6.4"),
                                                  ("argos", 3.0, "10, 5, 3.33333, 2.5, 2"),
                                                  ("argos", 20.0, "10, 5")])
def test_any_other_pose_rate_is_refused_naming_the_allowed_ones(profile, rate, named):
    from kilobot_sim.nodes.simulator import pose_interval

    with pytest.raises(ConfigError) as err:
        pose_interval(rate, load_profile(profile).step_s)
    assert "\n" not in str(err.value) and named in str(err.value)
    assert str(err.value).startswith(f"pose_rate_hz = {rate!r} is not allowed")


def test_only_a_new_trials_first_marker_array_starts_with_a_deleteall():
    import numpy as np
    from visualization_msgs.msg import Marker

    from msg_tools import contract as C
    from msg_tools import markers as M

    cfg = load_profile("argos")
    args = (cfg, (0.1, 0.2), np.zeros((3, 3)), np.zeros((3, 2)), np.zeros(3, bool),
            C.step_to_time(0, cfg.step_s))
    first, later = M.markers_msg(*args, new_trial=True), M.markers_msg(*args)
    assert first.markers[0].action == Marker.DELETEALL
    assert first.markers[0].header.frame_id == C.FRAME
    assert [m.action for m in first.markers[1:]] == [m.action for m in later.markers]
    assert Marker.DELETEALL not in [m.action for m in later.markers]


def test_the_rviz_displays_read_poses_and_markers_with_the_contracts_sensor_qos():
    """A reliable reader matches no best-effort writer: RViz would show nothing."""
    from rclpy.qos import ReliabilityPolicy

    from msg_tools import contract as C

    rviz = yaml.safe_load((ROOT / "rviz" / "kilobots.rviz").read_text())
    displays = {d["Topic"]["Value"]: d["Topic"] for d in rviz["Visualization Manager"]["Displays"]
                if "Topic" in d}
    qos = C.sensor_qos()
    assert qos.reliability == ReliabilityPolicy.BEST_EFFORT and qos.depth <= 10
    for topic in (C.TOPIC_POSES, C.TOPIC_MARKERS):
        assert displays["/" + topic]["Reliability Policy"] == "Best Effort"
        assert displays["/" + topic]["Depth"] == qos.depth
    assert C.markers_qos() == qos


def test_the_default_log_is_under_the_ros_log_folder_keyed_by_the_nodes_full_name(tmp_path):
    from kilobot_sim.nodes.evaluator import default_log_path

    name = "/arena_a/kilobot_evaluator"
    assert default_log_path(name, {"ROS_LOG_DIR": str(tmp_path)}) == \
        tmp_path / "kilobot_swarm" / "arena_a" / "kilobot_evaluator" / "log.jsonl"
    assert default_log_path(name, {"ROS_HOME": str(tmp_path)}) == \
        tmp_path / "log" / "kilobot_swarm" / "arena_a" / "kilobot_evaluator" / "log.jsonl"
    home = default_log_path("/kilobot_evaluator", {})
    assert home.parts[-5:] == (".ros", "log", "kilobot_swarm", "kilobot_evaluator", "log.jsonl")


# ---- parameters in a node (rclpy in this process, no other process) ----------------------------
@pytest.fixture
def simulator_node():
    import rclpy

    from kilobot_sim.nodes.simulator import SimulatorNode

    ctx = rclpy.Context()
    rclpy.init(args=ros_args(profile="paper", lockstep=False), context=ctx,
               domain_id=fresh_domain())
    node = SimulatorNode(context=ctx)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_rates_are_set_while_the_simulator_runs_and_a_bad_one_is_refused_in_one_line(
        simulator_node):
    from rclpy.parameter import Parameter

    node = simulator_node  # profile paper: 32 ticks per simulated second
    assert (node.pose_rate_hz, node.pose_every) == (0.0, 1)
    refused, = node.set_parameters([Parameter("pose_rate_hz", value=10.0)])
    assert not refused.successful and "\n" not in refused.reason
    assert "10.6667" in refused.reason and "pose_rate_hz = 10.0 is not allowed" in refused.reason
    assert node.get_parameter("pose_rate_hz").value == 0.0 and node.pose_every == 1
    done, = node.set_parameters([Parameter("pose_rate_hz", value=8.0)])
    assert done.successful and node.pose_every == 4
    done, = node.set_parameters([Parameter("marker_rate_hz", value=2.5)])
    assert done.successful and node.marker_rate_hz == 2.5
    out_of_range, = node.set_parameters([Parameter("marker_rate_hz", value=-1.0)])
    assert not out_of_range.successful and node.marker_rate_hz == 2.5
    # what changes results stays read-only
    for name, value in (("seed", 5), ("trial_length_s", 60.0), ("robots", 3)):
        result, = node.set_parameters([Parameter(name, value=value)])
        assert not result.successful and node.get_parameter(name).value != value


def test_an_unallowed_pose_rate_at_start_is_a_config_error():
    import rclpy

    from kilobot_sim.nodes.simulator import SimulatorNode

    ctx = rclpy.Context()
    rclpy.init(args=ros_args(profile="paper", lockstep=False, pose_rate_hz=10.0), context=ctx,
               domain_id=fresh_domain())
    try:
        with pytest.raises(ConfigError, match="pose_rate_hz = 10.0 is not allowed"):
            SimulatorNode(context=ctx)
    finally:
        rclpy.shutdown(context=ctx)


def test_the_ga_driver_takes_workers_of_its_own_namespace_unless_told_otherwise(tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from kilobot_sim.nodes.ga_driver import GADriverNode

    pools = {}
    for anywhere in (False, True):
        ctx = rclpy.Context()
        rclpy.init(args=[*ros_args(checkpoint=tmp_path / f"{anywhere}.jsonl",
                                   workers_in_any_namespace=anywhere), "-r", "__ns:=/lab_a"],
                   context=ctx, domain_id=fresh_domain())
        try:
            node = GADriverNode(context=ctx)
            pools[anywhere] = node.pool(SingleThreadedExecutor(context=ctx)).namespace
            node.destroy_node()
        finally:
            rclpy.shutdown(context=ctx)
    assert pools == {False: "/lab_a", True: None}


# ---- over DDS -----------------------------------------------------------------------------------
def _published_by(node, name, namespace="/"):
    """The topics a node publishes, as this node's graph knows it (empty: node not yet seen)."""
    from rclpy._rclpy_pybind11 import NodeNameNonExistentError

    try:
        return {topic for topic, _ in node.get_publisher_names_and_types_by_node(name, namespace)}
    except NodeNameNonExistentError:
        return set()


def _subscribed_by(node, name, namespace="/"):
    from rclpy._rclpy_pybind11 import NodeNameNonExistentError

    try:
        return {topic for topic, _ in node.get_subscriber_names_and_types_by_node(name, namespace)}
    except NodeNameNonExistentError:
        return set()


@pytest.mark.ros
def test_a_worker_advertises_only_the_evaluate_action_and_logs_each_goal_once(tmp_path):
    """Before, a worker also served the goals as JSON on two std_msgs/String topics
    (<worker>/evaluate/request and /reply) beside the action."""
    from action_msgs.msg import GoalStatus
    from rclpy.action.graph import get_action_server_names_and_types_by_node

    from tests.ros_graph import action_client, evaluate_goal, run_goal

    goal = evaluate_goal("g1", {"name": "lmcrw", "rho": 0.75, "alpha": 1.8}, seed=1,
                         trial_indices=[0, 1], overrides={"trial_length_s": 20.0})
    action = "/worker_7/evaluate/_action/"
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        worker = nodes.start("worker", N.WORKER, "--ros-args", "-r", "__node:=worker_7")
        client = action_client(node, ex, "/worker_7", [worker])
        assert spin_until(ex, lambda: {action + "feedback", action + "status"}
                          <= _published_by(node, "worker_7_action"), 30, [worker])
        # rclpy's own topics (a lifecycle node's transitions among them) and the action's: no
        # request or reply topic, no /clock, no lockstep topic, no phantom publisher
        transitions = "/worker_7" + C.TOPIC_TRANSITION_EVENT_SUFFIX
        assert _published_by(node, "worker_7") == {"/rosout", "/parameter_events", transitions}
        assert _subscribed_by(node, "worker_7") == set()
        assert {t for t in _published_by(node, "worker_7_action")
                if t.startswith("/worker_7/")} == {action + "feedback", action + "status"}
        assert _subscribed_by(node, "worker_7_action") == set()
        assert get_action_server_names_and_types_by_node(node, "worker_7_action", "/") == [
            ("/worker_7/evaluate", ["kilobot_interfaces/action/Evaluate"])]
        assert not [t for t, _ in node.get_topic_names_and_types()
                    if t.startswith("/worker_7/") and not t.startswith(action)
                    and t != transitions]
        assert node.count_publishers("/clock") == 0
        assert node.count_publishers("/kilobot/tick") == 0
        first = run_goal(ex, client, goal, [worker])
        again = run_goal(ex, client, goal, [worker])  # sent again: its stored result, no new goal
        nodes.stop(worker)
    assert [first[0], again[0]] == [GoalStatus.STATUS_SUCCEEDED] * 2
    assert first[1].engine_s == again[1].engine_s
    log = worker.log_path.read_text()
    assert log.count("goal 'g1' accepted") == 1, log
    assert log.count("goal 'g1' done:") == 1, log  # one run (the action logs each goal)


@pytest.mark.ros
def test_two_evaluators_in_two_namespaces_started_from_one_folder_keep_two_logs(
        tmp_path, monkeypatch):
    """The evaluator in /arena_a also runs on use_sim_time:=true with no /clock: its timer
    (which refits the summary) is wall time, so the summary still follows the log."""
    from msg_tools import contract as C

    work, ros_logs = tmp_path / "work", tmp_path / "ros_logs"
    work.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("ROS_LOG_DIR", str(ros_logs))
    summaries = {}
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        procs = []
        for ns, sim_time in (("arena_a", True), ("arena_b", False)):
            procs.append(nodes.start(f"evaluator_{ns}", N.EVALUATOR,
                                     *ros_args(use_sim_time=sim_time), "-r", f"__ns:=/{ns}"))
            summaries[ns] = collect_summaries(node, f"/{ns}/{C.TOPIC_SUMMARY}")
        assert spin_until(ex, lambda: all(summaries.values()), 120, procs)
        events = node.create_publisher(C.EventMsg, f"/arena_a/{C.TOPIC_TRIAL_EVENTS}",
                                       C.events_qos())
        assert spin_until(ex, lambda: events.get_subscription_count() == 1, 30, procs)
        events.publish(end_event(0, [5, -1], n_steps=10, step_s=0.1))
        assert spin_until(ex, lambda: summaries["arena_a"][-1]["trials"] == 1, 30, procs)
        for p in procs:
            nodes.stop(p, signal.SIGINT)
            assert p.returncode == 0, p.log_path.read_text()[-2000:]
    assert list(work.iterdir()) == []  # nothing in the folder they were started from
    logs = {ns: ros_logs / "kilobot_swarm" / ns / "kilobot_evaluator" / "log.jsonl"
            for ns in summaries}
    trials = {ns: [json.loads(line) for line in path.read_text().splitlines()
                   if json.loads(line)["type"] == "trial"] for ns, path in logs.items()}
    assert [t["trial"] for t in trials["arena_a"]] == [0] and trials["arena_b"] == []
    assert summaries["arena_b"][-1]["trials"] == 0


@pytest.mark.ros
def test_controller_nodes_answer_parameter_queries(tmp_path):
    from rcl_interfaces.srv import GetParameters, ListParameters

    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        ctrl = nodes.start("controllers", N.CONTROLLER, "--robots", "0-1",
                           *ros_args(controller="lmcrw", rho=0.5))
        names = call(node, ex, ListParameters, "/kilobot_1/list_parameters",
                     ListParameters.Request()).result.names
        assert {"rho", "alpha", "controller", "robot_id", "profile"} <= set(names)
        got = call(node, ex, GetParameters, "/kilobot_1/get_parameters",
                   GetParameters.Request(names=["rho", "robot_id"])).values
        assert (got[0].double_value, got[1].integer_value) == (0.5, 1)
        assert ctrl.poll() is None


@pytest.mark.ros
def test_clock_at_every_tick_poses_at_the_rate_set_and_a_deleteall_per_trial(tmp_path):
    """Two 1 s trials (argos: 10 ticks each) with pose_rate_hz:=5.0, read best effort as the
    contract says: /clock gives every tick of each trial, the poses every second tick, and each
    trial's first marker array starts with a DELETEALL."""
    from rclpy.qos import QoSProfile
    from visualization_msgs.msg import Marker

    from msg_tools import contract as C
    from tests.ros_graph import collect_events

    step_s = load_profile("argos").step_s
    clock, poses, markers = [], [], []
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        node.create_subscription(C.ClockMsg, C.TOPIC_CLOCK,
                                 lambda m: clock.append(C.time_to_step(m.clock, step_s)),
                                 QoSProfile(depth=1000))
        node.create_subscription(C.PosesMsg, C.TOPIC_POSES,
                                 lambda m: poses.append(C.time_to_step(m.header.stamp, step_s)),
                                 C.sensor_qos())
        node.create_subscription(C.MarkersMsg, C.TOPIC_MARKERS,
                                 lambda m: markers.append([k.action for k in m.markers]),
                                 C.markers_qos())
        events = collect_events(node)
        procs = [nodes.start("controllers", N.CONTROLLER, "--robots", "0-2",
                             *ros_args(controller="lmcrw")),
                 nodes.start("simulator", N.SIMULATOR, *ros_args(
                     robots=3, trials=2, trial_length_s=1.0, pose_rate_hz=5.0,
                     marker_rate_hz=1000.0, event_subscribers=1))]
        assert spin_until(ex, lambda: sum(e["event"] == "end" for e in events) == 2, 120, procs)
        assert spin_until(ex, lambda: procs[1].poll() is not None, 60)
    assert procs[1].returncode == 0, procs[1].log_path.read_text()[-2000:]
    assert clock == list(range(11)) * 2
    # best effort may drop a message on a loaded machine: what comes is every second tick
    assert poses and set(poses) <= {2, 4, 6, 8, 10} and len(poses) >= 5
    clears = [i for i, m in enumerate(markers) if Marker.DELETEALL in m]
    assert 1 <= len(clears) <= 2 and all(markers[i][0] == Marker.DELETEALL for i in clears)
    assert all(m.count(Marker.DELETEALL) == 1 for m in markers if Marker.DELETEALL in m)


@pytest.mark.ros
def test_a_pool_kept_to_a_namespace_discovers_only_the_workers_there(tmp_path):
    """What the GA driver's pool does by default: of two workers on the domain, one in its
    namespace and one in another, it takes only the first; without a namespace, both."""
    from kilobot_sim.nodes.worker_pool import WorkerPool

    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        procs = [nodes.start(f"worker_{ns}", N.WORKER, "--ros-args", "-r", f"__ns:=/{ns}",
                             "-r", "__node:=worker_0") for ns in ("lab_a", "lab_b")]
        own, anywhere = WorkerPool(node, ex, namespace="/lab_a"), WorkerPool(node, ex)
        both = {"/lab_a/worker_0", "/lab_b/worker_0"}
        assert spin_until(ex, lambda: own.discover() or anywhere.discover()
                          or set(anywhere.core.workers) == both, 60, procs)
        own.discover()  # after both servers answer
        assert set(own.core.workers) == {"/lab_a/worker_0"}
        assert set(anywhere.core.workers) == {"/lab_a/worker_0", "/lab_b/worker_0"}


@pytest.mark.ros
def test_a_pose_rate_set_during_a_lockstep_trial_is_used_from_then_on(tmp_path):
    """ros2 param set's service call, answered while the trial runs: a refused rate leaves the
    poses at every tick, an allowed one (argos: 2 Hz, every 5th tick) takes over for the rest."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    from msg_tools import contract as C
    from tests.ros_graph import collect_events

    step_s = load_profile("argos").step_s
    poses, replies = [], []

    def rate(value):
        value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
        return SetParameters.Request(parameters=[Parameter(name="pose_rate_hz", value=value)])

    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        node.create_subscription(C.PosesMsg, C.TOPIC_POSES,
                                 lambda m: poses.append(C.time_to_step(m.header.stamp, step_s)),
                                 C.sensor_qos())
        procs = [nodes.start("controllers", N.CONTROLLER, "--robots", "0-2",
                             *ros_args(controller="lmcrw")),
                 nodes.start("simulator", N.SIMULATOR, *ros_args(
                     robots=3, trials=1, trial_length_s=300.0, event_subscribers=1))]
        client = node.create_client(SetParameters, "/kilobot_simulator/set_parameters")
        assert spin_until(ex, client.service_is_ready, 60, procs)
        events = collect_events(node)  # the simulator starts the trial once it sees this reader
        assert spin_until(ex, lambda: len(poses) >= 3, 120, procs)
        for value in (3.0, 2.0):
            future = client.call_async(rate(value))
            assert spin_until(ex, future.done, 60, procs)
            replies.append((future.result().results[0], poses[-1]))
        assert spin_until(ex, lambda: any(e["event"] == "end" for e in events), 300, procs)
    refused, done = replies
    assert not refused[0].successful and "10, 5, 3.33333" in refused[0].reason
    assert done[0].successful
    assert done[1] < 2995, "the trial ended before the rate was set"
    before, later = poses[:poses.index(done[1]) + 1], poses[poses.index(done[1]) + 1:]
    assert any(b - a == 1 for a, b in zip(before, before[1:]))  # every tick, the refusal too
    odd = [i for i, step in enumerate(later) if step % 5]  # any still on their way at the reply
    tail = later[odd[-1] + 1:] if odd else later
    assert len(tail) >= 10 and all(step % 5 == 0 for step in tail)
