"""The simulator and the worker as lifecycle nodes, driven through their lifecycle services as
`ros2 lifecycle set` and launch do: autostart:=false waits unconfigured, configure checks the
parameters (a bad value fails it, the node answers on), only an active simulator starts a trial,
deactivate pauses between trials, an inactive worker answers busy. A test robot in the test's
own node answers the ticks, so a trial stays running exactly as long as the test holds its
answer. Each test has its own ROS domain and ends every process it starts."""
import json

import pytest

from kilobot_controllers.kernels import STOP
from kilobot_sim import nodes as N
from kilobot_sim.config import DEFAULT_PROFILE, load_profile
from msg_tools import contract as C
from tests.ros_graph import call, collect_events, listener, node_processes, spin_until

pytestmark = pytest.mark.ros

ChangeState, GetState, Transition, State = C.lifecycle_types()
LMCRW = {"name": "lmcrw", "rho": 0.75, "alpha": 1.8}


def ros_args(**params):
    out = ["--ros-args"]
    for k, v in params.items():
        out += ["-p", f"{k}:={json.dumps(v) if isinstance(v, bool) else v}"]
    return out


class Lifecycle:
    """A lifecycle node's get_state and change_state, as `ros2 lifecycle get/set` calls them."""

    def __init__(self, node, executor, name: str):
        self.node, self.executor, self.name = node, executor, name

    def get(self) -> str:
        return call(self.node, self.executor, GetState, C.get_state_service(self.name),
                    GetState.Request(), 60).current_state.label

    def set(self, transition: int) -> bool:
        return call(self.node, self.executor, ChangeState, C.change_state_service(self.name),
                    ChangeState.Request(transition=Transition(id=transition)), 60).success


class HeldRobot:
    """kilobot_0 of a one-robot swarm, answered by the test: pings at once, trial ticks with
    STOP, except while `hold` is set: then a tick is kept unanswered (the trial waits for it)."""

    def __init__(self, node, cfg):
        self.cfg, self.hold, self.held, self.ticks = cfg, False, [], []
        qos = C.reliable_qos()
        self.pub = node.create_publisher(C.CmdMsg, C.cmd_vel_topic(0), qos)
        self.sub = node.create_subscription(C.TickMsg, C.TOPIC_TICK, self.on_tick, qos)

    def on_tick(self, msg):
        _, _, trial, step = C.tick_fields(msg)
        self.ticks.append((trial, step))
        if trial == C.PING_TRIAL:
            answer = C.mode_to_twist(STOP, 0, self.cfg, 0)
            answer.header.frame_id = C.PING_FRAME
            self.pub.publish(answer)
        elif self.hold:
            self.held.append(step)
        else:
            self.pub.publish(C.mode_to_twist(STOP, step, self.cfg, 0))


