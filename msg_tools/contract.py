"""The ROS contract: every topic and service name, message type, QoS, unit and conversion.

No other module spells a topic name. Only standard message types are used; where a payload needs
more structure than they offer it is JSON in std_msgs/String with a versioned schema name, or a
std_msgs multi-array whose element order is fixed here.

Every name is relative, so `--ros-args -r __ns:=/arena_a` (or a launch file's namespace) moves a
whole swarm, simulator, controllers and evaluator, under /arena_a; below, names are shown as they
resolve in the root namespace.

Topics (all reliable unless noted; times are simulated seconds, lengths metres, angles radians):
  clock                     rosgraph_msgs/Clock     simulated time at every tick (each trial starts
                                                    again at 0), for use_sim_time tools (not a
                                                    barrier: rclpy reads it best effort, depth 1)
  kilobot/tick              std_msgs/Int64MultiArray  lockstep tick: [seed, evaluation, trial, step]
  kilobot_<i>/cmd_vel       geometry_msgs/TwistStamped  robot i's motor command for a tick, in the
                                                    robot's frame kilobot_<i>/base_link; its
                                                    header.stamp is the simulated time of that
                                                    tick's start (step * step_s), so it names the tick
  kilobot/poses             geometry_msgs/PoseArray  all robots' reference points, frame "arena";
                                                    sensor QoS (best effort, depth SENSOR_DEPTH)
  kilobot/target            geometry_msgs/PoseStamped  the target's centre, frame "arena"
  kilobot/markers           visualization_msgs/MarkerArray  for RViz, frame "arena": the arena wall,
                                                    the target and its detection range, each robot
                                                    as a disk with a heading arrow, green once it
                                                    has found the target; the first array of a
                                                    trial starts with a DELETEALL; sensor QoS
  kilobot/hits              std_msgs/Float64MultiArray  a first passage: [trial, robot, time_s, x, y]
  kilobot/trial_events      std_msgs/String          JSON, schema kilobot-trial-event/1
  kilobot/summary           std_msgs/String          JSON, schema kilobot-summary/1
  tf_static                 tf2_msgs/TFMessage       map -> arena (identity), only where tf2_msgs
                                                    is importable (a full ROS install)

Motor commands on cmd_vel (the simulator maps them to wheels and adds the robot's bias):
  stop      linear.x = 0,            angular.z = 0
  straight  linear.x = v,            angular.z = 0
  left      linear.x = w * L / 2,    angular.z = +w     (pivot on the left wheel)
  right     linear.x = w * L / 2,    angular.z = -w     (pivot on the right wheel)
with v = 0.01 m/s, w = pi/4 rad/s and wheel base L = 0.025 m (the profile's values).

Evaluate protocol (an action on two standard topics per worker; payloads in msg_tools.evaluate):
  <worker>/evaluate/request  std_msgs/String  JSON kilobot-evaluate-request/2: a goal
                                               (op "evaluate", with its client-chosen id) or a
                                               cancel (op "cancel", id); reliable, depth 1000
  <worker>/evaluate/reply     std_msgs/String  JSON kilobot-evaluate-reply/1: accepted, busy,
                                               refused, progress, done, cancelled or failed, each
                                               with the goal's id and sha256; reliable, depth 1000
  A request and its id travel in one message; a worker queues goals (up to its
  `max_queued_requests`, then it answers busy), runs them one at a time off its executor thread,
  in chunks of trials with a cancel check between chunks, and never dies of a request.

Services:
  kilobot_evaluator/summary std_srvs/Trigger  the evaluator's current summary as JSON

QoS: state topics (target, summary) are latched (transient local) with depth 1, so a late
subscriber sees only the current value; the trial-event log is reliable and transient local
with depth EVENT_DEPTH on both sides, so a burst or a stalled evaluator loses nothing; poses and
markers (what displays show) use sensor QoS: best effort, depth SENSOR_DEPTH, so a slow display
never holds a writer back (a reliable reader of them matches nothing: read them best effort);
every other topic is reliable with depth QUEUE_DEPTH.
"""
from __future__ import annotations

