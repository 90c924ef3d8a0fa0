"""The ROS contract: every topic and service name, message type, QoS, unit and conversion.

No other module spells a topic name. The lockstep's own payloads (tick, hits, trial events,
summary) are the typed messages of kilobot_interfaces (interfaces/, built by the README's set-up
or colcon), so `ros2 topic echo` and `ros2 interface show` see their fields; everything else is a
standard message type. The lockstep nodes need kilobot_interfaces: where it is missing, the first
use of a typed name (TickMsg, tick_msg, ...) raises InterfacesMissing, one line saying how to
build it, and a node's main() ends with that line.

Every name is relative, so `--ros-args -r __ns:=/arena_a` (or a launch file's namespace) moves a
whole swarm, simulator, controllers and evaluator, under /arena_a; below, names are shown as they
resolve in the root namespace.

Topics (all reliable unless noted; times are simulated seconds, lengths metres, angles radians):
  clock                     rosgraph_msgs/Clock     simulated time at every tick (each trial starts
                                                    again at 0), for use_sim_time tools (not a
                                                    barrier: rclpy reads it best effort, depth 1)
  kilobot/tick              kilobot_interfaces/Tick  lockstep tick: seed, evaluation, trial (PING_TRIAL
                                                    for the readiness ping) and step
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
  kilobot/hits              kilobot_interfaces/Hit   a first passage: trial, robot, time_s, x, y
  kilobot/trial_events      kilobot_interfaces/TrialEvent  a trial's START (set-up: profile,
                                                    target) or END (status, steps done, first
                                                    passage steps, final poses, failed and
                                                    stopped robots, wall_s)
  kilobot/summary           kilobot_interfaces/Summary  the evaluator's fits over every completed
                                                    trial it logged (a FirstPassageFit)
  tf                        tf2_msgs/TFMessage       arena -> kilobot_<i>/base_link for every
                                                    robot, one message per pose message (its stamp,
                                                    its rate); as tf2_ros broadcasts (reliable,
                                                    depth TF_DEPTH); only where tf2_msgs is
                                                    importable (a ROS install, or the set-up's)
  tf_static                 tf2_msgs/TFMessage       map -> arena (identity), only there too

Motor commands on cmd_vel (the simulator maps them to wheels and adds the robot's bias):
  stop      linear.x = 0,            angular.z = 0
  straight  linear.x = v,            angular.z = 0
  left      linear.x = w * L / 2,    angular.z = +w     (pivot on the left wheel)
  right     linear.x = w * L / 2,    angular.z = -w     (pivot on the right wheel)
with v = 0.01 m/s, w = pi/4 rad/s and wheel base L = 0.025 m (the profile's values).

Evaluate protocol (one typed action per worker; the goal's checks in msg_tools.evaluate):
  <worker>/evaluate          kilobot_interfaces/action/Evaluate  a goal names the strategy, the
                                               world and the trials, with a client-chosen
                                               request_id; its feedback counts the trials done,
                                               its result carries the first passages and fits
                                               (kilobot_sim.nodes.evaluate_action); the worker
                                               pool (kilobot_sim.nodes.worker_pool) is its client
  A worker serves nothing else of its own: no request or reply topic (the JSON texts of
  msg_tools.evaluate are the server's internal form, never on the wire). It queues goals (up to
  its `max_queued_requests`, then it answers busy), runs them one at a time off its executor
  thread, in chunks of trials with a cancel check between chunks, and never dies of a goal. A
  goal re-sent with a request_id the worker holds runs once, and every goal of that id ends with
  its result; each result's sha256 is that of evaluate_goal_text(goal, request_id), which the
  client checks.

Services:
  kilobot_evaluator/summary kilobot_interfaces/GetSummary  refit now, and answer the summary
                                               (a kilobot_interfaces/Summary, the one the
                                               latched topic carries; summary_fields gives its
                                               dict, schema kilobot-summary/1, with the evaluator
                                               log's names t_f, lambda, k, ...)

The dict forms of a trial event and the summary (trial_event_fields, summary_fields) are the
evaluator's log records and the launcher's output: the evaluator's log stays JSON lines, so a log
written before the typed topics still resumes.

QoS: state topics (target, summary) are latched (transient local) with depth 1, so a late
subscriber sees only the current value; the trial-event log is reliable and transient local
with depth EVENT_DEPTH on both sides, so a burst or a stalled evaluator loses nothing; poses and
markers (what displays show) use sensor QoS: best effort, depth SENSOR_DEPTH, so a slow display
never holds a writer back (a reliable reader of them matches nothing: read them best effort);
tf and tf_static keep tf2_ros's QoS (tf_qos, static_frame_qos); every other topic is reliable
with depth QUEUE_DEPTH.

TF is relative like every name: a namespaced swarm keeps its own tree on <ns>/tf and
<ns>/tf_static with unprefixed frames, as a namespaced robot_state_publisher does; a tf2 tool
reads it remapped (`--ros-args -r /tf:=/arena_a/tf -r /tf_static:=/arena_a/tf_static`).
"""
from __future__ import annotations

