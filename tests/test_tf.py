"""The TF tree: map -> arena on tf_static, arena -> kilobot_<i>/base_link for every robot on tf,
one TFMessage per pose message with its stamp. The conversion is checked on a hand-built pose
array without DDS; the test marked `ros` reads a simulator's tf beside its poses."""
import math
import sys

import numpy as np
import pytest
import yaml

from kilobot_sim import nodes as N
from kilobot_sim.config import load_profile
from msg_tools import contract as C
from tests.ros_cli import ROOT
from tests.ros_graph import fresh_domain, listener, node_processes, spin_until
from tests.test_ros_hygiene import ros_args


def frame_of(transform):
    """(x, y, yaw) of a planar TransformStamped, and the two components a planar yaw leaves 0."""
    t, q = transform.transform.translation, transform.transform.rotation
    return (t.x, t.y, 2 * math.atan2(q.z, q.w)), (t.z, q.x, q.y)


def same_angle(a, b):
    return math.isclose(math.remainder(a - b, 2 * math.pi), 0.0, abs_tol=1e-12)


def assert_frames_equal_poses(tf, poses):
    """Every robot's frame in tf is its pose in the PoseArray, float for float."""
    assert [t.child_frame_id for t in tf.transforms] == [C.robot_frame(i)
                                                         for i in range(len(poses.poses))]
    for t, pose in zip(tf.transforms, poses.poses):
        assert t.header.frame_id == poses.header.frame_id == C.FRAME
        assert t.header.stamp == poses.header.stamp
        assert (t.transform.translation.x, t.transform.translation.y) == \
            (pose.position.x, pose.position.y)
        assert t.transform.rotation == pose.orientation


def test_each_robots_frame_has_its_translation_and_yaw_from_the_pose_array():
    poses = np.array([[0.1, -0.2, 0.0], [-0.35, 0.05, math.pi / 2], [0.0, 0.3, -3.0],
                      [0.25, 0.25, math.pi]])
    stamp = C.step_to_time(17, 0.1)
    tf = C.robot_frames_msg(poses, stamp)
    assert len(tf.transforms) == 4
    for i, t in enumerate(tf.transforms):
        (x, y, yaw), zeros = frame_of(t)
        assert (t.header.frame_id, t.child_frame_id) == ("arena", f"kilobot_{i}/base_link")
        assert (x, y) == (poses[i, 0], poses[i, 1]) and zeros == (0.0, 0.0, 0.0)
        assert same_angle(yaw, poses[i, 2])
        q = t.transform.rotation
        assert math.isclose(q.z ** 2 + q.w ** 2, 1.0)
    assert_frames_equal_poses(tf, C.poses_msg(poses, stamp))


def test_the_static_frame_hangs_the_arena_under_map():
    t, = C.static_frame_msg(C.step_to_time(0, 0.1)).transforms
    assert (t.header.frame_id, t.child_frame_id) == (C.WORLD_FRAME, C.FRAME)
    assert frame_of(t) == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) and t.transform.rotation.w == 1.0


def test_tf_has_tf2_ros_broadcasters_qos():
    """tf2_ros's TransformBroadcaster and TransformListener: QoS(100), reliable and volatile."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    qos = C.tf_qos()
    assert (qos.depth, qos.reliability, qos.durability, qos.history) == (
        100, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE, HistoryPolicy.KEEP_LAST)


def test_without_tf2_msgs_the_simulator_publishes_no_tf(monkeypatch):
    import rclpy

    from kilobot_sim.nodes.simulator import SimulatorNode

    for name in ("tf2_msgs", "tf2_msgs.msg"):
        monkeypatch.setitem(sys.modules, name, None)  # import tf2_msgs raises ImportError
    assert C.robot_frames_msg(np.zeros((2, 3)), C.step_to_time(0, 0.1)) is None
    ctx = rclpy.Context()
    rclpy.init(args=ros_args(lockstep=False), context=ctx, domain_id=fresh_domain())
    try:
        node = SimulatorNode(context=ctx)
        published = {t for t, _ in node.get_publisher_names_and_types_by_node(
            node.get_name(), node.get_namespace())}
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    assert node.tf_pub is None
    assert "/kilobot/poses" in published and not {"/tf", "/tf_static"} & published


def test_the_shipped_rviz_file_shows_the_tf_tree_from_the_arena_frame():
    rviz = yaml.safe_load((ROOT / "rviz" / "kilobots.rviz").read_text())
    manager = rviz["Visualization Manager"]
    tf = [d for d in manager["Displays"] if d["Class"] == "rviz_default_plugins/TF"]
    assert len(tf) == 1 and tf[0]["Enabled"] is True
    assert manager["Global Options"]["Fixed Frame"] == C.FRAME  # the tree's root below map


@pytest.mark.ros
def test_every_robots_frame_on_tf_equals_its_pose_of_the_same_stamp(tmp_path):
    """A 1 s trial (argos: 10 ticks) of 3 robots with pose_rate_hz:=5.0: tf, reliable, brings a
    TFMessage for every pose message (steps 2, 4, ..., 10), and each one best effort delivers
    equals its TFMessage; tf_static has map -> arena."""
    from tests.ros_graph import collect_events

    step_s = load_profile("argos").step_s
    frames, poses, static = {}, {}, []
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        tf_sub = node.create_subscription(
            C.tf_message_type(), C.TOPIC_TF,
            lambda m: frames.setdefault(C.time_to_step(m.transforms[0].header.stamp, step_s), m),
            C.tf_qos())
        poses_sub = node.create_subscription(
            C.PosesMsg, C.TOPIC_POSES,
            lambda m: poses.setdefault(C.time_to_step(m.header.stamp, step_s), m), C.sensor_qos())
        node.create_subscription(C.tf_message_type(), C.TOPIC_TF_STATIC, static.append,
                                 C.static_frame_qos())
        procs = [nodes.start("controllers", N.CONTROLLER, "--robots", "0-2",
                             *ros_args(controller="lmcrw")),
                 nodes.start("simulator", N.SIMULATOR, *ros_args(
                     robots=3, trials=1, trial_length_s=1.0, pose_rate_hz=5.0,
                     event_subscribers=1))]
        # the trial starts once the simulator sees the events reader, announced after these
        assert spin_until(ex, lambda: tf_sub.get_publisher_count() == 1
                          and poses_sub.get_publisher_count() == 1, 120, procs)
        events = collect_events(node)
        assert spin_until(ex, lambda: any(e["event"] == "end" for e in events), 120, procs)
        assert spin_until(ex, lambda: len(frames) == 5 and static, 30, procs)
    assert sorted(frames) == [2, 4, 6, 8, 10]  # one per pose message, at the pose rate
    assert poses and set(poses) <= set(frames)
    for step, msg in poses.items():
        assert_frames_equal_poses(frames[step], msg)
    end = next(e for e in events if e["event"] == "end")
    for t, final in zip(frames[10].transforms, end["final_poses"]):  # the trial's last poses
        (x, y, yaw), _ = frame_of(t)
        assert (x, y) == tuple(final[:2]) and same_angle(yaw, final[2])
    (t,), = [m.transforms for m in static]
    assert (t.header.frame_id, t.child_frame_id) == (C.WORLD_FRAME, C.FRAME)
