"""Simulator node: lockstep trials with per-robot controller nodes, and the `evaluate` service.

Lockstep: for each step it publishes a tick, waits until every robot's cmd_vel for that tick has
arrived, and steps the world (the batch engine's own kernel, so one seed gives the engine's first
passage times). A tick whose answers are late is sent again (a controller answers it with the
same command); a robot that stays silent past the timeout (reply_timeout_s, or more on a machine
whose measured reply times are long: lockstep.ReplyClock) is named in the log and the trial ends
as failed, or, with on_timeout:=stop_robot, the robot stands still for the rest of the trial.
Batch: the evaluate protocol (msg_tools.evaluate) on the fast engine: goals with their ids
arrive on the worker's request topic, wait in a queue, and run one at a time on a thread of
their own in chunks of trials (cancel is checked between chunks), so the executor keeps
answering requests, cancels and parameter calls while the engine runs.
"""
from __future__ import annotations

import os
import sys
import threading
import time

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from kilobot_controllers.kernels import STOP
from kilobot_sim.config import DEFAULT_PROFILE, PROFILES, SEED_MAX, load_profile, profile_note
from kilobot_sim.nodes.command_gate import command_gate
from kilobot_sim.nodes.lockstep import ReplyClock
from kilobot_sim.nodes.protocol import EvaluateServer
from kilobot_sim.world import TrialWorld
from msg_tools import contract as C
from msg_tools import evaluate as E
from msg_tools import markers as M


class SimulatorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("kilobot_simulator", **kwargs)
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
        self.pose_rate_hz = p("pose_rate_hz", 10.0, "pose messages per simulated second "
                              "(0: none)", 0.0, 1000.0)
        self.marker_rate_hz = p("marker_rate_hz", 10.0, "RViz marker arrays per wall-clock second, "
                                "sent only while someone subscribes (0: none)", 0.0, 1000.0)
        self.lockstep = p("lockstep", True, "run lockstep trials (false: serve evaluate only)")
        self.public_command_gate = p("public_command_gate", False, "take the robots' commands "
                                     "through rclpy's public API (an executor) instead of a "
                                     "wait set on rclpy internals: slower, same trials")
        self.max_queued = p("max_queued_requests", 16, "evaluate goals a worker queues before "
                            "it answers busy", 1, 10_000)
        self.max_robot_ticks = p("max_request_robot_ticks", E.MAX_REQUEST_ROBOT_TICKS,
                                 "cost bound of one evaluate goal: trials x steps x robots",
                                 1, big)
        self.chunk_robot_ticks = p("chunk_robot_ticks", 20_000_000, "robot-ticks per engine "
                                   "call of an evaluate goal (cancel is checked between calls)",
                                   1, big)
        overrides = {"trial_length_s": self.trial_length_s} if self.trial_length_s > 0 else {}
        if self.robots > 0:
            overrides["robots"] = self.robots
        self.cfg = load_profile(self.profile, **overrides)
        self.get_logger().info(f"profile {self.profile}: {self.cfg.robots} robots, "
                               f"{self.cfg.trial_length_s:g} s trials, step {self.cfg.step_s:g} s")
        if profile_note(self.profile):
            self.get_logger().info(profile_note(self.profile))

        qos = C.reliable_qos()
        self.tick_pub = self.create_publisher(C.TickMsg, C.TOPIC_TICK, qos,
                                              event_callbacks=C.quiet_publisher())
        quiet = {"event_callbacks": C.quiet_publisher()}
        self.clock_pub = self.create_publisher(C.ClockMsg, C.TOPIC_CLOCK, 10, **quiet)
        self.poses_pub = self.create_publisher(C.PosesMsg, C.TOPIC_POSES, qos, **quiet)
        self.target_pub = self.create_publisher(C.TargetMsg, C.TOPIC_TARGET, C.latched_qos(), **quiet)
        self.hits_pub = self.create_publisher(C.HitMsg, C.TOPIC_HITS, qos, **quiet)
        self.events_pub = self.create_publisher(C.EventMsg, C.TOPIC_TRIAL_EVENTS, C.events_qos(),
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
        self.awaited_step = -1
        # the barrier's re-sends and its timeout, scaled by the reply times measured so far
        self.clock = ReplyClock(self.reply_timeout_s)
        self.modes = np.zeros(self.cfg.robots, np.int64)
        self.pinged = np.zeros(self.cfg.robots, bool)
        self.gate = (command_gate(self, self.cfg.robots, self._on_cmd, self.public_command_gate)
                     if self.lockstep else None)
        self.worker = EvaluateWorker(self, self.max_queued, self.max_robot_ticks,
                                     self.chunk_robot_ticks)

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
            if not self.context.ok():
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
        self.events_pub.publish(C.json_msg(start))
        self.target_pub.publish(C.target_msg(world.target, C.step_to_time(0, cfg.step_s)))
        pose_every = max(1, int(round(1.0 / (self.pose_rate_hz * cfg.step_s)))) if self.pose_rate_hz > 0 else 0
        stopped = np.zeros(cfg.robots, bool)
        found_before = np.zeros(cfg.robots, bool)
        status, missing = "completed", []
        self.replies[:] = -1
        clock = self.clock
        resends_before = clock.resends
        t0 = time.monotonic()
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
                if not self.context.ok():  # Ctrl-C or SIGTERM: stop now, publish nothing
                    raise ExternalShutdownException()
                if not rclpy.ok():
                    raise KeyboardInterrupt
                now = time.monotonic()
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
                               f"the target, {world.step_index} steps at {rate:.0f} ticks/s, "
                               f"{clock.resends - resends_before} ticks sent again, slowest reply "
                               f"{clock.slowest_s:.3g} s, reply timeout {clock.timeout_s:.3g} s")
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
        self.markers_pub.publish(M.markers_msg(self.cfg, world.target, world.poses(),
                                               world.body_centres(),
                                               world.first_passage_steps >= 0, stamp))

    def destroy_node(self):
        self.worker.stop()
        super().destroy_node()