import json
import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import (Pose, PoseArray, PoseStamped, Quaternion, TransformStamped,
                               TwistStamped)
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from visualization_msgs.msg import MarkerArray

from kilobot_controllers.kernels import LEFT, RIGHT, STOP, STRAIGHT

# message and service types of each topic and service below; TickMsg, HitMsg, EventMsg,
# SummaryMsg and SummarySrv are kilobot_interfaces' Tick, Hit, TrialEvent, Summary and
# GetSummary, looked up on first use
# (__getattr__ below): a module that imports this one runs where the interfaces are not built
# until it uses one of them
CmdMsg = TwistStamped
PosesMsg = PoseArray
TargetMsg = PoseStamped
ClockMsg = Clock
MarkersMsg = MarkerArray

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
TOPIC_TF = "tf"
TOPIC_TF_STATIC = "tf_static"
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
#: depth of tf, as tf2_ros's TransformBroadcaster and TransformListener use it
TF_DEPTH = 100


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


# ---- parameters ---------------------------------------------------------------------------------
def declare_read_only(node, name: str, default, description: str, lo=None, hi=None,
                      choices=None, read_only: bool = True):
    """Declare a read-only parameter with its description and, for numbers, its range; return
    its value (one declared already is read and checked again). A value of the wrong type or
    outside the range raises ConfigError (one line).
    With read_only=False it is settable at run time (declare_settable)."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    from kilobot_controllers.base import ConfigError, range_text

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
        # declared already: a lifecycle node configured again after a cleanup reads it again
        value = (node.get_parameter(name).value if node.has_parameter(name) else
                 node.declare_parameter(name, default, desc).value)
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
    """kilobot_interfaces/Tick: the tick's seed, evaluation, trial (PING_TRIAL for the
    handshake) and step (its start is step * step_s simulated seconds)."""
    return typed_interfaces().Tick(seed=int(seed), evaluation=int(evaluation), trial=int(trial),
                                   step=int(step))


def tick_fields(msg) -> tuple[int, int, int, int]:
    """(seed, evaluation, trial, step) of a kilobot_interfaces/Tick."""
    return msg.seed, msg.evaluation, msg.trial, msg.step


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
    """kilobot_interfaces/Hit: robot's first passage in trial at time_s simulated seconds from
    the trial's start, at (x, y) metres in frame FRAME."""
    return typed_interfaces().Hit(trial=int(trial), robot=int(robot), time_s=float(time_s),
                                  x=float(x), y=float(y))


def hit_fields(msg) -> dict:
    """A kilobot_interfaces/Hit as the evaluator logs it: trial, robot, time_s (s), x_m and
    y_m (m)."""
    return {"trial": int(msg.trial), "robot": int(msg.robot), "time_s": float(msg.time_s),
            "x_m": float(msg.x), "y_m": float(msg.y)}


def trial_event(event: str, **fields) -> dict:
    """A trial event's dict (schema SCHEMA_TRIAL_EVENT): what trial_event_msg sends."""
    return {"schema": SCHEMA_TRIAL_EVENT, "event": event, **fields}


# ---- RViz and tf2: the markers' QoS (their content: msg_tools.markers), the TF tree -----------
def markers_qos():
    """Sensor QoS (the shipped .rviz file's MarkerArray display reads them best effort)."""
    return sensor_qos()


