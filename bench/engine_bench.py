"""Batch-engine benchmark: a paper-scale evaluation (S = 100 trials x 20 robots x 3000 s).

Prints one JSON object. Each phase runs in its own process so that compile time, cache-load
time, simulation time and peak memory are measured apart:
  compile_s        first run with an empty numba cache (a fresh install)
  cache_load_s     first run in a new process once the cache is warm
  simulate_s       best of --repeats evaluations, compile and cache load excluded
  robot_steps_per_s  trials x robots x steps per trial / simulate_s
  peak_rss_mb      the evaluating process's peak resident memory
Usage: python bench/engine_bench.py [--profile paper] [--trials 100] [--repeats 3] [--threads N]
       [--no-early-end]
"""
import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile

CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
import numba
from kilobot_controllers.specs import LMCRWSpec, rbn_spec
from kilobot_sim.config import load_profile
from kilobot_sim.engine import simulate, warm_up
args = json.loads(sys.argv[1])
if args["threads"]:
    numba.set_num_threads(args["threads"])
cfg = load_profile(args["profile"])
spec = LMCRWSpec(0.75, 1.8) if args["controller"] == "lmcrw" else rbn_spec(20, 3)
imported = time.perf_counter() - t0
load = warm_up(cfg, spec)
times = []
found = None
for rep in range(args["repeats"]):
    t = time.perf_counter()
    rec = simulate(cfg, spec, 1, args["trials"], early_end=not args["no_early_end"])
    times.append(time.perf_counter() - t)
    found = float(rec.found.mean())
print(json.dumps({"import_s": imported, "first_call_s": load, "simulate_s": times,
                  "found": found, "threads": numba.get_num_threads(),
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "robots": cfg.robots, "steps": cfg.n_steps,
                  "kilo_ticks_per_step": float(cfg.kilo_ticks_per_step)}))
"""


def child(args, env, repeats):
    payload = json.dumps({**vars(args), "repeats": repeats})
    out = subprocess.run([sys.executable, "-c", CHILD, payload], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--profile", default="paper")
    p.add_argument("--controller", choices=("lmcrw", "rbn"), default="lmcrw")
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--no-early-end", action="store_true",
                   help="run every trial to its end (as before the early end)")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cold = child(args, env, 0)
        warm = child(args, env, args.repeats)
    best = min(warm["simulate_s"])
    robot_ticks = args.trials * warm["robots"] * warm["steps"] * warm["kilo_ticks_per_step"]
    print(json.dumps({
        "benchmark": "engine", "profile": args.profile, "controller": args.controller,
        "early_end": not args.no_early_end,
        "trials": args.trials, "robots": warm["robots"], "steps_per_trial": warm["steps"],
        "robot_ticks": robot_ticks, "threads": warm["threads"],
        "compile_s": round(cold["first_call_s"], 2),
        "cache_load_s": round(warm["first_call_s"], 3),
        "simulate_s": [round(t, 3) for t in warm["simulate_s"]],
        "simulate_best_s": round(best, 3),
        "robot_ticks_per_s": round(robot_ticks / best),
        # robot-steps of the full trials (a trial that ends early, every robot having found the
        # target, counts its whole length: the work a run without the early end would do)
        "robot_steps_per_s": round(args.trials * warm["robots"] * warm["steps"] / best),
        "peak_rss_mb": round(warm["peak_rss_mb"], 1),
        "fraction_found": warm["found"],
        "machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                    "python": platform.python_version()},
    }, indent=1))


if __name__ == "__main__":
    main()
