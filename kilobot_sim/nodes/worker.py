"""Worker node: the evaluate protocol (msg_tools.evaluate) on the fast batch engine, and nothing
else on the graph (no lockstep topic, no clock): `ros2 run kilobot_swarm worker`, what
workers.launch.py, `kilobot-swarm launch workers|evolve` and the studies start.

Goals with their ids arrive on the worker's Evaluate action (kilobot_sim.nodes.evaluate_action,
its only interface on the graph besides rclpy's own), wait in a queue, and run one at a time
on a thread of their own in chunks of trials (cancel is checked between chunks), so the executor
keeps answering requests, cancels and parameter calls while the engine runs. Each goal gives one
log line when it is accepted and one when it ends. The simulator node serves the same protocol
beside its lockstep trials (the same EvaluateWorker).

A lifecycle node (nodes/lifecycle.py): configure reads the parameters and creates the evaluate
action; only an active worker accepts goals: an inactive one answers each new goal
busy, saying it is inactive (a pool sends it again later), and lets the goals it holds finish.
With autostart (the default) it configures and activates itself at start.
"""
from __future__ import annotations

import os
import sys
import threading
import time

from kilobot_sim.config import SEED_MAX
from kilobot_sim.nodes import steady_clock
from kilobot_sim.nodes.lifecycle import ManagedNode
from kilobot_sim.nodes.protocol import EvaluateServer
from msg_tools import contract as C
from msg_tools import evaluate as E


def declare_worker_parameters(node):
    """The evaluate protocol's parameters (max_queued_requests, max_request_robot_ticks,
    chunk_robot_ticks), read-only; returns them in that order."""
    def declared(name, default, description, lo, hi):
        return C.declare_read_only(node, name, default, description, lo, hi)

    big = SEED_MAX  # the largest int64, as a ROS integer parameter holds it
    return (declared("max_queued_requests", 16, "evaluate goals a worker queues before it "
                     "answers busy", 1, 10_000),
            declared("max_request_robot_ticks", E.MAX_REQUEST_ROBOT_TICKS, "cost bound of one "
                     "evaluate goal: trials x steps x robots", 1, big),
            declared("chunk_robot_ticks", 20_000_000, "robot-ticks per engine call of an "
                     "evaluate goal (cancel is checked between calls)", 1, big))


HEARTBEAT_S = 1.0
_WORKERS: list = []  # this process's evaluate workers (main() ends at once if one is busy)