def tf_message_type():
    """tf2_msgs/TFMessage, or None where tf2_msgs is not importable (the PyPI wheel set has
    none; the set-up builds it from interfaces/tf2_msgs): then no TF is published, and the
    shipped .rviz file's fixed frame is FRAME, which needs none."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    return TFMessage


def _transform(parent: str, child: str, stamp, x=0.0, y=0.0, yaw=0.0):
    """parent -> child: a translation (x, y) and a rotation by yaw about z (as _quaternion_z)."""
    t = TransformStamped()
    header, transform = t.header, t.transform
    header.stamp, header.frame_id, t.child_frame_id = stamp, parent, child
    transform.translation.x, transform.translation.y = x, y
    transform.rotation.z, transform.rotation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return t


def static_frame_msg(stamp):
    """tf2_msgs/TFMessage with WORLD_FRAME -> FRAME (identity), or None without tf2_msgs."""
    TFMessage = tf_message_type()
    if TFMessage is None:
        return None
    return TFMessage(transforms=[_transform(WORLD_FRAME, FRAME, stamp)])


def robot_frames_msg(poses: np.ndarray, stamp):
    """tf2_msgs/TFMessage with FRAME -> robot_frame(i) for every robot i: row i of poses
    (robots x (x, y, yaw), as poses_msg takes it) as translation and yaw, the same floats as
    pose i of poses_msg(poses, stamp); None without tf2_msgs."""
    TFMessage = tf_message_type()
    if TFMessage is None:
        return None
    return TFMessage(transforms=[_transform(FRAME, robot_frame(i), stamp, x, y, yaw)
                                 for i, (x, y, yaw) in enumerate(poses.tolist())])


def tf_qos():
    """tf's QoS, tf2_ros's DynamicBroadcasterQoS: reliable, volatile, depth TF_DEPTH."""
    return reliable_qos(TF_DEPTH)


def static_frame_qos():
    """tf_static's QoS (as tf2_ros uses it): reliable, transient local, depth 1."""
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST, durability=DurabilityPolicy.TRANSIENT_LOCAL)


# ---- typed messages: kilobot_interfaces (interfaces/, built by tools/build_interfaces.sh) -------
# The tick, the hits, the trial events, the summary and the evaluate action. Imported here only,
# and only where used: the model never sees them.
class InterfacesMissing(ImportError):
    """kilobot_interfaces is not importable; the message says how to build it (one line)."""


_interfaces = None
#: the typed topics' message types, as kilobot_interfaces names them
_TYPED = {"TickMsg": "Tick", "HitMsg": "Hit", "EventMsg": "TrialEvent", "SummaryMsg": "Summary"}


def typed_interfaces():
    """The kilobot_interfaces message module; InterfacesMissing saying how to build it."""
    global _interfaces
    if _interfaces is None:
        try:
            import kilobot_interfaces.msg
        except ImportError as exc:
            raise InterfacesMissing(f"kilobot_interfaces is not built in this environment "
                                    f"({exc}): run `bash tools/build_interfaces.sh .venv`, or "
                                    "build interfaces/ with colcon (docs/ros.md)") from None
        _interfaces = kilobot_interfaces.msg
    return _interfaces


def __getattr__(name: str):
    """TickMsg, HitMsg, EventMsg, SummaryMsg, SummarySrv: the typed messages and the summary
    service, imported on first use."""
    if name in _TYPED:
        return getattr(typed_interfaces(), _TYPED[name])
    if name == "SummarySrv":
        typed_interfaces()
        from kilobot_interfaces.srv import GetSummary

        return GetSummary
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


#: a first-passage fit's keys (FirstPassageFit.summary) as kilobot_interfaces/FirstPassageFit
#: holds them: its three Weibull fits (t_f, scale, shape) and the counts
_WEIBULL_FITS = {"least_squares": ("t_f", "lambda", "k"),
                 "mle": ("mle_t_f", "mle_lambda", "mle_k"),
                 "capped": ("capped_t_f", "capped_lambda", "capped_k")}
_FIT_COUNTS = ("fraction_found", "n", "n_found", "horizon", "extrapolated")


def _number(value) -> float:
    return math.nan if value is None else float(value)


def _json_number(value: float):
    return value if math.isfinite(value) else None


