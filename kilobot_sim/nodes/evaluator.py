"""Evaluator node: logs first passage times durably and serves the survival analysis.

Every hit and every finished trial is appended to a JSON-lines log as it arrives and handed to
the operating system at once (a crash of the node loses nothing it has taken); the file is
fsynced at most SYNC_S after a trial's record, and when the node stops. On start the node reads
its log back, so a restarted evaluator carries on. Trials are pooled as they arrive (an
incremental Kaplan-Meier, survival.PooledFirstPassage), and the summary (Kaplan-Meier and the
Weibull fits over all completed trials) is refitted on a timer, at most every SUMMARY_S and
never taking more than a fifth of the node's time, so the node keeps up with any rate of trial
events; it is published (kilobot_interfaces/Summary, latched) and served by the summary service
(its JSON). Hits and trial events arrive typed (kilobot_interfaces/Hit, TrialEvent) and are logged
as their dicts (contract.hit_fields, trial_event_fields), so the log's JSON lines are those of
earlier versions and an old log resumes. Failed trials are logged but not counted. Events still queued in the reader when the node stops are logged before it ends.

The log's default place is keyed by the node's fully qualified name, never the working folder,
so two evaluators in two namespaces keep two logs: <ROS log folder>/kilobot_swarm/<namespace>/
<node name>/log.jsonl, the ROS log folder being ROS_LOG_DIR, else ROS_HOME/log, else ~/.ros/log
(as rcl finds it). use_sim_time is unused: the node's timer (fsync and refits) is wall time.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import rclpy
from rclpy.node import Node

from kilobot_sim.survival import PooledFirstPassage
from msg_tools import contract as C

RECORD_SCHEMA = "kilobot-evaluator-record/1"
LOG_NAME = "log.jsonl"
#: the longest a logged trial waits for its fsync (seconds)
SYNC_S = 0.2
#: the shortest time between two summaries (seconds)
SUMMARY_S = 0.2
#: a refit may take at most this share of the node's time (the rest logs events)
FIT_SHARE = 0.2


def ros_log_dir(env=None) -> Path:
    """The ROS log folder, as rcl finds it: ROS_LOG_DIR, else ROS_HOME/log, else ~/.ros/log."""
    env = os.environ if env is None else env
    if env.get("ROS_LOG_DIR"):
        return Path(env["ROS_LOG_DIR"]).expanduser()
    if env.get("ROS_HOME"):
        return Path(env["ROS_HOME"]).expanduser() / "log"
    return Path("~/.ros/log").expanduser()


def default_log_path(fully_qualified_name: str, env=None) -> Path:
    """<ROS log folder>/kilobot_swarm/<namespace>/<node>/log.jsonl of a node's fully qualified
    name (/arena_a/kilobot_evaluator): one log per evaluator, wherever it is started from."""
    parts = [p for p in fully_qualified_name.split("/") if p]
    return ros_log_dir(env).joinpath("kilobot_swarm", *parts, LOG_NAME)


class EvaluationLog:
    """The evaluator's durable state: one JSON line per hit and per finished trial."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.trials: dict[tuple, str] = {}  # (seed, evaluation, trial) -> status
        self.pooled = PooledFirstPassage()  # the completed trials' first passage times
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.is_file():
            with open(self.path, "rb") as f:
                for line in f:
                    try:
                        rec = json.loads(line)
                    except (json.JSONDecodeError, UnicodeDecodeError):
                        continue  # a line cut by a crash
                    if (isinstance(rec, dict) and rec.get("schema") == RECORD_SCHEMA
                            and rec.get("type") == "trial"):
                        self._keep(rec)
        self.file = open(self.path, "a")
        self.unsynced = False

    def _keep(self, record: dict) -> None:
        key = (record["seed"], record["evaluation"], record["trial"])
        if key in self.trials:
            return
        self.trials[key] = record["status"]
        if record["status"] == "completed":
            self.pooled.add(record["first_passage_s"], record["found"], record["horizon_s"])

    def append(self, record: dict) -> None:
        self.file.write(json.dumps({"schema": RECORD_SCHEMA, **record}) + "\n")

    def add_trial(self, record: dict) -> None:
        self.append({"type": "trial", **record})
        self.file.flush()  # the operating system has it: a crash of the node loses nothing
        self.unsynced = True
        self._keep(record)

    def sync(self) -> None:
        if self.unsynced:
            self.file.flush()
            os.fsync(self.file.fileno())
            self.unsynced = False

    def completed(self) -> int:
        return sum(status == "completed" for status in self.trials.values())

    def close(self) -> None:
        if not self.file.closed:
            self.sync()
            self.file.close()


def summarize(log: EvaluationLog) -> dict:
    summary = {"schema": C.SCHEMA_SUMMARY, "trials": log.completed()}
    if log.pooled.n:
        summary.update(log.pooled.summary())
    return summary