import json
import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, Quaternion, TwistStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray, Int64MultiArray, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from kilobot_controllers.kernels import LEFT, RIGHT, STOP, STRAIGHT

# message and service types of each topic and service below
TickMsg = Int64MultiArray
CmdMsg = TwistStamped
PosesMsg = PoseArray
TargetMsg = PoseStamped
HitMsg = Float64MultiArray
EventMsg = String
SummaryMsg = String
ClockMsg = Clock
EvaluateRequestMsg = String
EvaluateReplyMsg = String
MarkersMsg = MarkerArray
SummarySrv = Trigger

FRAME = "arena"
#: the parent of FRAME on tf_static (RViz's default fixed frame)
WORLD_FRAME = "map"
# relative names: a namespace (-r __ns:=/arena_a) moves them all
TOPIC_CLOCK = "clock"
TOPIC_TICK = "kilobot/tick"
TOPIC_POSES = "kilobot/poses"
TOPIC_TARGET = "kilobot/target"
TOPIC_MARKERS = "kilobot/markers"
TOPIC_HITS = "kilobot/hits"
TOPIC_TRIAL_EVENTS = "kilobot/trial_events"
TOPIC_SUMMARY = "kilobot/summary"
TOPIC_TF_STATIC = "tf_static"
TOPIC_EVALUATE_REQUEST = "~/evaluate/request"  # private: each worker's <worker>/evaluate/request
TOPIC_EVALUATE_REPLY = "~/evaluate/reply"  # private: each worker's <worker>/evaluate/reply
EVALUATE_REQUEST_SUFFIX = "/evaluate/request"
EVALUATE_REPLY_SUFFIX = "/evaluate/reply"
SERVICE_SUMMARY = "kilobot_evaluator/summary"
EVALUATOR_NODE = "kilobot_evaluator"

SCHEMA_TRIAL_EVENT = "kilobot-trial-event/1"
SCHEMA_SUMMARY = "kilobot-summary/1"
# the evaluate protocol's schemas live with its payloads (msg_tools.evaluate, which imports no ROS)
from msg_tools.evaluate import SCHEMA_EVALUATE_REPLY, SCHEMA_EVALUATE_REQUEST  # noqa: E402, F401

#: a tick whose trial is PING_TRIAL asks every robot to answer once, with frame_id PING_FRAME;
#: the simulator repeats it until all have answered, so it starts only when every robot hears it
PING_TRIAL = -1
PING_FRAME = "ping"

#: depth of reliable queues: a burst of 20+ robots answering one tick must never be dropped
QUEUE_DEPTH = 1000
#: depth of the trial-event log on both sides: far more than any burst a run can make
EVENT_DEPTH = 10_000
#: depth of the sensor-like topics (poses, markers): a display wants the newest, not a backlog
SENSOR_DEPTH = 5


def robot_name(robot: int) -> str:
    return f"kilobot_{robot}"


def cmd_vel_topic(robot: int) -> str:
    return f"{robot_name(robot)}/cmd_vel"


def robot_frame(robot: int) -> str:
    """The robot's own frame, in which its cmd_vel is expressed."""
    return f"{robot_name(robot)}/base_link"


def reliable_qos(depth: int = QUEUE_DEPTH):
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE)


def quiet_publisher():
    """No QoS-event handlers: each would join every wait set of the lockstep's hot loop."""
    from rclpy.event_handler import PublisherEventCallbacks

    return PublisherEventCallbacks(use_default_callbacks=False)


def quiet_subscription():
    from rclpy.event_handler import SubscriptionEventCallbacks

    return SubscriptionEventCallbacks(use_default_callbacks=False)


def sensor_qos():
    """Poses and markers: best effort, volatile, SENSOR_DEPTH deep (as rclpy's sensor data)."""
    return QoSProfile(depth=SENSOR_DEPTH, reliability=ReliabilityPolicy.BEST_EFFORT,
                      history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.VOLATILE)