class EvaluateWorker:
    """The evaluate protocol's server (protocol.EvaluateServer) behind this node's Evaluate
    action: the server's replies reach their goals through the action alone, goals run one at a
    time on this object's thread in chunks of trials (cancel is checked between chunks), and a
    timer sends the running goal's heartbeat. It accepts goals once activated (accept(True)); until then, and after
    accept(False), new goals are answered busy."""

    INACTIVE = "the worker is inactive (lifecycle): send it again once it is activated"

    def __init__(self, node, max_queued: int, max_robot_ticks: int, chunk_robot_ticks: int):
        _WORKERS.append(self)
        self.node, self.log = node, node.get_logger()
        self.chunk_robot_ticks = chunk_robot_ticks
        # no topic of its own: the action below takes the server's send (replies reach goals)
        self.server = EvaluateServer(lambda text: None, self.log.warning, max_queued,
                                     max_robot_ticks, on_accepted=self._accepted)
        self.server.refusing = self.INACTIVE
        self.thread = threading.Thread(target=self._serve, name="evaluate", daemon=True)
        self.thread.start()
        # a heartbeat while a goal runs: clients time out on silence, not on a long engine call;
        # wall time whatever use_sim_time says (a worker's simulated time is no clock of the ROS
        # graph's, and a client's patience is measured in seconds of its own)
        self.timer = node.create_timer(HEARTBEAT_S, self.server.heartbeat, clock=steady_clock())
        # the goals' one way in (kilobot_interfaces missing: InterfacesMissing, one line)
        from kilobot_sim.nodes.evaluate_action import EvaluateActionServer

        self.action = EvaluateActionServer(node, self.server, max_queued)

    def _accepted(self, job, ahead: int) -> None:
        self.log.info(f"goal {job.id!r} accepted: {job.trials.size} trials of {job.cfg.robots} "
                      f"robots, profile {job.cfg.profile}, {ahead} ahead of it")

    def _serve(self) -> None:
        while (job := self.server.next_job()) is not None:
            t0 = time.perf_counter()
            try:
                text = self._run(job)  # logs a cancel itself
            except Exception as exc:  # noqa: BLE001 - a failed run is a reply, not a crash
                self.log.error(f"goal {job.id!r} failed after {time.perf_counter() - t0:.2f} s: "
                               f"{type(exc).__name__}: {exc}")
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
        self.log.info(f"goal {job.id!r} done: {n} trials in {engine_s:.2f} s")
        return E.done_text(job, records, fit, engine_s, engine_cpu_s, numba.get_num_threads())

    def accept(self, accepting: bool) -> None:
        """New goals are accepted (an active node) or answered busy (an inactive one)."""
        self.server.refusing = None if accepting else self.INACTIVE

    def holding(self) -> str | None:
        """Which goal is queued or running, if any (a lifecycle cleanup waits for it)."""
        with self.server.cond:
            job = self.server.running or next(iter(self.server.queue), None)
        return None if job is None else f"goal {job.id!r} is queued or running"

    def stop(self, release: bool = False) -> None:
        """Stop serving (the process is stopping; release: a lifecycle cleanup, which also
        destroys the action's handles: EvaluateActionServer.destroy)."""
        self.server.stop()
        if self.action is not None:
            self.action.destroy(release)
            self.action = None
        # a daemon thread: a chunk in flight ends with the process (main() does not wait)
        self.thread.join(timeout=0.1)

    def destroy(self) -> None:
        """stop() (the action goes with its node), and the timer off the worker's node (a
        lifecycle cleanup)."""
        self.stop(release=True)
        self.node.destroy_timer(self.timer)

    @property
    def busy(self) -> bool:
        return self.thread.is_alive()


class WorkerNode(ManagedNode):
    """A batch worker: its Evaluate action, and rclpy's own (rosout, parameter events,
    parameter services, the lifecycle services). It has no lockstep and reads
    no world profile: each goal names its own. use_sim_time is unused: its only timer (the
    heartbeat) is wall time.

    configure: reads max_queued_requests, max_request_robot_ticks, chunk_robot_ticks and creates
    the evaluate action; activate: goals are accepted; deactivate: new goals are
    answered busy (inactive), those held finish; cleanup (refused while a goal is held): the
    action goes; shutdown: main() returns, exit 0."""

    def __init__(self, **kwargs):
        super().__init__(C.WORKER_NODE, **kwargs)
        self.worker = None
        self.start()  # autostart: configured (a bad value raises its ConfigError) and active

    def configure_node(self) -> None:
        self.worker = EvaluateWorker(self, *declare_worker_parameters(self))
        self.get_logger().info(f"serving the Evaluate action on "
                               f"{C.evaluate_action_name(self.get_fully_qualified_name())}")

    def release(self) -> None:
        if self.worker is not None:
            self.worker.destroy()
            self.worker = None

    def on_active(self, active: bool) -> None:
        if self.worker is not None:
            self.worker.accept(active)

    def in_use(self) -> str | None:
        return None if self.worker is None else self.worker.holding()

    def destroy_node(self):
        if self.worker is not None:
            self.worker.stop()
        super().destroy_node()


def exit_now_if_busy(rc: int) -> int:
    """After a node's main(): if an engine call is still running on a worker's thread (it takes
    the CPU until its chunk ends, and the interpreter's exit would wait for numba's threads),
    the node has shut down cleanly, so end now, within a second of Ctrl-C or SIGTERM."""
    if any(w.busy for w in _WORKERS):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc


def main(args=None):
    from kilobot_sim.nodes import run_node

    def body(opts, cleanup):
        from rclpy.executors import SingleThreadedExecutor

        node = WorkerNode()
        cleanup.append(node.destroy_node)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        node.spin_until_finalized(executor)  # a lifecycle shutdown ends it

    return exit_now_if_busy(run_node("worker", "kilobot_swarm worker node: serves evaluate "
                                     "goals on the batch engine", body, args))


if __name__ == "__main__":
    sys.exit(main())
