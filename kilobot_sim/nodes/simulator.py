"""Simulator node: lockstep trials with per-robot controller nodes, and the `evaluate` service.

Lockstep: for each step it publishes a tick, waits until every robot's cmd_vel for that tick has
arrived, and steps the world (the batch engine's own kernel, so one seed gives the engine's first
passage times). A robot that does not answer within reply_timeout_s is named in the log and the
trial ends as failed, or, with on_timeout:=stop_robot, the robot stands still for the rest of the
trial. Batch: `evaluate` runs the request in the worker's `evaluate_request` parameter on the
fast engine.
"""
from __future__ import annotations

import sys
import time

import numpy as np
import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from kilobot_controllers.kernels import STOP
from kilobot_sim.config import ConfigError, load_profile
from kilobot_sim.world import TrialWorld
from msg_tools import contract as C
from msg_tools.evaluate import parse_request, refusal_text, result_text


class SimulatorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("kilobot_simulator", **kwargs)
        p = self.declare_parameter
        self.profile = p("profile", "paper").value
        self.trial_length_s = p("trial_length_s", 0.0).value
        self.robots = p("robots", 0).value
        self.seed = p("seed", 1).value
        self.evaluation = p("evaluation", 0).value
        self.first_trial = p("first_trial", 0).value
        self.trials = p("trials", 1).value
        self.reply_timeout_s = p("reply_timeout_s", 2.0).value
        self.discovery_timeout_s = p("discovery_timeout_s", 60.0).value
        self.on_timeout = p("on_timeout", "fail").value
        self.pose_rate_hz = p("pose_rate_hz", 10.0).value
        self.marker_rate_hz = p("marker_rate_hz", 10.0).value  # wall-clock, only when subscribed
        self.lockstep = p("lockstep", True).value
        p(C.PARAM_EVALUATE_REQUEST, "")
        if self.on_timeout not in ("fail", "stop_robot"):
            raise ConfigError("on_timeout", self.on_timeout, "fail or stop_robot")
        overrides = {"trial_length_s": self.trial_length_s} if self.trial_length_s > 0 else {}
        if self.robots > 0:
            overrides["robots"] = self.robots
        self.cfg = load_profile(self.profile, **overrides)
        self.get_logger().info(f"profile {self.profile}: {self.cfg.robots} robots, "
                               f"{self.cfg.trial_length_s:g} s trials, step {self.cfg.step_s:g} s")

        qos = C.reliable_qos()
        self.tick_pub = self.create_publisher(C.TickMsg, C.TOPIC_TICK, qos,
                                              event_callbacks=C.quiet_publisher())
        quiet = {"event_callbacks": C.quiet_publisher()}
        self.clock_pub = self.create_publisher(C.ClockMsg, C.TOPIC_CLOCK, 10, **quiet)
        self.poses_pub = self.create_publisher(C.PosesMsg, C.TOPIC_POSES, qos, **quiet)
        self.target_pub = self.create_publisher(C.TargetMsg, C.TOPIC_TARGET, C.latched_qos(), **quiet)
        self.hits_pub = self.create_publisher(C.HitMsg, C.TOPIC_HITS, qos, **quiet)
        self.events_pub = self.create_publisher(C.EventMsg, C.TOPIC_TRIAL_EVENTS, C.latched_qos(),
                                                **quiet)
        self.markers_pub = self.create_publisher(C.MarkersMsg, C.TOPIC_MARKERS, C.markers_qos(),
                                                 **quiet)
        self.last_markers = 0.0
        frame = C.static_frame_msg(self.get_clock().now().to_msg())
        if frame is not None:  # only where tf2_msgs exists; the .rviz file sets the fixed frame
            self.tf_static_pub = self.create_publisher(type(frame), C.TOPIC_TF_STATIC,
                                                       C.static_frame_qos(), **quiet)
            self.tf_static_pub.publish(frame)
        self.replies = np.full(self.cfg.robots, -1, np.int64)  # step of each robot's last answer
        self.modes = np.zeros(self.cfg.robots, np.int64)
        self.pinged = np.zeros(self.cfg.robots, bool)
        self.gate = CommandGate(self, self.cfg.robots, self._on_cmd) if self.lockstep else None
        self.create_service(C.EvaluateSrv, C.SERVICE_EVALUATE, self._evaluate)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.pending_job = None

    # ---- lockstep ------------------------------------------------------------------------------
    def _on_cmd(self, robot, msg):
        if msg.header.frame_id == C.PING_FRAME:
            self.pinged[robot] = True
            return
        self.modes[robot] = C.twist_to_mode(msg)
        self.replies[robot] = C.time_to_step(msg.header.stamp, self.cfg.step_s)

    def wait_for_robots(self, executor) -> bool:
        """Ping until every robot has answered: then each one hears the ticks."""
        deadline = time.monotonic() + self.discovery_timeout_s
        last_ping = 0.0
        missing = list(range(self.cfg.robots))
        while time.monotonic() < deadline:
            missing = np.nonzero(~self.pinged)[0].tolist()
            if not missing:
                return True
            if self.tick_pub.get_subscription_count() > 0 and time.monotonic() - last_ping > 0.25:
                self.tick_pub.publish(C.tick_msg(self.seed, self.evaluation, C.PING_TRIAL, 0))
                last_ping = time.monotonic()
            if not self.context.ok():
                raise ExternalShutdownException()
            executor.spin_once(timeout_sec=0.0)
            self.gate.poll(0.05)
        self.get_logger().error("robots not discovered within "
                                f"{self.discovery_timeout_s:g} s: "
                                + ", ".join(C.robot_name(r) for r in missing))
        return False

    def run_trial(self, executor, trial: int) -> dict:
        cfg = self.cfg
        world = TrialWorld(cfg, self.seed, self.evaluation, trial)
        start = C.trial_event("start", trial=trial, seed=self.seed, evaluation=self.evaluation,
                              robots=cfg.robots, target=world.target.tolist(),
                              step_s=cfg.step_s, n_steps=cfg.n_steps, profile=cfg.profile)
        self.events_pub.publish(C.json_msg(start))
        self.target_pub.publish(C.target_msg(world.target, C.step_to_time(0, cfg.step_s)))
        pose_every = max(1, int(round(1.0 / (self.pose_rate_hz * cfg.step_s)))) if self.pose_rate_hz > 0 else 0
        stopped = np.zeros(cfg.robots, bool)
        found_before = np.zeros(cfg.robots, bool)
        status, missing = "completed", []
        self.replies[:] = -1
        t0 = time.monotonic()
        while not world.done:
            step = world.step_index
            self.tick_pub.publish(C.tick_msg(self.seed, self.evaluation, trial, step))
            deadline = time.monotonic() + self.reply_timeout_s
            while True:
                waiting = (self.replies != step) & ~stopped
                if not waiting.any():
                    break
                if not self.context.ok():  # Ctrl-C or SIGTERM: stop now, publish nothing
                    raise ExternalShutdownException()
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    missing = np.nonzero(waiting)[0].tolist()
                    break
                self.gate.poll(min(remaining, 0.1))
            if missing:
                names = ", ".join(C.robot_name(r) for r in missing)
                if self.on_timeout == "fail":
                    self.get_logger().error(f"trial {trial} failed at step {step}: no answer within "
                                            f"{self.reply_timeout_s:g} s from {names}")
                    status = "failed"
                    break
                self.get_logger().warning(f"trial {trial}: {names} stopped at step {step} "
                                          "(no answer)")
                stopped[missing] = True
                missing = []
            modes = np.where(stopped, STOP, self.modes)
            world.step(modes)
            self._publish_step(world, trial, found_before, pose_every)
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
        self.events_pub.publish(C.json_msg(end))
        rate = world.step_index / elapsed if elapsed > 0 else float("inf")
        self.get_logger().info(f"trial {trial} {status}: {int((fp >= 0).sum())}/{cfg.robots} found "
                               f"the target, {world.step_index} steps at {rate:.0f} ticks/s")
        return end

    def _publish_step(self, world, trial, found_before, pose_every):
        step = world.step_index
        fp = world.first_passage_steps
        new = np.nonzero((fp >= 0) & ~found_before)[0]
        if new.size:
            poses = world.poses()
            for r in new:
                self.hits_pub.publish(C.hit_msg(trial, r, fp[r] * self.cfg.step_s,
                                                poses[r, 0], poses[r, 1]))
            found_before[new] = True
        if pose_every and (step % pose_every == 0 or world.done):
            stamp = C.step_to_time(step, self.cfg.step_s)
            self.poses_pub.publish(C.poses_msg(world.poses(), stamp))
            self.clock_pub.publish(C.ClockMsg(clock=stamp))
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
        self.markers_pub.publish(C.markers_msg(self.cfg, world.target, world.poses(),
                                               world.body_centres(),
                                               world.first_passage_steps >= 0, stamp))

    # ---- batch service -------------------------------------------------------------------------
    def _check_parameters(self, params):
        for param in params:
            if param.name == C.PARAM_EVALUATE_REQUEST and param.value:
                try:
                    self.pending_job = parse_request(param.value)
                except ValueError as exc:
                    self.pending_job = None
                    return SetParametersResult(successful=False, reason=str(exc))
            elif param.name != C.PARAM_EVALUATE_REQUEST:
                return SetParametersResult(successful=False,
                                           reason=f"{param.name} is read-only while running")
        return SetParametersResult(successful=True)

    def _evaluate(self, request, response):
        from kilobot_sim.engine import simulate
        from kilobot_sim.survival import fit_records

        job = self.pending_job
        if job is None:
            response.success = False
            response.message = refusal_text("", f"no valid {C.PARAM_EVALUATE_REQUEST} is set")
            return response
        t0 = time.perf_counter()
        records = simulate(job.cfg, job.spec, job.seed, job.trials, job.evaluation,
                           job.initial_states)
        engine_s = time.perf_counter() - t0
        response.success = True
        response.message = result_text(job.job, records, fit_records(records, mle=False), engine_s)
        return response


