"""GA-generation benchmark: one paper-scale generation (P = 40 genomes x S_e = 8 trials, N = 20,
20 robots, 3000 s) through the local study backend, as `study evolve` runs it.

Prints one JSON object: the wall time of each generation (ask, evaluate, fit, tell), the engine
time the units reported for it, and their ratio. The first generation after the warm-up is
generation 0 of a fresh run; --generations runs more of the same run.
Usage: python bench/ga_bench.py [--profile argos] [--generations 2] [--threads N] [--one-by-one]
"""
import argparse
import atexit
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--profile", default="argos")
    p.add_argument("--generations", type=int, default=2)
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--one-by-one", action="store_true",
                   help="one kernel call per genome (as before the multi-strategy batches)")
    args = p.parse_args()
    import numba

    if args.threads:
        numba.set_num_threads(args.threads)
    from kilobot_controllers.specs import rbn_spec
    from kilobot_sim.engine import warm_up
    from kilobot_sim.evolution import Evolution, EvolutionSettings
    from kilobot_sim.studies.runner import Local, StudyRunner, make_scale, network_seed

    scale = make_scale("paper", {"sizes": [20], "ga_runs": 1})
    results = Path(tempfile.mkdtemp(prefix="kilobot-ga-bench-"))
    atexit.register(shutil.rmtree, results, ignore_errors=True)  # the store is scratch
    backend = Local()
    if args.one_by_one:
        backend.pairs_per_call = 1
    runner = StudyRunner(results, scale, "paper", args.profile, 1, backend, progress=False)
    warm = warm_up(runner.cfg, rbn_spec(20, 3))
    settings = EvolutionSettings(nodes=20, population=scale.population,
                                 trials_per_individual=scale.ga_trials,
                                 seed=network_seed(1, 20, 10_000), robots=runner.cfg.robots)
    ev = Evolution(settings)
    gens = []
    for _ in range(args.generations):
        t0, c0 = time.perf_counter(), time.process_time()
        out = runner.evolve_generation(ev)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        gens.append({"wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
                     "engine_s": round(out["engine_s"], 3),
                     "overhead_fraction": round(wall / out["engine_s"] - 1, 3)
                     if out["engine_s"] else None,
                     "best_t_f": ev.history[-1]["best_t_f"]})
    print(json.dumps({
        "benchmark": "ga_generation", "profile": args.profile, "one_by_one": args.one_by_one, "population": scale.population,
        "trials_per_genome": scale.ga_trials, "nodes": 20, "robots": runner.cfg.robots,
        "steps_per_trial": runner.cfg.n_steps, "threads": numba.get_num_threads(),
        "warm_up_s": round(warm, 2), "generations": gens,
        "best_wall_s": min(g["wall_s"] for g in gens),
        "machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                    "python": platform.python_version()},
    }, indent=1))


if __name__ == "__main__":
    main()