def latched_qos():
    """Reliable and transient-local with depth 1: a late subscriber gets the current value only."""
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def events_qos():
    """The trial-event log: reliable, transient local, EVENT_DEPTH deep on writer and reader, so
    neither a burst nor a stalled reader drops an event (the evaluator ignores repeats)."""
    return QoSProfile(depth=EVENT_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def evaluate_qos():
    """The evaluate protocol's topics: reliable, volatile, QUEUE_DEPTH deep."""
    return reliable_qos()


def evaluate_request_topic(worker: str) -> str:
    """/<worker>/evaluate/request for a worker's fully qualified node name."""
    return worker.rstrip("/") + EVALUATE_REQUEST_SUFFIX


def evaluate_reply_topic(worker: str) -> str:
    return worker.rstrip("/") + EVALUATE_REPLY_SUFFIX


# ---- parameters ---------------------------------------------------------------------------------
def declare_read_only(node, name: str, default, description: str, lo=None, hi=None,
                      choices=None, read_only: bool = True):
    """Declare a read-only parameter with its description and, for numbers, its range; return
    its value. A value of the wrong type or outside the range raises ConfigError (one line).
    With read_only=False it is settable at run time (declare_settable)."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    from kilobot_sim.config import ConfigError, range_text

    desc = ParameterDescriptor(description=description, read_only=read_only)
    if choices:
        desc.additional_constraints = "one of " + ", ".join(map(str, choices))
    ranged = lo is not None and hi is not None and not isinstance(default, bool)
    if ranged:
        if isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        elif isinstance(default, float):
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                            to_value=float(hi), step=0.0)]
    allowed = ("one of " + ", ".join(map(str, choices)) if choices else
               range_text(lo, hi, integer=isinstance(default, int)) if ranged else
               f"a {type(default).__name__}")
    if isinstance(default, float) and not choices:
        allowed += ", written with a decimal point (e.g. 60.0: ROS refuses an integer here)"
    try:
        value = node.declare_parameter(name, default, desc).value
    except (InvalidParameterTypeException, InvalidParameterValueException):
        raise ConfigError(name, "the value given", allowed) from None
    if choices is not None and value not in choices:
        raise ConfigError(name, value, allowed)
    return value


def declare_settable(node, name: str, default, description: str, lo=None, hi=None,
                     choices=None):
    """A parameter that `ros2 param set` may change while the node runs (one that changes no
    result: a rate, a display); its checks at run time are on_parameters_set's."""
    return declare_read_only(node, name, default, description, lo, hi, choices, read_only=False)


def on_parameters_set(node, checks: dict, apply) -> None:
    """Run-time changes of settable parameters: rclpy first refuses a wrong type or a value out
    of the declared range; then checks[name](value) gives a one-line reason to refuse (the old
    value stays) or None (a check of None: the range is all), and once every value of a request
    has passed, apply(name, value) puts each one of `checks` to use."""
    from rcl_interfaces.msg import SetParametersResult

    def validate(parameters):
        for parameter in parameters:
            check = checks.get(parameter.name)
            reason = check(parameter.value) if check is not None else None
            if reason:
                return SetParametersResult(successful=False,
                                           reason=f"{parameter.name} = {parameter.value!r} is "
                                                  f"not allowed: {reason}")
        return SetParametersResult(successful=True)

    def applied(parameters):
        for parameter in parameters:
            if parameter.name in checks:
                apply(parameter.name, parameter.value)

    node.add_on_set_parameters_callback(validate)
    node.add_post_set_parameters_callback(applied)


# ---- time ---------------------------------------------------------------------------------------
def step_to_time(step: int, step_s: float):
    """builtin_interfaces/Time of a step's start (exact for steps of whole nanoseconds)."""
    ns = step * int(round(step_s * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def time_to_step(stamp, step_s: float) -> int:
    ns = stamp.sec * 1_000_000_000 + stamp.nanosec
    return int(round(ns / round(step_s * 1e9)))


# ---- ticks --------------------------------------------------------------------------------------
def tick_msg(seed: int, evaluation: int, trial: int, step: int):
    return TickMsg(data=[seed, evaluation, trial, step])


def tick_fields(msg) -> tuple[int, int, int, int]:
    seed, evaluation, trial, step = (int(v) for v in msg.data)
    return seed, evaluation, trial, step


# ---- motor commands -----------------------------------------------------------------------------
def mode_to_twist(mode: int, step: int, cfg, robot: int):
    msg = CmdMsg()
    msg.header.stamp = step_to_time(step, cfg.step_s)
    msg.header.frame_id = robot_frame(robot)
    w = cfg.turn_rate_rad_per_s
    if mode == STRAIGHT:
        msg.twist.linear.x = cfg.straight_speed_m_per_s
    elif mode in (LEFT, RIGHT):
        msg.twist.linear.x = w * cfg.wheel_base_m / 2
        msg.twist.angular.z = w if mode == LEFT else -w
    return msg


def twist_to_mode(msg) -> int:
    """The motor mode a Twist asks for: any rotation is a pivot, else any motion is straight."""
    z, x = msg.twist.angular.z, msg.twist.linear.x
    if z > 1e-9:
        return LEFT
    if z < -1e-9:
        return RIGHT
    return STRAIGHT if x > 1e-9 else STOP


# ---- poses, target, hits ------------------------------------------------------------------------
def _quaternion_z(yaw: float):
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def poses_msg(poses: np.ndarray, stamp):
    msg = PosesMsg()
    msg.header.stamp = stamp
    msg.header.frame_id = FRAME
    for x, y, yaw in poses:
        p = Pose()
        p.position.x, p.position.y = float(x), float(y)
        p.orientation = _quaternion_z(float(yaw))
        msg.poses.append(p)
    return msg


def target_msg(target, stamp):
    msg = TargetMsg()
    msg.header.stamp = stamp
    msg.header.frame_id = FRAME
    msg.pose.position.x, msg.pose.position.y = float(target[0]), float(target[1])
    msg.pose.orientation.w = 1.0
    return msg


def hit_msg(trial: int, robot: int, time_s: float, x: float, y: float):
    return HitMsg(data=[float(trial), float(robot), float(time_s), float(x), float(y)])


def hit_fields(msg) -> dict:
    trial, robot, time_s, x, y = msg.data
    return {"trial": int(trial), "robot": int(robot), "time_s": float(time_s), "x_m": x, "y_m": y}


# ---- JSON payloads ------------------------------------------------------------------------------
def json_msg(payload: dict):
    return String(data=json.dumps(payload))


def trial_event(event: str, **fields) -> dict:
    return {"schema": SCHEMA_TRIAL_EVENT, "event": event, **fields}


def parse_json(text: str, schema: str) -> dict:
    """Parse a payload and check its schema; raise ValueError with a one-line reason."""
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, TypeError) as exc:
        raise ValueError(f"not valid JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("schema") != schema:
        raise ValueError(f"expected a JSON object with schema {schema!r}")
    return data


# ---- RViz: the markers' QoS (their content: msg_tools.markers) and the static frame -------------
def markers_qos():
    """Sensor QoS (the shipped .rviz file's MarkerArray display reads them best effort)."""
    return sensor_qos()


def static_frame_msg(stamp):
    """tf2_msgs/TFMessage with WORLD_FRAME -> FRAME (identity), or None where tf2_msgs is not
    importable (the PyPI wheel set has no tf2_msgs; the shipped .rviz file sets FRAME as the
    fixed frame instead)."""
    try:
        from geometry_msgs.msg import TransformStamped
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    t = TransformStamped()
    t.header.stamp = stamp
    t.header.frame_id = WORLD_FRAME
    t.child_frame_id = FRAME
    t.transform.rotation.w = 1.0
    return TFMessage(transforms=[t])


def static_frame_qos():
    """tf_static's QoS (as tf2_ros uses it): reliable, transient local, depth 1."""
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.TRANSIENT_LOCAL)