def _rosout(node):
    """The text of every log line on /rosout (reliable, transient local: none is missed)."""
    from rcl_interfaces.msg import Log
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    lines = []
    node.create_subscription(Log, "/rosout", lambda m: lines.append(m.msg), QoSProfile(
        depth=1000, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    return lines


def test_the_simulator_runs_trials_only_while_active_and_pauses_between_them(tmp_path):
    seconds = 2.0
    cfg = load_profile(DEFAULT_PROFILE, robots=1, trial_length_s=seconds)
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        events, log = collect_events(node), _rosout(node)
        robot = HeldRobot(node, cfg)
        sim = nodes.start("sim", N.SIMULATOR, *ros_args(
            autostart=False, robots=1, trials=2, trial_length_s=seconds, event_subscribers=1,
            reply_timeout_s=3600.0))
        lc = Lifecycle(node, ex, "/" + C.SIMULATOR_NODE)
        assert lc.get() == "unconfigured"
        # unconfigured: none of its lockstep topics exists yet, so no trial can run
        assert node.count_publishers("/" + C.TOPIC_TICK) == 0
        assert node.count_publishers("/" + C.TOPIC_TRIAL_EVENTS) == 0
        assert lc.set(Transition.TRANSITION_CONFIGURE) and lc.get() == "inactive"
        # configured: the tick topic is there and matched, yet not even a ping comes
        assert spin_until(ex, lambda: robot.sub.get_publisher_count() == 1, 60, [sim])
        assert lc.get() == "inactive"
        assert robot.ticks == [] and not events
        robot.hold = True  # trial 0's first tick stays unanswered: the trial cannot end
        assert lc.set(Transition.TRANSITION_ACTIVATE)
        assert spin_until(ex, lambda: robot.held, 120, [sim])
        assert [e["trial"] for e in events if e["event"] == "start"] == [0]
        # served while the trial waits for its robot: deactivate lets trial 0 end, then waits
        assert lc.set(Transition.TRANSITION_DEACTIVATE) and lc.get() == "inactive"
        assert not lc.set(Transition.TRANSITION_CLEANUP)  # refused during a trial
        robot.hold = False
        robot.on_tick(C.tick_msg(0, 0, 0, robot.held[0]))  # the held answer, at last
        assert spin_until(ex, lambda: any("trial 1 waits until the node is activated" in line
                                          for line in log), 120, [sim])
        assert [(e["event"], e["trial"]) for e in events] == [("start", 0), ("end", 0)]
        assert events[1]["status"] == "completed" and events[1]["n_steps"] == cfg.n_steps
        assert lc.get() == "inactive"
        assert lc.set(Transition.TRANSITION_ACTIVATE)
        assert spin_until(ex, lambda: len(events) == 4, 120, [sim])
        assert sim.wait(60) == 0  # its trials done, it exits as before lifecycle
    assert [(e["event"], e["trial"]) for e in events] == [("start", 0), ("end", 0),
                                                          ("start", 1), ("end", 1)]


def test_a_bad_parameter_fails_configure_and_the_node_answers_on(tmp_path):
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        log = _rosout(node)
        # 3 Hz is in the declared range, but not the tick rate divided by a whole number
        sim = nodes.start("sim", N.SIMULATOR, *ros_args(autostart=False, pose_rate_hz=3.0))
        lc = Lifecycle(node, ex, "/" + C.SIMULATOR_NODE)
        assert not lc.set(Transition.TRANSITION_CONFIGURE)
        assert lc.get() == "unconfigured" and sim.poll() is None
        assert spin_until(ex, lambda: any("pose_rate_hz" in line for line in log), 60, [sim])
        refusal = next(line for line in log if "pose_rate_hz" in line)
        assert refusal.startswith("configure failed: pose_rate_hz = 3.0 is not allowed")
        assert "\n" not in refusal and "Traceback" not in refusal
        assert not lc.set(Transition.TRANSITION_CONFIGURE)  # the same refusal, not a crash
        assert sim.poll() is None and lc.get() == "unconfigured"
        assert lc.set(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
        assert sim.wait(60) == 0


def test_an_inactive_worker_answers_busy_and_lets_its_goal_finish(tmp_path):
    from action_msgs.msg import GoalStatus

    from tests.ros_graph import accepted_goal, action_client, evaluate_goal, goal_result, run_goal

    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        worker = nodes.start("worker", N.WORKER, *ros_args(autostart=False,
                                                           chunk_robot_ticks=200_000),
                             "-r", "__node:=worker_1")
        lc = Lifecycle(node, ex, "/worker_1")
        assert lc.get() == "unconfigured"
        assert lc.set(Transition.TRANSITION_CONFIGURE)
        client = action_client(node, ex, "/worker_1", [worker])
        short = evaluate_goal("short", LMCRW, seed=1, trials=2,
                              overrides={"trial_length_s": 60.0})
        busy = run_goal(ex, client, short, [worker], timeout=60)
        assert busy[0] == GoalStatus.STATUS_ABORTED and busy[1].status == "busy"
        assert "inactive" in busy[1].reason
        assert lc.set(Transition.TRANSITION_ACTIVATE)
        # what a pool does with a busy answer: the same goal, later
        assert run_goal(ex, client, short, [worker])[0] == GoalStatus.STATUS_SUCCEEDED
        long = accepted_goal(ex, client, evaluate_goal("long", LMCRW, seed=2, trials=400,
                                                       overrides={"trial_length_s": 300.0}),
                             [worker])
        assert spin_until(ex, lambda: "goal 'long' accepted:" in worker.log_path.read_text(), 60,
                          [worker])
        assert lc.set(Transition.TRANSITION_DEACTIVATE)
        late = run_goal(ex, client, evaluate_goal("late", LMCRW, seed=3, trials=1), [worker],
                        timeout=60)
        assert late[1].status == "busy" and "inactive" in late[1].reason
        ran = goal_result(ex, long, [worker])  # it ran to its end
        assert ran[0] == GoalStatus.STATUS_SUCCEEDED and ran[1].status == "done"
        assert lc.set(Transition.TRANSITION_CLEANUP) and lc.get() == "unconfigured"
        assert lc.set(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
        assert worker.wait(60) == 0


def test_a_simulator_cleaned_up_and_configured_again_runs_its_trial(tmp_path):
    """cleanup destroys the lockstep topics; configure reads the same parameters again (no
    second declaration), pings the robot again and the trial runs to its end."""
    seconds = 2.0
    cfg = load_profile(DEFAULT_PROFILE, robots=1, trial_length_s=seconds)
    with node_processes(tmp_path) as nodes, listener(nodes.domain) as (node, ex):
        events = collect_events(node)
        robot = HeldRobot(node, cfg)
        sim = nodes.start("sim", N.SIMULATOR, *ros_args(
            autostart=False, robots=1, trials=1, trial_length_s=seconds, event_subscribers=1,
            reply_timeout_s=3600.0))
        lc = Lifecycle(node, ex, "/" + C.SIMULATOR_NODE)
        assert lc.set(Transition.TRANSITION_CONFIGURE)
        assert spin_until(ex, lambda: robot.sub.get_publisher_count() == 1, 60, [sim])
        assert lc.set(Transition.TRANSITION_CLEANUP) and lc.get() == "unconfigured"
        assert spin_until(ex, lambda: robot.sub.get_publisher_count() == 0, 60, [sim])
        assert lc.set(Transition.TRANSITION_CONFIGURE) and lc.set(Transition.TRANSITION_ACTIVATE)
        assert spin_until(ex, lambda: any(e["event"] == "end" for e in events), 120, [sim])
        assert sim.wait(60) == 0
    end = next(e for e in events if e["event"] == "end")
    assert end["status"] == "completed" and end["n_steps"] == cfg.n_steps
    assert (C.PING_TRIAL, 0) in robot.ticks


def test_the_launcher_brings_its_nodes_to_active_and_names_one_that_refuses(tmp_path):
    """kilobot-swarm launch's activate(): a worker started unconfigured is configured and
    activated through its lifecycle services; a simulator whose configure fails is named, and
    the call raises instead of waiting."""
    from kilobot_sim.nodes.launcher import NodePlan, ProcessGroup, _start, activate
    from tests.ros_graph import fresh_domain, ros_env

    domain = fresh_domain()
    group = ProcessGroup(ros_env(domain), tmp_path)
    try:
        with listener(domain) as (node, ex):
            worker = _start(group, NodePlan("worker_5", "worker", N.WORKER, name="worker_5",
                                            managed=True))
            bad = _start(group, NodePlan("simulator", "simulator", N.SIMULATOR, managed=True,
                                         parameters={"pose_rate_hz": 3.0}))
            activate(node, ex, group, [worker])
            assert Lifecycle(node, ex, "/worker_5").get() == "active"
            with pytest.raises(RuntimeError, match="^simulator refused to configure; see "):
                activate(node, ex, group, [bad])
            assert bad.poll() is None  # unconfigured, still answering
            assert Lifecycle(node, ex, "/" + C.SIMULATOR_NODE).get() == "unconfigured"
    finally:
        group.stop()
    assert "configure failed: pose_rate_hz = 3.0" in bad.log_path.read_text()