class CommandGate:
    """The robots' cmd_vel subscriptions, read straight from their handles after one wait on
    all of them: the lockstep barrier without an executor round per message. They live on a
    helper node that no executor spins."""

    def __init__(self, node: Node, robots: int, on_cmd):
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        self.node = Node(node.get_name() + "_commands", context=node.context,
                         start_parameter_services=False, enable_rosout=False)
        qos = C.reliable_qos()
        self.subs = [self.node.create_subscription(C.CmdMsg, C.cmd_vel_topic(r), lambda m: None,
                                                   qos, event_callbacks=C.quiet_subscription())
                     for r in range(robots)]
        self.on_cmd = on_cmd
        self.wait_set = _rclpy.WaitSet(len(self.subs), 0, 0, 0, 0, 0, node.context.handle)

    def _drain(self) -> int:
        taken = 0
        for robot, sub in enumerate(self.subs):
            with sub.handle:
                while True:
                    got = sub.handle.take_message(C.CmdMsg, False)
                    if got is None:
                        break
                    self.on_cmd(robot, got[0])
                    taken += 1
        return taken

    def poll(self, timeout_s: float) -> int:
        """Hand every waiting command to on_cmd; wait up to timeout_s if none is waiting."""
        taken = self._drain()
        if taken or timeout_s <= 0:
            return taken
        self.wait_set.clear_entities()
        for sub in self.subs:
            with sub.handle:
                self.wait_set.add_subscription(sub.handle)
        self.wait_set.wait(int(timeout_s * 1e9))
        return self._drain()

    def destroy(self):
        self.node.destroy_node()


