"""Simulator node: lockstep trials with per-robot controller nodes, and the `evaluate` service.

Lockstep: for each step it publishes a tick, waits until every robot's cmd_vel for that tick has
arrived, and steps the world (the batch engine's own kernel, so one seed gives the engine's first
passage times). A tick whose answers are late is sent again (a controller answers it with the
same command); a robot that stays silent past the timeout (reply_timeout_s, or more on a machine
whose measured reply times are long: lockstep.ReplyClock) is named in the log and the trial ends
as failed, or, with on_timeout:=stop_robot, the robot stands still for the rest of the trial.
Batch: the evaluate protocol (msg_tools.evaluate) on the fast engine, as the worker node
(nodes/worker.py) serves it; `lockstep:=false` leaves only that (a worker's own executable has
none of the lockstep topics).

/clock is published at every tick; poses at pose_rate_hz of simulated time, which must be the
tick rate divided by a whole number, and with each, while someone subscribes, every robot's
frame on tf (arena -> kilobot_<i>/base_link, the same stamp); map -> arena once on tf_static;
RViz markers at marker_rate_hz of wall time. Both rates
can be set while the node runs (`ros2 param set /kilobot_simulator pose_rate_hz 5.0`), and are
checked then as at start; every other parameter changes results and is read-only.
use_sim_time is unused: the simulator is the source of /clock, and its one timer (the evaluate
heartbeat) is wall time.

A lifecycle node (nodes/lifecycle.py, SimulatorNode): configure reads the parameters and loads
the world, activate starts the trials (after the ping handshake), deactivate pauses between two
trials, and `ros2 lifecycle get/set /kilobot_simulator ...` drives it. Its lifecycle, parameter
and evaluate services are served during a trial too, every SERVICE_S of wall time, also while
it waits for a late robot. With autostart:=true (the default) it starts by itself, as before.
"""
from __future__ import annotations

import sys
import time

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from kilobot_controllers.kernels import STOP
from kilobot_sim.config import (DEFAULT_PROFILE, PROFILES, SEED_MAX, ConfigError, load_profile,
                                profile_note)
from kilobot_sim.nodes.command_gate import command_gate
from kilobot_sim.nodes.lifecycle import ManagedNode
from kilobot_sim.nodes.lockstep import ReplyClock
from kilobot_sim.nodes.worker import EvaluateWorker, declare_worker_parameters, exit_now_if_busy
from kilobot_sim.world import TrialWorld
from msg_tools import contract as C
from msg_tools import markers as M


def pose_interval(rate_hz: float, step_s: float) -> int:
    """Ticks between two pose messages at rate_hz of simulated time (0: every tick); a rate
    that is not the tick rate divided by a whole number raises ConfigError naming the allowed
    ones (the poses would otherwise come at another rate than the one asked for)."""
    tick_hz = 1.0 / step_s
    if rate_hz == 0:
        return 1
    every = round(tick_hz / rate_hz) if rate_hz > 0 else 0
    if every < 1 or abs(every * rate_hz - tick_hz) > 1e-4 * tick_hz:
        allowed = ", ".join(f"{tick_hz / k:.6g}" for k in range(1, 6))
        raise ConfigError("pose_rate_hz", rate_hz, f"0 (every tick) or the tick rate "
                          f"{tick_hz:g} Hz divided by a whole number: {allowed}, ... Hz")
    return every


#: wall seconds between two executor rounds during a lockstep trial (parameter calls, requests)
SERVICE_S = 0.1


