"""Study benchmark: wall time of each study at `quick` scale, and the projected wall time at
`paper` scale (per unit of trials measured here, scaled by the paper's unit counts), for one
process and per added worker. Prints JSON.
Usage: python bench/study_bench.py [--profile argos] [--results DIR]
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

from kilobot_sim.studies.runner import SCALES, Local, StudyRunner  # noqa: E402


def trials_of(scale, study):
    s = scale
    return {
        "lmcrw-sweep": len(s.rho) * len(s.alpha) * s.evaluations * s.trials,
        "rbn": len(s.sizes) * s.networks * s.evaluations * s.trials + s.evaluations * s.trials,
        "evolve": len(s.sizes) * s.ga_runs * (s.generations * s.population * s.ga_trials
                                              + s.evaluations * s.post_trials),
    }[study]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--profile", default="argos")
    p.add_argument("--results", default=None)
    args = p.parse_args()
    results = Path(args.results or tempfile.mkdtemp(prefix="kilobot-study-bench-"))
    if not args.results:  # a scratch store of our own
        atexit.register(shutil.rmtree, results, ignore_errors=True)
    quick = SCALES["quick"]
    runner = StudyRunner(results, quick, "quick", args.profile, 1, Local(), progress=False)
    out = {"benchmark": "studies", "profile": args.profile, "cpus": os.cpu_count(), "quick": {}}
    for study, step in (("lmcrw-sweep", "lmcrw_sweep"), ("rbn", "rbn"), ("evolve", "evolve"),
                        ("behaviour", "behaviour")):
        t0 = time.perf_counter()
        getattr(runner, step)()
        out["quick"][study] = {"wall_s": round(time.perf_counter() - t0, 1)}
        if study != "behaviour":
            n = trials_of(quick, study)
            out["quick"][study]["trials"] = n
            out["quick"][study]["s_per_trial"] = (time.perf_counter() - t0) / n

    paper = SCALES["paper"]
    out["paper_projection_s"] = {
        study: round(trials_of(paper, study) * out["quick"][study]["s_per_trial"])
        for study in ("lmcrw-sweep", "rbn", "evolve")}
    total = sum(out["paper_projection_s"].values())
    out["paper_projection_total_h"] = round(total / 3600, 1)
    out["paper_projection_h_per_workers"] = {
        str(w): round(total / 3600 / w, 1) for w in (1, 2, 4, 8)}
    out["note"] = ("one worker is this 2-core machine; each added machine-sized worker divides "
                   "the time (units are independent)")
    out["paper_argos_cost_h"] = round(sum(trials_of(paper, s) for s in ("lmcrw-sweep", "rbn", "evolve"))
                                      * 6 / 3600, 1)
    out["paper_argos_note"] = "the paper's cost at about 6 s per 3000 s, 20-robot ARGoS trial"

    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
