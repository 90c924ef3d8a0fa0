"""The evaluator under a burst of trial events, printed as JSON: events logged per second (trial
records in its durable log over the time from the first publish to the last record), and the
summary's lag (from the burst's last publish to a summary that counts every trial).
Usage: python bench/evaluator_bench.py [--events 10000] [--robots 20] [--domain 231] [--timeout 600]
"""
import argparse
import atexit
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from kilobot_sim import nodes as N  # noqa: E402
from kilobot_sim.nodes.launcher import ProcessGroup, _params  # noqa: E402
from kilobot_sim.nodes.processes import dds_environment  # noqa: E402
from msg_tools import contract as C  # noqa: E402


def records_in(path: Path) -> int:
    try:
        with open(path, "rb") as f:
            return sum(b'"type": "trial"' in line for line in f)
    except OSError:
        return 0


def burst(events: int, robots: int, domain: int, timeout: float) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    env = dds_environment(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    scratch = Path(tempfile.mkdtemp(prefix="kilobot-bench-"))
    atexit.register(shutil.rmtree, scratch, ignore_errors=True)
    log = scratch / "log.jsonl"
    group = ProcessGroup(env, scratch)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        node = rclpy.create_node("bench_events", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        summaries = []
        node.create_subscription(C.SummaryMsg, C.TOPIC_SUMMARY,
                                 lambda m: summaries.append(C.summary_fields(m)), C.latched_qos())
        pub = node.create_publisher(C.EventMsg, C.TOPIC_TRIAL_EVENTS, C.events_qos())
        group.start("evaluator", N.EVALUATOR, _params(log_path=str(log)))
        deadline = time.monotonic() + 120
        while not (pub.get_subscription_count() > 0 and summaries):
            assert time.monotonic() < deadline, "the evaluator was not discovered"
            ex.spin_once(timeout_sec=0.05)
        msgs = [C.trial_event_msg(C.trial_event(
            "end", trial=t, seed=1, evaluation=0, status="completed", robots=robots,
            steps_done=96_000, n_steps=96_000, step_s=1 / 32,
            first_passage_steps=[(t * 7919 + r * 104_729) % 120_000 - 24_000
                                 for r in range(robots)],
            final_poses=[[0.0, 0.0, 0.0]] * robots, failed_robots=[], stopped_robots=[],
            wall_s=0.0)) for t in range(events)]
        t0 = time.monotonic()
        for m in msgs:
            pub.publish(m)
        published = time.monotonic()
        lag = None
        deadline = published + timeout
        while time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.02)
            if summaries and summaries[-1].get("trials") == events:
                lag = time.monotonic() - published
                break
        logged_at = time.monotonic()
        logged = records_in(log)
        return {"events": events, "robots": robots, "publish_s": published - t0,
                "logged": logged, "events_logged_per_s": logged / (logged_at - t0),
                "summary_lag_after_burst_s": lag}
    finally:
        group.stop()
        rclpy.shutdown(context=ctx)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--events", type=int, default=10_000)
    ap.add_argument("--robots", type=int, default=20)
    ap.add_argument("--domain", type=int, default=231)
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds to wait for the summary")
    a = ap.parse_args()
    print(json.dumps(burst(a.events, a.robots, a.domain, a.timeout), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