def main(args=None):
    from rclpy.exceptions import InvalidParameterTypeException

    from kilobot_sim.nodes import (ignore_further_interrupts, node_options,
                                   parameter_type_error)

    argv = sys.argv if args is None else args
    node_options("simulator", "kilobot_swarm simulator node: "
                 "lockstep trials with controller nodes, and the evaluate service", argv)
    rclpy.init(args=argv)
    node = None
    try:
        node = SimulatorNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        if node.lockstep and node.trials > 0:
            if not node.wait_for_robots(executor):
                return 1
            for trial in range(node.first_trial, node.first_trial + node.trials):
                end = node.run_trial(executor, trial)
                if end["status"] != "completed" and node.on_timeout == "fail":
                    break
            # let late subscribers (the evaluator) take the last events before leaving
            flush_until = time.monotonic() + 0.5
            while time.monotonic() < flush_until:
                executor.spin_once(timeout_sec=0.05)
        else:
            executor.spin()
    except InvalidParameterTypeException as exc:
        return parameter_type_error("simulator", exc)
    except ConfigError as exc:
        sys.stderr.write(f"simulator: error: {exc}\n")
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # Ctrl-C or SIGTERM shut the context down under a call (a publish, a wait): a clean stop
    finally:
        ignore_further_interrupts()
        if node is not None:
            if node.gate is not None:
                node.gate.destroy()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
