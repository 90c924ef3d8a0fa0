"""ROS node-graph benchmarks, printed as JSON:
  lockstep   ticks/s of a lockstep trial with 20 controller nodes in --processes processes
  evaluate   the Evaluate action's overhead beyond the engine's own time, per goal
  ga         wall time of GA generations (P = 40 x S_e = 8, paper scale) on --workers workers
  startup    seconds from starting 20 controller nodes (in 2 and in 20 processes) and the
             simulator until the first trial starts (discovery of the whole graph), median of 3
Usage: python bench/ros_bench.py [--what lockstep,evaluate,ga] [--processes 2] [--ticks 1920]
"""
import argparse
import atexit
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from kilobot_sim.nodes.launcher import ProcessGroup, _params  # noqa: E402
from kilobot_sim import nodes as N  # noqa: E402
from kilobot_sim.nodes.processes import clean_fastdds_shm, dds_environment, fastdds_shm_files  # noqa: E402
from msg_tools import contract as C  # noqa: E402


def group(domain):
    env = dds_environment(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    logs = Path(tempfile.mkdtemp(prefix="kilobot-bench-"))
    atexit.register(shutil.rmtree, logs, ignore_errors=True)  # the nodes' logs are scratch
    return ProcessGroup(env, logs)


def lockstep(processes: int, seconds: float, domain: int) -> dict:
    g = group(domain)
    try:
        per = [list(range(20))[i::processes] for i in range(processes)]
        for i, robots in enumerate(per):
            g.start(f"ctrl{i}", N.CONTROLLER,
                    ["--robots", ",".join(map(str, robots)), *_params(controller="lmcrw")])
        sim = g.start("sim", N.SIMULATOR, _params(trial_length_s=seconds, trials=1))
        sim.wait(1200)
        text = sim.log_path.read_text()
        line = [ln for ln in text.splitlines() if "ticks/s" in ln][-1]
        rate = float(line.split(" at ")[1].split(" ticks/s")[0])
        return {"controller_processes": processes, "ticks": int(seconds * 32), "ticks_per_s": rate}
    finally:
        g.stop()


def startup(processes: int, domain: int, repeats: int = 3) -> dict:
    """Start-up of a 20-robot graph: processes started until the first trial's start event."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    times = []
    for k in range(repeats):
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=domain + k)
        node = rclpy.create_node("bench_listener", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        started = []
        node.create_subscription(C.EventMsg, C.TOPIC_TRIAL_EVENTS,
                                 lambda m: started.append(time.monotonic()), C.events_qos())
        g = group(domain + k)
        try:
            t0 = time.monotonic()
            for i in range(processes):
                robots = list(range(20))[i::processes]
                g.start(f"ctrl{i}", N.CONTROLLER,
                        ["--robots", ",".join(map(str, robots)), *_params(controller="lmcrw")])
            g.start("sim", N.SIMULATOR, _params(trial_length_s=1.0, trials=1,
                                                event_subscribers=1))
            while not started and time.monotonic() - t0 < 300:
                ex.spin_once(timeout_sec=0.05)
            times.append(started[0] - t0)
        finally:
            g.stop()
            ex.shutdown()
            node.destroy_node()
            rclpy.shutdown(context=ctx)
    return {"controller_processes": processes, "robots": 20, "startup_s": times,
            "median_s": statistics.median(times)}


def evaluate_overhead(domain: int, calls: int = 20) -> dict:
    """Wall time of one goal through the Evaluate action (send the goal, get its result) beyond
    the engine's own time, one goal at a time."""
    import rclpy
    from rclpy.action import ActionClient
    from rclpy.executors import SingleThreadedExecutor

    from msg_tools.evaluate import request_text

    g = group(domain)
    g.start("worker", N.SIMULATOR, [*_params(lockstep="false"), "-r", "__node:=bench_worker"])
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("bench_client", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    overheads, engine = [], []
    client = ActionClient(node, C.evaluate_action(), C.evaluate_action_name("/bench_worker"))

    def wait(future):
        while not future.done():
            ex.spin_once(timeout_sec=0.01)
        return future.result()

    try:
        while not client.server_is_ready():
            ex.spin_once(timeout_sec=0.05)
        for i in range(calls + 2):
            goal = C.evaluate_goal_msg(json.loads(request_text(
                f"bench-{i}", {"name": "lmcrw", "rho": 0.75, "alpha": 1.8}, seed=1, trials=8)))
            t0 = time.perf_counter()
            result = wait(wait(client.send_goal_async(goal)).get_result_async()).result
            wall = time.perf_counter() - t0
            assert result.status == "done", result.reason
            if i >= 2:  # the first calls compile or load the engine
                overheads.append(wall - result.engine_s)
                engine.append(result.engine_s)
    finally:
        client.destroy()
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        g.stop()
    return {"calls": calls, "trials_per_call": 8, "engine_s_median": statistics.median(engine),
            "overhead_ms_median": 1000 * statistics.median(overheads),
            "overhead_ms_max": 1000 * max(overheads)}


def ga(workers: int, generations: int, domain: int) -> dict:
    g = group(domain)
    try:
        for w in range(workers):
            g.start(f"w{w}", N.SIMULATOR, [*_params(lockstep="false"), "-r", f"__node:=w{w}"])
        ck = g.log_dir / "ck.jsonl"
        driver = g.start("driver", N.GA_DRIVER, _params(
            generations=generations, checkpoint=ck))
        driver.wait(1800)
        text = driver.log_path.read_text()
        walls = [float(ln.split(" s wall")[0].rsplit(", ", 1)[1]) for ln in text.splitlines()
                 if " s wall" in ln]
        return {"workers": workers, "population": 40, "trials_per_individual": 8,
                "generation_wall_s": walls, "first_generation_includes_compile": True}
    finally:
        g.stop()


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--what", default="lockstep,evaluate,ga")
    p.add_argument("--seconds", type=float, default=60.0, help="simulated seconds of the lockstep trial")
    p.add_argument("--generations", type=int, default=3)
    args = p.parse_args()
    before = fastdds_shm_files()
    out = {"benchmark": "ros", "cpus": os.cpu_count()}
    domain = 150 + os.getpid() % 50
    try:
        for what in args.what.split(","):
            if what == "lockstep":
                out["lockstep"] = [lockstep(n, args.seconds, domain + i)
                                   for i, n in enumerate((1, 2, 20))]
            elif what == "evaluate":
                out["evaluate"] = evaluate_overhead(domain + 5)
            elif what == "startup":
                out["startup"] = [startup(n, domain + 10 + 3 * i) for i, n in enumerate((2, 20))]
            elif what == "ga":
                out["ga"] = ga(2, args.generations, domain + 6)
    finally:
        clean_fastdds_shm(before)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