class EvaluatorNode(Node):
    def __init__(self, **kwargs):
        super().__init__(C.EVALUATOR_NODE, **kwargs)
        log_path = C.declare_read_only(self, "log_path", "", "the evaluator's JSON-lines log, "
                                       "resumed on start (empty: <ROS log folder>/kilobot_swarm/"
                                       "<namespace>/<node>/log.jsonl)")
        log_path = log_path or str(default_log_path(self.get_fully_qualified_name()))
        # lifelines takes seconds to import: now, not under the first burst of events
        import lifelines  # noqa: F401

        self.log = EvaluationLog(Path(log_path))
        self.hits: dict[tuple, dict] = {}
        self.summary = summarize(self.log)
        qos = C.reliable_qos()
        self.summary_pub = self.create_publisher(C.SummaryMsg, C.TOPIC_SUMMARY, C.latched_qos())
        self.create_subscription(C.HitMsg, C.TOPIC_HITS, self.on_hit, qos)
        # deep and reliable on both sides: a burst or a stalled evaluator loses no trial event
        self.events_sub = self.create_subscription(C.EventMsg, C.TOPIC_TRIAL_EVENTS,
                                                   self.on_event, C.events_qos())
        self.create_service(C.SummarySrv, C.SERVICE_SUMMARY, self.on_summary)
        self.get_logger().info(f"log {log_path}: {self.log.completed()} completed trials so far")
        self.summary_pub.publish(C.summary_msg(self.summary))
        # events are logged as they arrive; the fit runs on this timer, not once per event
        self.dirty = False
        self.next_fit = 0.0
        from kilobot_sim.nodes import steady_clock

        self.create_timer(min(SYNC_S, SUMMARY_S), self._tick, clock=steady_clock())

    def on_hit(self, msg):
        hit = C.hit_fields(msg)
        self.hits.setdefault(hit["trial"], {})[hit["robot"]] = hit["time_s"]
        self.log.append({"type": "hit", **hit})

    def drain(self) -> int:
        """Run every callback already waiting, without waiting for more: the events the reader
        still holds are logged (and any hit, tick or summary request handled) as if the node had
        kept spinning. Public rclpy API only: the node's executor (or one of its own, once the
        spin loop's is gone) hands over its ready callbacks until none is left. Returns how many
        ran."""
        from rclpy.executors import (ExternalShutdownException, ShutdownException,
                                     SingleThreadedExecutor, TimeoutException)

        executor = self.executor
        own = executor is None
        if own:
            executor = SingleThreadedExecutor(context=self.context)
            executor.add_node(self)
        ran, rounds = 0, None
        try:
            while ran != rounds:  # a round of waiting that finds nothing ready ends it
                rounds = ran
                try:  # one wait's ready callbacks; a wait of timeout 0 then raises Timeout
                    while True:
                        handler, _, _ = executor.wait_for_ready_callbacks(timeout_sec=0.0)
                        handler()
                        handler.result()  # a callback's exception, as spin_once raises it
                        ran += 1
                except TimeoutException:
                    pass
        except (ShutdownException, ExternalShutdownException):
            pass  # the context is going down
        finally:
            if own:
                executor.remove_node(self)
                executor.shutdown(timeout_sec=0)
        return ran

    def on_event(self, msg):
        try:
            self._on_event(C.trial_event_fields(msg))
        except ValueError as exc:  # an event kind of neither START nor END
            self.get_logger().warning(f"ignored a trial event: {type(exc).__name__}: {exc}")

    def _on_event(self, event):
        if event["event"] != "end":
            return
        key = (event["seed"], event["evaluation"], event["trial"])
        if key in self.log.trials:
            return  # a latched event seen again after a restart
        steps, n_steps, step_s = event["first_passage_steps"], event["n_steps"], event["step_s"]
        found = [s >= 0 for s in steps]
        times = [(s if s >= 0 else n_steps) * step_s for s in steps]
        heard = self.hits.pop(event["trial"], {})
        if heard and set(heard) != {r for r, f in enumerate(found) if f}:
            self.get_logger().warning(f"trial {event['trial']}: hits heard {sorted(heard)} differ "
                                      "from the end event's; using the end event")
        record = {"seed": event["seed"], "evaluation": event["evaluation"],
                  "trial": event["trial"], "status": event["status"],
                  "first_passage_s": times, "found": found, "horizon_s": n_steps * step_s,
                  "failed_robots": event["failed_robots"]}
        self.log.add_trial(record)
        self.dirty = True
        self.get_logger().debug(f"trial {event['trial']} {event['status']} logged")

    def _tick(self):
        self.log.sync()
        if self.dirty and time.monotonic() >= self.next_fit:
            self._publish_summary()

    def _publish_summary(self):
        if not self.dirty:
            return
        self.dirty = False
        t0 = time.monotonic()
        self.summary = summarize(self.log)
        # the next refit waits so that fitting takes at most FIT_SHARE of the time
        took = time.monotonic() - t0
        self.next_fit = time.monotonic() + max(SUMMARY_S, took * (1 - FIT_SHARE) / FIT_SHARE)
        self.summary_pub.publish(C.summary_msg(self.summary))
        t_f = self.summary.get("t_f")
        self.get_logger().info(f"over {self.summary['trials']} trials t_f = "
                               + (f"{t_f:.1f} s" if t_f is not None else "n/a"))

    def on_summary(self, request, response):
        self._publish_summary()
        response.summary = C.summary_msg(self.summary)
        return response

    def destroy_node(self):
        # events the reader holds but the executor never handed over are logged, not lost
        try:
            self.drain()
        finally:
            self.log.close()
            super().destroy_node()


def main(args=None):
    from kilobot_sim.nodes import run_node

    def body(opts, cleanup):
        import signal

        from rclpy.executors import SingleThreadedExecutor

        # Ctrl-C, SIGTERM and SIGHUP end the loop between two callbacks, never inside one (an
        # event taken from the reader and not yet logged would be lost); the context stays up,
        # so the node then logs what its reader still holds. Set before the node is made (its
        # imports take seconds): a signal then only ends the node once it stands, without a
        # KeyboardInterrupt inside rclpy's own calls
        stop: list = []
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, lambda signum, frame: stop.append(signum))
        node = EvaluatorNode()
        cleanup.append(node.destroy_node)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)

    return run_node("evaluator", "kilobot_swarm evaluator node: logs first passage times and "
                    "serves the survival fit", body, args)

if __name__ == "__main__":
    sys.exit(main())
