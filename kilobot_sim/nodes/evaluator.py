"""Evaluator node: logs first passage times durably and serves the survival analysis.

Every hit is appended to a JSON-lines log as it arrives, and each finished trial adds a record
line; the file is flushed and fsynced at each trial's end, so a crash loses at most the current
trial. On start the node reads its log back, so a restarted evaluator carries on. After each
trial it fits Kaplan-Meier and the Weibull over all completed trials and publishes the summary
(also served by the summary service). Failed trials are logged but not counted.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import rclpy
from rclpy.node import Node

from kilobot_sim.survival import FirstPassageFit
from msg_tools import contract as C

RECORD_SCHEMA = "kilobot-evaluator-record/1"


class EvaluationLog:
    """The evaluator's durable state: one JSON line per hit and per finished trial."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.trials: dict[tuple, dict] = {}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.is_file():
            for line in self.path.read_text().splitlines():
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut by a crash
                if rec.get("schema") == RECORD_SCHEMA and rec.get("type") == "trial":
                    self.trials[(rec["seed"], rec["evaluation"], rec["trial"])] = rec
        self.file = open(self.path, "a")

    def append(self, record: dict, sync: bool = False) -> None:
        self.file.write(json.dumps({"schema": RECORD_SCHEMA, **record}) + "\n")
        if sync:
            self.file.flush()
            os.fsync(self.file.fileno())

    def add_trial(self, record: dict) -> None:
        self.append({"type": "trial", **record}, sync=True)
        self.trials[(record["seed"], record["evaluation"], record["trial"])] = record

    def completed(self) -> list[dict]:
        return [r for r in self.trials.values() if r["status"] == "completed"]

    def close(self) -> None:
        self.file.close()


def summarize(records: list[dict]) -> dict:
    summary = {"schema": C.SCHEMA_SUMMARY, "trials": len(records)}
    if not records:
        return summary
    times = np.concatenate([r["first_passage_s"] for r in records])
    found = np.concatenate([r["found"] for r in records])
    horizon = max(r["horizon_s"] for r in records)
    summary.update(FirstPassageFit().fit(times, found, horizon).summary(json_safe=True))
    return summary


class EvaluatorNode(Node):
    def __init__(self, **kwargs):
        super().__init__(C.EVALUATOR_NODE, **kwargs)
        log_path = C.declare_read_only(self, "log_path", "runs/evaluator/log.jsonl",
                                       "the evaluator's JSON-lines log (resumed on start)")
        self.log = EvaluationLog(Path(log_path))
        self.hits: dict[tuple, dict] = {}
        self.summary = summarize(self.log.completed())
        qos = C.reliable_qos()
        self.summary_pub = self.create_publisher(C.SummaryMsg, C.TOPIC_SUMMARY, C.latched_qos())
        self.create_subscription(C.HitMsg, C.TOPIC_HITS, self.on_hit, qos)
        # deep and reliable on both sides: a burst or a stalled evaluator loses no trial event
        self.create_subscription(C.EventMsg, C.TOPIC_TRIAL_EVENTS, self.on_event, C.events_qos())
        self.create_service(C.SummarySrv, C.SERVICE_SUMMARY, self.on_summary)
        self.get_logger().info(f"log {log_path}: {len(self.log.completed())} completed trials so far")
        self.summary_pub.publish(C.json_msg(self.summary))
        # the fit runs at most every 0.2 s, not once per event: a burst of trial events is
        # logged as fast as it arrives and summarised once
        self.dirty = False
        self.create_timer(0.2, self._publish_summary)

    def on_hit(self, msg):
        hit = C.hit_fields(msg)
        self.hits.setdefault(hit["trial"], {})[hit["robot"]] = hit["time_s"]
        self.log.append({"type": "hit", **hit})

    def on_event(self, msg):
        try:
            event = C.parse_json(msg.data, C.SCHEMA_TRIAL_EVENT)
            self._on_event(event)
        except (ValueError, KeyError, TypeError, RecursionError) as exc:
            self.get_logger().warning(f"ignored a trial event: {type(exc).__name__}: {exc}")

    def _on_event(self, event):
        if event["event"] != "end":
            return
        key = (event["seed"], event["evaluation"], event["trial"])
        if key in self.log.trials:
            return  # a latched event seen again after a restart
        steps = np.array(event["first_passage_steps"])
        found = steps >= 0
        times = np.where(found, steps, event["n_steps"]) * event["step_s"]
        heard = self.hits.pop(event["trial"], {})
        if set(heard) != set(np.nonzero(found)[0].tolist()):
            self.get_logger().warning(f"trial {event['trial']}: hits heard {sorted(heard)} differ "
                                      "from the end event's; using the end event")
        record = {"seed": event["seed"], "evaluation": event["evaluation"],
                  "trial": event["trial"], "status": event["status"],
                  "first_passage_s": times.tolist(), "found": found.tolist(),
                  "horizon_s": event["n_steps"] * event["step_s"],
                  "failed_robots": event.get("failed_robots", [])}
        self.log.add_trial(record)
        self.dirty = True
        self.get_logger().info(f"trial {event['trial']} {event['status']} logged")

    def _publish_summary(self):
        if not self.dirty:
            return
        self.dirty = False
        self.summary = summarize(self.log.completed())
        self.summary_pub.publish(C.json_msg(self.summary))
        t_f = self.summary.get("t_f")
        self.get_logger().info(f"over {self.summary['trials']} trials t_f = "
                               + (f"{t_f:.1f} s" if t_f is not None else "n/a"))

    def on_summary(self, request, response):
        self._publish_summary()
        response.success = True
        response.message = json.dumps(self.summary)
        return response

    def destroy_node(self):
        self.log.close()
        super().destroy_node()


def main(args=None):
    from kilobot_sim.nodes import run_node

    def body(opts, cleanup):
        node = EvaluatorNode()
        cleanup.append(node.destroy_node)
        rclpy.spin(node)

    return run_node("evaluator", "kilobot_swarm evaluator node: logs first passage times and "
                    "serves the survival fit", body, args)

if __name__ == "__main__":
    sys.exit(main())