def fit_msg(fit: dict):
    """kilobot_interfaces/FirstPassageFit of a fit's summary (FirstPassageFit.summary or
    PooledFirstPassage.summary; times in its unit, simulated seconds from a node). None (an
    undefined value of a JSON-safe summary) becomes NaN; infinities stay."""
    m = typed_interfaces()
    msg = m.FirstPassageFit()
    for field, (t_f, scale, shape) in _WEIBULL_FITS.items():
        setattr(msg, field, m.WeibullFit(t_f=_number(fit.get(t_f)), scale=_number(fit.get(scale)),
                                          shape=_number(fit.get(shape))))
    msg.fraction_found = _number(fit["fraction_found"])
    msg.n, msg.n_found = int(fit["n"]), int(fit["n_found"])
    msg.horizon = _number(fit["horizon"])
    msg.extrapolated = bool(fit["extrapolated"])
    return msg


def fit_fields(msg) -> dict:
    """A kilobot_interfaces/FirstPassageFit as the JSON-safe summary (None for NaN and infinite
    values, as the string protocol writes them)."""
    out = {}
    for field, keys in _WEIBULL_FITS.items():
        weibull = getattr(msg, field)
        for key, value in zip(keys, (weibull.t_f, weibull.scale, weibull.shape)):
            out[key] = _json_number(value)
    out.update(fraction_found=_json_number(msg.fraction_found), n=int(msg.n),
               n_found=int(msg.n_found), horizon=_json_number(msg.horizon),
               extrapolated=bool(msg.extrapolated))
    return out


def summary_msg(summary: dict):
    """kilobot_interfaces/Summary of the evaluator's summary ({"schema", "trials"} and, once a
    trial completed, the pooled fit's keys, in simulated seconds)."""
    m = typed_interfaces()
    msg = m.Summary(trials=int(summary["trials"]), has_fit="t_f" in summary)
    if msg.has_fit:
        msg.fit = fit_msg(summary)
    return msg


def summary_fields(msg) -> dict:
    """A kilobot_interfaces/Summary as the evaluator's JSON summary (schema SCHEMA_SUMMARY)."""
    out = {"schema": SCHEMA_SUMMARY, "trials": int(msg.trials)}
    if msg.has_fit:
        out.update(fit_fields(msg.fit))
    return out


#: the fields of a trial event of each kind, besides schema and event (the simulator's events)
_EVENT_COMMON = ("seed", "evaluation", "trial", "robots", "step_s", "n_steps")
_EVENT_FIELDS = {"start": _EVENT_COMMON + ("profile", "target"),
                 "end": _EVENT_COMMON + ("status", "steps_done", "first_passage_steps",
                                         "final_poses", "failed_robots", "stopped_robots",
                                         "wall_s")}


def trial_event_msg(event: dict):
    """kilobot_interfaces/TrialEvent of a trial event (trial_event's dict, a start or an end);
    final_poses (robots x 3: x, y in metres, heading in radians) go row-major."""
    m = typed_interfaces()
    kind = event["event"]
    if kind not in _EVENT_FIELDS:
        raise ValueError(f"event = {kind!r} is not allowed: start or end")
    msg = m.TrialEvent(event=m.TrialEvent.START if kind == "start" else m.TrialEvent.END)
    for key in _EVENT_FIELDS[kind]:
        value = event[key]
        if key == "final_poses":
            value = np.asarray(value, float).reshape(-1).tolist()
        elif key in ("target", "first_passage_steps", "failed_robots", "stopped_robots"):
            value = list(value)
        elif key in ("step_s", "wall_s"):
            value = float(value)
        elif key not in ("profile", "status"):
            value = int(value)
        setattr(msg, key, value)
    return msg


def trial_event_fields(msg) -> dict:
    """A kilobot_interfaces/TrialEvent as the trial event's dict (schema SCHEMA_TRIAL_EVENT)."""
    m = typed_interfaces()
    kind = {m.TrialEvent.START: "start", m.TrialEvent.END: "end"}.get(msg.event)
    if kind is None:
        raise ValueError(f"event = {msg.event} is not allowed: START ({m.TrialEvent.START}) or "
                         f"END ({m.TrialEvent.END})")
    out = {"schema": SCHEMA_TRIAL_EVENT, "event": kind}
    for key in _EVENT_FIELDS[kind]:
        value = getattr(msg, key)
        if key == "final_poses":
            value = np.asarray(value, float).reshape(-1, 3).tolist()
        elif key in ("target", "first_passage_steps", "failed_robots", "stopped_robots"):
            value = list(value)  # array.array (numbers) or list (names)
        out[key] = value
    return out