class SimulatorNode(ManagedNode):
    """The simulator as a lifecycle node (nodes/lifecycle.py); its main loop is run().

    configure: reads and checks every parameter, loads the world profile, creates the lockstep
    publishers, the command gate and the evaluate server (a bad value fails the transition, its
    one line in the log); activate: the main loop runs the ping handshake, then the trials, and
    the evaluate server accepts goals; deactivate: the running trial ends, and the next one waits
    until the node is activated again (new evaluate goals are answered busy); cleanup (refused
    during a trial): the topics go; shutdown: a running trial stops at once, as on Ctrl-C, and
    the process exits 0. With autostart (the default) it configures and activates itself."""

    def __init__(self, **kwargs):
        super().__init__(C.SIMULATOR_NODE, **kwargs)
        self.cfg = self.gate = self.worker = None
        self.running: str | None = None  # the handshake or trial under way (cleanup waits)
        self.robots_found = False  # the ping handshake of this configuration is done
        self.rates_watched = False
        self.entities: list = []  # publishers created by configure, destroyed by cleanup
        self.start()  # autostart: configured (a bad value raises its ConfigError) and active

    def configure_node(self) -> None:
        def p(name, default, description, lo=None, hi=None, choices=None):
            return C.declare_read_only(self, name, default, description, lo, hi, choices)

        big = SEED_MAX  # the largest int64, as a ROS integer parameter holds it
        self.profile = p("profile", DEFAULT_PROFILE, "world profile of lockstep trials",
                         choices=PROFILES)
        self.trial_length_s = p("trial_length_s", 0.0, "trial length in simulated seconds "
                                "(0: the profile's)", 0.0, 1e6)
        self.robots = p("robots", 0, "robots in the arena (0: the profile's)", 0, 1000)
        self.seed = p("seed", 1, "experiment seed of lockstep trials", 0, big)
        self.evaluation = p("evaluation", 0, "evaluation index of lockstep trials", 0, big)
        self.first_trial = p("first_trial", 0, "index of the first lockstep trial", 0, 2**62)
        self.trials = p("trials", 1, "lockstep trials to run (0: none, serve only)", 0, 10**6)
        self.reply_timeout_s = p("reply_timeout_s", 2.0, "least seconds to wait for a "
                                 "robot's cmd_vel before it counts as failed (more where the "
                                 "measured reply times are long)", 0.01, 3600.0)
        self.event_subscribers = p("event_subscribers", 0, "trial-event readers (the evaluator, "
                                   "a launcher) to discover before the first trial", 0, 1000)
        self.discovery_timeout_s = p("discovery_timeout_s", 60.0, "seconds to wait for every "
                                     "robot to answer the readiness ping", 0.1, 3600.0)
        self.on_timeout = p("on_timeout", "fail", "what a silent robot does: fail the trial or "
                            "stop_robot (stand still)", choices=("fail", "stop_robot"))
        self.pose_rate_hz = C.declare_settable(self, "pose_rate_hz", 0.0, "pose messages per "
                                               "simulated second: the tick rate divided by a "
                                               "whole number (0: every tick)", 0.0, 1000.0)
        self.marker_rate_hz = C.declare_settable(self, "marker_rate_hz", 10.0, "RViz marker "
                                                 "arrays per wall-clock second, sent only while "
                                                 "someone subscribes (0: none)", 0.0, 1000.0)
        self.lockstep = p("lockstep", True, "run lockstep trials (false: serve evaluate only)")
        self.public_command_gate = p("public_command_gate", False, "take the robots' commands "
                                     "through rclpy's public API (an executor) instead of a "
                                     "wait set on rclpy internals: slower, same trials")
        worker_parameters = declare_worker_parameters(self)
        overrides = {"trial_length_s": self.trial_length_s} if self.trial_length_s > 0 else {}
        if self.robots > 0:
            overrides["robots"] = self.robots
        cfg = load_profile(self.profile, **overrides)
        self.pose_every = pose_interval(self.pose_rate_hz, cfg.step_s)
        self.cfg = cfg  # every value is checked: from here on nothing is refused
        self.get_logger().info(f"profile {self.profile}: {self.cfg.robots} robots, "
                               f"{self.cfg.trial_length_s:g} s trials, step {self.cfg.step_s:g} s")
        if profile_note(self.profile):
            self.get_logger().info(profile_note(self.profile))
        if not self.rates_watched:  # once: a configure after a cleanup finds them declared
            C.on_parameters_set(self, {"pose_rate_hz": self._pose_rate_refused,
                                       "marker_rate_hz": None}, self._apply_rate)
            self.rates_watched = True

        qos = C.reliable_qos()
        quiet = {"event_callbacks": C.quiet_publisher()}

        def publisher(msg_type, topic, topic_qos):
            pub = self.create_publisher(msg_type, topic, topic_qos, **quiet)
            self.entities.append(pub)
            return pub

        self.tick_pub = publisher(C.TickMsg, C.TOPIC_TICK, qos)
        self.clock_pub = publisher(C.ClockMsg, C.TOPIC_CLOCK, 10)
        self.poses_pub = publisher(C.PosesMsg, C.TOPIC_POSES, C.sensor_qos())
        self.target_pub = publisher(C.TargetMsg, C.TOPIC_TARGET, C.latched_qos())
        self.hits_pub = publisher(C.HitMsg, C.TOPIC_HITS, qos)
        self.events_pub = publisher(C.EventMsg, C.TOPIC_TRIAL_EVENTS, C.events_qos())
        self.markers_pub = publisher(C.MarkersMsg, C.TOPIC_MARKERS, C.markers_qos())
        self.last_markers = 0.0
        self.markers_new_trial = True  # the next marker array starts with a DELETEALL
        self.tf_pub = self._tf_publishers(publisher)
        self.replies = np.full(self.cfg.robots, -1, np.int64)  # step of each robot's last answer
        self.awaited_step = -1
        # the barrier's re-sends and its timeout, scaled by the reply times measured so far
        self.clock = ReplyClock(self.reply_timeout_s)
        self.modes = np.zeros(self.cfg.robots, np.int64)
        self.robots_found = False  # new publishers: the robots are pinged again
        self.pinged = np.zeros(self.cfg.robots, bool)
        self.gate = (command_gate(self, self.cfg.robots, self._on_cmd, self.public_command_gate)
                     if self.lockstep else None)
        self.worker = EvaluateWorker(self, *worker_parameters)

    def release(self) -> None:
        """What configure created: the evaluate server, the command gate, the publishers."""
        if self.worker is not None:
            self.worker.destroy()
        if self.gate is not None:
            self.gate.destroy()
        for pub in self.entities:
            self.destroy_publisher(pub)
        self.entities.clear()
        self.cfg = self.gate = self.worker = None

    def on_active(self, active: bool) -> None:
        if self.worker is not None:
            self.worker.accept(active)

    def in_use(self) -> str | None:
        return None if self.running is None else f"{self.running} is running"

    def _tf_publishers(self, publisher):
        """map -> arena on tf_static, once; the publisher of the robots' frames on tf; None
        (and a log line) where tf2_msgs is missing: the .rviz file's fixed frame needs no TF."""
        TFMessage = C.tf_message_type()
        if TFMessage is None:
            self.get_logger().info("tf2_msgs is not importable: no TF is published (tf, "
                                   "tf_static); build it with tools/build_interfaces.sh")
            return None
        self.tf_static_pub = publisher(TFMessage, C.TOPIC_TF_STATIC, C.static_frame_qos())
        self.tf_static_pub.publish(C.static_frame_msg(self.get_clock().now().to_msg()))
        return publisher(TFMessage, C.TOPIC_TF, C.tf_qos())

    def _pose_rate_refused(self, rate_hz: float) -> str | None:
        try:
            pose_interval(rate_hz, self.cfg.step_s)
        except ConfigError as exc:
            return exc.allowed
        return None

    def _apply_rate(self, name: str, value: float) -> None:
        """A rate set while the node runs: used from the next tick (poses) or array (markers)."""
        if name == "pose_rate_hz":
            self.pose_rate_hz, self.pose_every = value, pose_interval(value, self.cfg.step_s)
        else:
            self.marker_rate_hz = value
        self.get_logger().info(f"{name} set to {value:g}")

    # ---- lockstep ------------------------------------------------------------------------------
    def _on_cmd(self, robot, msg):
        if msg.header.frame_id == C.PING_FRAME:
            self.pinged[robot] = True
            return
        step = C.time_to_step(msg.header.stamp, self.cfg.step_s)
        if step != self.awaited_step:
            return  # an answer to a tick sent again, after the first answer was taken
        self.modes[robot] = C.twist_to_mode(msg)
        self.replies[robot] = step

    def wait_for_robots(self, executor) -> bool:
        """Ping until every robot has answered: then each one hears the ticks."""
        deadline = time.monotonic() + self.discovery_timeout_s
        last_ping = 0.0
        missing = list(range(self.cfg.robots))
        while time.monotonic() < deadline:
            if not rclpy.ok():
                raise KeyboardInterrupt
            missing = np.nonzero(~self.pinged)[0].tolist()
            # a short trial can end before a reader of its events is discovered: wait for them
            readers = self.events_pub.get_subscription_count() >= self.event_subscribers
            if not missing and readers:
                return True
            if self.tick_pub.get_subscription_count() > 0 and time.monotonic() - last_ping > 0.25:
                self.tick_pub.publish(C.tick_msg(self.seed, self.evaluation, C.PING_TRIAL, 0))
                last_ping = time.monotonic()
            if not self.context.ok() or self.finalized:  # a lifecycle shutdown stops it too
                raise ExternalShutdownException()
            executor.spin_once(timeout_sec=0.0)
            self.gate.poll(0.05)
        if missing:
            self.get_logger().error("robots not discovered within "
                                    f"{self.discovery_timeout_s:g} s: "
                                    + ", ".join(C.robot_name(r) for r in missing))
        else:
            self.get_logger().error(f"{self.event_subscribers} trial-event readers not "
                                    f"discovered within {self.discovery_timeout_s:g} s")
        return False

    def run_trial(self, executor, trial: int) -> dict:
        cfg = self.cfg
        world = TrialWorld(cfg, self.seed, self.evaluation, trial)
        start = C.trial_event("start", trial=trial, seed=self.seed, evaluation=self.evaluation,
                              robots=cfg.robots, target=world.target.tolist(),
                              step_s=cfg.step_s, n_steps=cfg.n_steps, profile=cfg.profile)
        self.events_pub.publish(C.trial_event_msg(start))
        self.target_pub.publish(C.target_msg(world.target, C.step_to_time(0, cfg.step_s)))
        self.clock_pub.publish(C.ClockMsg(clock=C.step_to_time(0, cfg.step_s)))
        self.markers_new_trial = True
        stopped = np.zeros(cfg.robots, bool)
        found_before = np.zeros(cfg.robots, bool)
        status, missing = "completed", []
        self.replies[:] = -1
        clock = self.clock
        resends_before = clock.resends
        t0 = next_service = time.monotonic()
        while not world.done:
            if not rclpy.ok():
                raise KeyboardInterrupt
            step = world.step_index
            self.awaited_step = step
            tick = C.tick_msg(self.seed, self.evaluation, trial, step)
            self.tick_pub.publish(tick)
            clock.start(time.monotonic())
            while True:
                waiting = (self.replies != step) & ~stopped
                if not waiting.any():
                    clock.answered(time.monotonic())
                    break
                if not self.context.ok() or self.finalized:
                    # Ctrl-C, SIGTERM or a lifecycle shutdown: stop now, publish nothing
                    raise ExternalShutdownException()
                if not rclpy.ok():
                    raise KeyboardInterrupt
                now = time.monotonic()
                if now >= next_service:  # a stalled robot keeps no service call waiting
                    executor.spin_once(timeout_sec=0.0)
                    now = next_service = time.monotonic()
                    next_service += SERVICE_S
                due = clock.due(now)
                if due == "expired":
                    missing = np.nonzero(waiting)[0].tolist()
                    break
                if due == "resend":  # controllers answer a tick sent again with the same command
                    self.tick_pub.publish(tick)
                self.gate.poll(min(clock.wait_s(now), 0.1))
            if missing:
                names = ", ".join(C.robot_name(r) for r in missing)
                if self.on_timeout == "fail":
                    self.get_logger().error(f"trial {trial} failed at step {step}: no answer within "
                                            f"{clock.timeout_s:.3g} s from {names}")
                    status = "failed"
                    break
                self.get_logger().warning(f"trial {trial}: {names} stopped at step {step} "
                                          "(no answer)")
                stopped[missing] = True
                missing = []
            modes = np.where(stopped, STOP, self.modes)
            world.step(modes)
            if time.monotonic() >= next_service:
                # a parameter call (a rate set now is used from the next tick) or an evaluate
                # request, SERVICE_S apart: an executor round costs more than a tick
                executor.spin_once(timeout_sec=0.0)
                next_service = time.monotonic() + SERVICE_S
            self._publish_step(world, trial, found_before)
        elapsed = time.monotonic() - t0
        fp = world.first_passage_steps
        end = C.trial_event("end", trial=trial, seed=self.seed, evaluation=self.evaluation,
                            status=status, robots=cfg.robots, steps_done=world.step_index,
                            n_steps=cfg.n_steps, step_s=cfg.step_s,
                            first_passage_steps=fp.tolist(),
                            final_poses=world.poses().tolist(),
                            failed_robots=[C.robot_name(r) for r in missing],
                            stopped_robots=[C.robot_name(r) for r in np.nonzero(stopped)[0]],
                            wall_s=elapsed)
        self.events_pub.publish(C.trial_event_msg(end))
        rate = world.step_index / elapsed if elapsed > 0 else float("inf")
        self.get_logger().info(f"trial {trial} {status}: {int((fp >= 0).sum())}/{cfg.robots} found "
                               f"the target, {world.step_index} steps at {rate:.0f} ticks/s, "
                               f"{clock.resends - resends_before} ticks sent again, slowest reply "
                               f"{clock.slowest_s:.3g} s, reply timeout {clock.timeout_s:.3g} s")
        return end

    def _publish_step(self, world, trial, found_before):
        step = world.step_index
        fp = world.first_passage_steps
        new = np.nonzero((fp >= 0) & ~found_before)[0]
        if new.size:
            poses = world.poses()
            for r in new:
                self.hits_pub.publish(C.hit_msg(trial, r, fp[r] * self.cfg.step_s,
                                                poses[r, 0], poses[r, 1]))
            found_before[new] = True
        stamp = C.step_to_time(step, self.cfg.step_s)
        self.clock_pub.publish(C.ClockMsg(clock=stamp))
        if step % self.pose_every == 0 or world.done:
            poses = world.poses()
            self.poses_pub.publish(C.poses_msg(poses, stamp))
            # the robots' frames, only while someone subscribes: they cost as much as the poses
            if self.tf_pub is not None and self.tf_pub.get_subscription_count() > 0:
                self.tf_pub.publish(C.robot_frames_msg(poses, stamp))
            self._publish_markers(world, stamp)

    def _publish_markers(self, world, stamp, force=False):
        """RViz markers at marker_rate_hz of wall time (and at each trial's end), only while
        someone subscribes: they cost far more to build than a lockstep tick."""
        now = time.monotonic()
        if self.marker_rate_hz <= 0 or self.markers_pub.get_subscription_count() == 0:
            return
        if not (force or world.done or now - self.last_markers >= 1.0 / self.marker_rate_hz):
            return
        self.last_markers = now
        self.markers_pub.publish(M.markers_msg(self.cfg, world.target, world.poses(),
                                               world.body_centres(),
                                               world.first_passage_steps >= 0, stamp,
                                               new_trial=self.markers_new_trial))
        self.markers_new_trial = False

    def destroy_node(self):
        if self.worker is not None:
            self.worker.stop()
        super().destroy_node()

    # ---- the main loop ---------------------------------------------------------------------------
    def run(self, executor) -> int:
        """Serve until active, then the ping handshake and the trials, each trial started only
        while the node is active (a deactivated node waits between two); 0 once the trials are
        done or the node is shut down, 1 if a trial failed or the robots were not found."""
        failed, trial = False, None
        while True:
            if not self.spin_until_active(executor):
                return 0  # shut down (lifecycle)
            if not (self.lockstep and self.trials > 0):
                self.spin_until_finalized(executor)  # serve evaluate only
                return 0
            if trial is None:
                trial = self.first_trial
            if trial >= self.first_trial + self.trials:
                break
            if not self.robots_found:
                self.running = "the ping handshake"
                try:
                    if not self.wait_for_robots(executor):
                        return 1
                finally:
                    self.running = None
                self.robots_found = True
                continue  # deactivated during the handshake: the first trial waits
            self.running = f"trial {trial}"
            try:
                end = self.run_trial(executor, trial)
            finally:
                self.running = None
            trial += 1
            if end["status"] != "completed":
                failed = True
                if self.on_timeout == "fail":
                    break
            if not self.active and trial < self.first_trial + self.trials:
                self.get_logger().info(f"inactive: trial {trial} waits until the node is "
                                       "activated")
        # let late readers match and take the last events (transient local), then wait until
        # every matched reader (the evaluator) has acknowledged them before this node leaves
        from rclpy.duration import Duration

        flush_until = time.monotonic() + 0.5
        while time.monotonic() < flush_until:
            executor.spin_once(timeout_sec=0.05)
        self.events_pub.wait_for_all_acked(Duration(seconds=5.0))
        return 1 if failed else 0


def main(args=None):
    from kilobot_sim.nodes import run_node

    def body(opts, cleanup):
        node = SimulatorNode()
        cleanup.append(node.destroy_node)
        # the command gate before its node (cleanup runs last to first), whichever configure
        # made it
        cleanup.append(lambda: node.gate is not None and node.gate.destroy())
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        return node.run(executor)

    return exit_now_if_busy(run_node("simulator", "kilobot_swarm simulator node: lockstep "
                                     "trials with controller nodes, and the evaluate service",
                                     body, args))

if __name__ == "__main__":
    sys.exit(main())
