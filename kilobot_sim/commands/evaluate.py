"""`kilobot-swarm evaluate`: S trials of one strategy, its fits, a resumable run folder."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from kilobot_sim.commands.options import (STRATEGY_NEEDS, _int, add_strategy_options,
                                          add_world_options, make_spec)
from kilobot_sim.config import SEED_MAX, ConfigError, check_int, parse_overrides, profile_note

NEEDS = STRATEGY_NEEDS


def add_parser(sub):
    ev = sub.add_parser("evaluate", help="run S trials of a strategy and fit its first passage times")
    add_strategy_options(ev)
    ev.add_argument("--trials", type=_int, default=100, help="trials S")
    add_world_options(ev, "argos (the setup behind the paper's numbers), paper (the paper text's "
                          "model) or a YAML file")
    ev.add_argument("--compat", choices=("original-code",),
                    help="run the authors' original behaviour on purpose (never the default): "
                         "their BN controller's left-turn abs() defect (docs/model.md)")
    ev.add_argument("--threads", type=_int, help="worker threads (default: all cores)")
    ev.add_argument("--out", help="run folder (default: runs/<controller>-<profile>-seed<seed>)")
    ev.add_argument("--json", action="store_true",
                    help="print only the results, as one JSON object, on stdout")
    ev.add_argument("--plot", metavar="PATH",
                    help="write the survival panel (Kaplan-Meier CDF with its 95%% band and the "
                         "Weibull fits) to PATH (.png, .svg or .pdf)")
    ev.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    import numba
    import numpy as np

    from kilobot_sim.config import load_profile
    from kilobot_sim.engine import MAX_TRIALS, TrialRecords, simulate, warm_up
    from kilobot_sim.runs import CHUNK_TRIALS, RunFolder, code_version, config_yaml
    from kilobot_sim.survival import bootstrap_t_f, fit_records

    # ---- check everything before writing anything
    overrides = parse_overrides(args.set)
    if args.compat:
        overrides["compat"] = args.compat
    cfg = load_profile(args.profile, **overrides)
    spec = make_spec(args)
    if spec.initial_states is not None and spec.initial_states.shape[0] != cfg.robots:
        raise ConfigError("network", args.network, f"fixed initial states for {cfg.robots} robots "
                          f"(the file has {spec.initial_states.shape[0]})")
    check_int("trials", args.trials, 1, MAX_TRIALS)
    check_int("seed", args.seed, 0, SEED_MAX)
    check_int("evaluation", args.evaluation, 0, SEED_MAX)
    if args.threads is not None:
        check_int("threads", args.threads, 1, numba.config.NUMBA_NUM_THREADS)
        numba.set_num_threads(args.threads)
    profile_name = Path(args.profile).stem if args.profile.endswith((".yaml", ".yml")) else args.profile
    out = Path(args.out or f"runs/{spec.name if args.controller != 'rbn' else 'rbn'}-{profile_name}-seed{args.seed}")
    manifest = {"config": cfg.to_dict(), "controller": spec.describe(), "seed": args.seed,
                "evaluation": args.evaluation, "trials": args.trials,
                "chunk_trials": CHUNK_TRIALS, "code_version": code_version()}
    folder = RunFolder(out, manifest)
    folder.check()
    if args.plot:
        from kilobot_sim.runs import check_creatable

        if not args.plot.endswith((".png", ".svg", ".pdf")):
            raise ConfigError("plot", args.plot, "a .png, .svg or .pdf file path")
        check_creatable("plot", Path(args.plot), folder=False)
    # finished chunks: a damaged one is run again, one of another run refuses the command here
    starts = list(range(0, args.trials, CHUNK_TRIALS))
    finished = {start: folder.load_chunk(start, np.arange(start, min(start + CHUNK_TRIALS,
                                                                     args.trials)), cfg.robots)
                for start in starts}

    if profile_note(cfg.profile) and args.profile == cfg.profile:
        print(profile_note(cfg.profile), file=sys.stderr)

    # ---- run, chunk by chunk, keeping each finished chunk
    from kilobot_sim.runs import removed_if_failed

    with removed_if_failed(out):  # a disk too full for the manifest leaves no folder
        folder.start()
    t0 = time.perf_counter()
    compile_s = warm_up(cfg, spec)
    parts = []
    from tqdm import tqdm

    with tqdm(total=args.trials, unit="trial", desc="evaluate", disable=True if args.no_progress else None,
              file=sys.stderr) as bar:
        for start in starts:
            stop = min(start + CHUNK_TRIALS, args.trials)
            done = finished[start]
            if done is None:
                rec = simulate(cfg, spec, args.seed, np.arange(start, stop), args.evaluation)
                folder.save_chunk(start, rec)
            else:
                f = cfg.kilo_ticks_per_step
                rec = TrialRecords(done["trials"], done["first_passage_steps"], done["final_poses"],
                                   done["targets"], cfg.step_s, cfg.n_steps,
                                   (f.numerator, f.denominator))
            parts.append(rec)
            bar.update(stop - start)
    records = TrialRecords.concatenate(parts)
    sim_s = time.perf_counter() - t0 - compile_s

    one_short = cfg.compat == "original-code"  # the authors' Kaplan-Meier, on purpose
    fit = fit_records(records, "s", at_risk_one_short=one_short)
    results = {"command": "evaluate", **manifest, "key": folder.manifest["key"],
               "fit_s": fit.summary(), "wall_s": {"compile_or_cache_load": compile_s,
                                                 "simulate": sim_s}}
    paper_unit = cfg.profile == "argos" or cfg.kilo_ticks_per_s != 32
    # what is printed: the paper's unit ("s"), which under a 32-ticks/s profile is simulated time
    shown = fit_records(records, "paper_s", at_risk_one_short=one_short) if paper_unit else fit
    times = (records.first_passage_kilo_ticks() / 32.0 if paper_unit
             else records.first_passage_s())
    interval = bootstrap_t_f(times, records.found, shown.horizon_, at_risk_one_short=one_short)
    if paper_unit:
        results["fit_paper_s"] = shown.summary()
    results["fit_paper_s" if paper_unit else "fit_s"]["t_f_ci95"] = interval.summary()
    folder.write_results(records, results, config_yaml(cfg.to_dict()), paper_unit)
    title = f"{strategy_label(spec)}, profile {cfg.profile}, {args.trials} trials"
    if args.plot:
        from kilobot_sim.survival_plot import plot_fit

        plot_fit(shown, title, Path(args.plot))
    if args.json:
        print(json.dumps(_json_safe({**results, "records": str(out / "records.csv"),
                                     "results": str(out / "results.json"), "plot": args.plot})))
        return 0
    for text in evaluate_lines(strategy_label(spec), cfg, args.trials, shown, interval):
        print(text)
    print(f"records: {out / 'records.csv'}  results: {out / 'results.json'}"
          + (f"  plot: {args.plot}" if args.plot else ""))
    return 0


def _json_safe(data):
    """JSON without NaN or Infinity (which are not JSON): those become null."""
    import math

    if isinstance(data, dict):
        return {k: _json_safe(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_json_safe(v) for v in data]
    if isinstance(data, float) and not math.isfinite(data):
        return None
    return data


def strategy_label(spec) -> str:
    """'lmcrw(0.75,1.8)' or 'bn(N=20)': the strategy as the studies name it."""
    if spec.name == "lmcrw":
        return f"lmcrw({spec.rho:g},{spec.alpha:g})"
    return f"{spec.name}(N={spec.n_nodes})"


#: what "s" means in every printed t_f
UNIT_NOTE = "s = the paper's unit, Kilobot ticks / 32"


def evaluate_lines(name: str, cfg, trials: int, fit, interval) -> list[str]:
    """evaluate's printed summary: every line with a t_f or a fraction names the profile, and
    every t_f its unit."""
    s = fit.summary()
    profile = f"(profile {cfg.profile})"
    flag = " [extrapolated: under half found or lambda beyond T]" if s["extrapolated"] else ""
    ci = (f", 95% interval [{interval.low:.0f}, {interval.high:.0f}] (bootstrap over "
          f"{interval.trials} trials)" if interval.method != "none" else "")
    return [
        f"{name}: {trials} trials x {cfg.robots} robots, {100 * s['fraction_found']:.1f}% found "
        f"the target within {s['horizon']:.0f} s (profile {cfg.profile}; {UNIT_NOTE})",
        f"t_f = {s['t_f']:.0f} s{ci}{flag} {profile}",
        f"Weibull lambda = {s['lambda']:.0f} s, k = {s['k']:.3f} (least squares on the "
        f"Kaplan-Meier CDF, the paper's method); censored-MLE t_f = {s['mle_t_f']:.0f} s; the "
        f"authors' capped fit t_f = {s['capped_t_f']:.0f} s {profile}",
    ]