# ---- the Evaluate action (kilobot_interfaces/action/Evaluate) -----------------------------------
#: each controller kind's fields in the goal, as spec_from_dict reads them ("" and [] are
#: defaults the dict leaves out)
_CONTROLLER_FIELDS = {"lmcrw": ("rho", "alpha"), "bn": ("genome", "fold", "decoding"),
                      "rbn": ("nodes", "network_seed", "fold")}


def evaluate_action():
    """The kilobot_interfaces Evaluate action type (ImportError saying how to build it)."""
    typed_interfaces()
    from kilobot_interfaces.action import Evaluate

    return Evaluate


def evaluate_goal_msg(request: dict):
    """Evaluate.Goal of a goal of the string protocol (msg_tools.evaluate, the dict a
    kilobot-evaluate-request/2 "evaluate" message holds): the controller's fields, overrides as
    rcl_interfaces/Parameter (their Python types kept), initial_states robots x nodes row-major."""
    from rclpy.parameter import Parameter

    goal = evaluate_action().Goal()
    controller = dict(request["controller"])
    goal.controller = controller.pop("name")
    for key, value in controller.items():
        setattr(goal, key, list(value) if key == "genome" else
                float(value) if key in ("rho", "alpha") else value)
    goal.profile = request.get("profile", "")
    goal.overrides = [Parameter(k, value=v).to_parameter_msg()
                      for k, v in request.get("overrides", {}).items()]
    goal.seed, goal.evaluation = request["seed"], request.get("evaluation", 0)
    if "trial_indices" in request:
        goal.trial_indices = list(request["trial_indices"])
    else:
        goal.trials = request["trials"]
    if request.get("initial_states") is not None:
        goal.initial_states = np.asarray(request["initial_states"], np.uint8).reshape(-1).tolist()
    goal.request_id = request.get("id", "")
    return goal


def evaluate_goal_request(goal, id: str) -> dict:
    """The string protocol's goal dict of an Evaluate.Goal, with id (the goal's request_id, or
    one the server chose): what msg_tools.evaluate.parse_job checks, so a typed goal is refused
    for the same reasons, in the same words. initial_states comes back as robots rows (robots of
    the goal's world); a length that does not fit is left flat, for parse_job to refuse."""
    from rclpy.parameter import parameter_value_to_python

    from msg_tools.evaluate import SCHEMA_EVALUATE_REQUEST

    fields = _CONTROLLER_FIELDS.get(goal.controller, ())
    controller = {"name": goal.controller}
    for key in fields:
        value = getattr(goal, key)
        if key == "genome":
            value = list(value)
        if value != "" or key not in ("fold", "decoding"):
            controller[key] = value
    request = {"schema": SCHEMA_EVALUATE_REQUEST, "op": "evaluate", "id": id,
               "controller": controller, "seed": goal.seed, "evaluation": goal.evaluation,
               "overrides": {p.name: parameter_value_to_python(p.value) for p in goal.overrides}}
    if goal.profile:
        request["profile"] = goal.profile
    if len(goal.trial_indices):
        request["trial_indices"] = list(goal.trial_indices)
    else:
        request["trials"] = goal.trials
    if len(goal.initial_states):
        states = list(goal.initial_states)
        robots = request["overrides"].get("robots")
        if robots is None:
            from kilobot_sim.config import DEFAULT_PROFILE, load_profile

            try:
                robots = load_profile(goal.profile or DEFAULT_PROFILE).robots
            except Exception:  # noqa: BLE001 - a bad profile: parse_job names it
                robots = None
        if isinstance(robots, int) and robots > 0 and len(states) % robots == 0:
            states = np.asarray(states, int).reshape(robots, -1).tolist()
        request["initial_states"] = states
    return request


def evaluate_goal_text(goal, id: str) -> str:
    """The text a worker reads of an Evaluate.Goal (the string protocol's goal, with id): its
    sha256 is the result's, so a client that computes it of the goal it sent knows the worker
    ran that goal."""
    return json.dumps(evaluate_goal_request(goal, id))