HEARTBEAT_S = 1.0
_WORKERS: list = []  # this process's evaluate workers (main() ends at once if one is busy)


class EvaluateWorker:
    """The evaluate protocol's server (protocol.EvaluateServer) on this node's topics: the
    server's replies go out on the reply topic, goals run one at a time on this object's thread
    in chunks of trials (cancel is checked between chunks), and a timer sends the running goal's
    heartbeat."""

    def __init__(self, node, max_queued: int, max_robot_ticks: int, chunk_robot_ticks: int):
        _WORKERS.append(self)
        self.node, self.log = node, node.get_logger()
        self.chunk_robot_ticks = chunk_robot_ticks
        qos = C.evaluate_qos()
        self.pub = node.create_publisher(C.EvaluateReplyMsg, C.TOPIC_EVALUATE_REPLY, qos)
        self.server = EvaluateServer(self._send, self.log.warning, max_queued, max_robot_ticks)
        node.create_subscription(C.EvaluateRequestMsg, C.TOPIC_EVALUATE_REQUEST,
                                 self.on_request, qos)
        self.thread = threading.Thread(target=self._serve, name="evaluate", daemon=True)
        self.thread.start()
        # a heartbeat while a goal runs: clients time out on silence, not on a long engine call
        node.create_timer(HEARTBEAT_S, self.server.heartbeat)
        # the same goals as a typed action, where kilobot_interfaces is built
        self.action = None
        try:
            from kilobot_sim.nodes.evaluate_action import EvaluateActionServer

            self.action = EvaluateActionServer(node, self.server, max_queued)
        except ImportError as exc:
            self.log.info(f"string protocol only: {exc}")

    def _send(self, text: str) -> None:
        try:
            self.pub.publish(C.EvaluateReplyMsg(data=text))
        except Exception as exc:  # noqa: BLE001 - a shut-down context while stopping
            if not self.server.stopping:
                self.log.warning(f"could not publish a reply: {exc}")

    def on_request(self, msg) -> None:
        try:
            self.server.on_request(msg.data)
        except Exception as exc:  # noqa: BLE001 - no request may end the worker
            self.log.error(f"request handling failed: {type(exc).__name__}: {exc}")

    def _serve(self) -> None:
        while (job := self.server.next_job()) is not None:
            try:
                text = self._run(job)
            except Exception as exc:  # noqa: BLE001 - a failed run is a reply, not a crash
                self.log.error(f"goal {job.id!r} failed: {type(exc).__name__}: {exc}")
                text = E.reply_text(job.id, "failed", job.sha256,
                                    reason=f"{type(exc).__name__}: {str(exc)[:300]}")
            self.server.job_ended(job, text)

    def _run(self, job) -> str:
        import numba

        from kilobot_sim.engine import TrialRecords, simulate
        from kilobot_sim.survival import fit_records

        per_trial = max(1, job.cfg.n_steps * job.cfg.robots)
        chunk = max(numba.get_num_threads(), self.chunk_robot_ticks // per_trial, 1)
        parts, t0, c0, n = [], time.perf_counter(), time.process_time(), job.trials.size
        for start in range(0, n, chunk):
            if self.server.should_stop():
                self.log.info(f"goal {job.id!r} cancelled after {start} of {n} trials")
                return E.reply_text(job.id, "cancelled", job.sha256, trials_done=start)
            parts.append(simulate(job.cfg, job.spec, job.seed, job.trials[start:start + chunk],
                                  job.evaluation, job.initial_states))
            self.server.progress(job, min(n, start + chunk))
        records = TrialRecords.concatenate(parts)
        engine_s, engine_cpu_s = time.perf_counter() - t0, time.process_time() - c0
        fit = fit_records(records, mle=False, at_risk_one_short=job.cfg.compat == "original-code")
        return E.done_text(job, records, fit, engine_s, engine_cpu_s, numba.get_num_threads())

    def stop(self) -> None:
        self.server.stop()
        if self.action is not None:
            self.action.destroy()
        # a daemon thread: a chunk in flight ends with the process (main() does not wait)
        self.thread.join(timeout=0.1)

    @property
    def busy(self) -> bool:
        return self.thread.is_alive()


def main(args=None):
    from kilobot_sim.nodes import run_node

    def body(opts, cleanup):
        node = SimulatorNode()
        cleanup.append(node.destroy_node)
        if node.gate is not None:
            cleanup.append(node.gate.destroy)  # before its node (cleanup runs last to first)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        if not (node.lockstep and node.trials > 0):
            executor.spin()
            return 0
        if not node.wait_for_robots(executor):
            return 1
        failed = False
        for trial in range(node.first_trial, node.first_trial + node.trials):
            end = node.run_trial(executor, trial)
            if end["status"] != "completed":
                failed = True
                if node.on_timeout == "fail":
                    break
        # let late readers match and take the last events (transient local), then wait until
        # every matched reader (the evaluator) has acknowledged them before this node leaves
        from rclpy.duration import Duration

        flush_until = time.monotonic() + 0.5
        while time.monotonic() < flush_until:
            executor.spin_once(timeout_sec=0.05)
        node.events_pub.wait_for_all_acked(Duration(seconds=5.0))
        return 1 if failed else 0

    rc = run_node("simulator", "kilobot_swarm simulator node: lockstep trials with controller "
                  "nodes, and the evaluate service", body, args)
    if any(w.busy for w in _WORKERS):
        # an engine call is still running on its thread (it takes the CPU until its chunk
        # ends, and the interpreter's exit would wait for numba's threads): the node has shut
        # down cleanly, so end now, within a second of Ctrl-C or SIGTERM
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc

if __name__ == "__main__":
    sys.exit(main())