def evaluate_result_msg(reply: dict):
    """Evaluate.Result of a final reply of the string protocol (done, refused, busy, cancelled
    or failed; msg_tools.evaluate): a done reply's first passage steps and segments row-major,
    its fit (simulated seconds) as a FirstPassageFit, and the goal's sha256."""
    result = evaluate_action().Result(status=reply["status"], reason=reply.get("reason", ""),
                                      sha256=reply.get("request_sha256", ""))
    if reply["status"] == "done":
        steps = np.asarray(reply["first_passage_steps"], np.int64)
        result.trial_indices = list(reply["trials"])
        result.robots = int(steps.shape[1]) if steps.ndim == 2 else 0
        result.first_passage_steps = steps.reshape(-1).tolist()
        result.step_s, result.n_steps = float(reply["step_s"]), int(reply["n_steps"])
        if reply.get("segments") is not None:
            result.segments = np.asarray(reply["segments"], np.int64).reshape(-1).tolist()
        result.fit = fit_msg(reply["fit"])
        result.engine_s = float(reply["engine_s"])
        result.engine_cpu_s = float(reply["engine_cpu_s"])
        result.threads = int(reply["threads"])
    return result


def evaluate_result_fields(result) -> dict:
    """An Evaluate.Result as the fields of the string protocol's final reply (status, reason
    or, for done, trials, first_passage_steps trials x robots, step_s, n_steps, segments, fit,
    engine_s, engine_cpu_s, threads), with the goal's sha256 as request_sha256."""
    out = {"status": result.status, "request_sha256": result.sha256}
    if result.status != "done":
        if result.status != "cancelled":
            out["reason"] = result.reason
        return out
    trials = len(result.trial_indices)
    out.update(trials=list(result.trial_indices),
               first_passage_steps=np.asarray(result.first_passage_steps, np.int64)
               .reshape(trials, result.robots).tolist(),
               step_s=result.step_s, n_steps=result.n_steps,
               segments=(np.asarray(result.segments, np.int64).reshape(trials, 3).tolist()
                         if len(result.segments) else None),
               fit=fit_fields(result.fit), engine_s=result.engine_s,
               engine_cpu_s=result.engine_cpu_s, threads=result.threads)
    return out


#: the Evaluate action of a worker: <worker>/evaluate (kilobot_interfaces/action/Evaluate)
ACTION_EVALUATE_SUFFIX = "/evaluate"
#: its type as the ROS graph names it
EVALUATE_ACTION_TYPE = "kilobot_interfaces/action/Evaluate"


def evaluate_action_name(worker: str) -> str:
    """/<worker>/evaluate for a worker's fully qualified node name."""
    return worker.rstrip("/") + ACTION_EVALUATE_SUFFIX


# ---- lifecycle (the simulator and the workers are managed nodes: rclpy.lifecycle) -------------
#: the lifecycle nodes' names (a worker started by a launch is renamed worker_<k>)
SIMULATOR_NODE = "kilobot_simulator"
WORKER_NODE = "kilobot_worker"
SERVICE_CHANGE_STATE_SUFFIX = "/change_state"  # lifecycle_msgs/srv/ChangeState
SERVICE_GET_STATE_SUFFIX = "/get_state"  # lifecycle_msgs/srv/GetState
#: each lifecycle node publishes its transitions (lifecycle_msgs/msg/TransitionEvent) there
TOPIC_TRANSITION_EVENT_SUFFIX = "/transition_event"


def lifecycle_types():
    """(ChangeState, GetState, Transition, State) of lifecycle_msgs."""
    from lifecycle_msgs.msg import State, Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    return ChangeState, GetState, Transition, State


def change_state_service(node: str) -> str:
    """<node>/change_state for a node's fully qualified name (what `ros2 lifecycle set` calls)."""
    return node.rstrip("/") + SERVICE_CHANGE_STATE_SUFFIX


def get_state_service(node: str) -> str:
    """<node>/get_state for a node's fully qualified name (what `ros2 lifecycle get` calls)."""
    return node.rstrip("/") + SERVICE_GET_STATE_SUFFIX
