"""kilobot-swarm: evaluate a search strategy, measure a network's chaos, make random networks.

Bad input gets one line on stderr naming the key, the value and what is allowed, and exit code 2;
nothing is written before the input has been checked.
"""
from __future__ import annotations

import argparse
import json
import re
import sqlite3
import sys
import time
from pathlib import Path

from kilobot_sim._version import VERSION
from kilobot_sim.config import (DEFAULT_PROFILE, SEED_MAX, ConfigError, check_int, check_number,
                                did_you_mean, parse_overrides, profile_note)

PROG = "kilobot-swarm"


class _Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's default in its help; no '(default: None)' for options without one."""

    def _get_help_string(self, action):
        if action.default in (None, False, ""):
            return action.help
        return super()._get_help_string(action)


def suggest(message: str, parser: argparse.ArgumentParser) -> str:
    """argparse's message, plus 'did you mean ...?' for a mistyped choice or option."""
    choice = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
    if choice:
        options = re.findall(r"'([^']*)'", choice.group(2))
        return message + did_you_mean(choice.group(1), options)
    unknown = re.search(r"unrecognized arguments: (\S+)", message)
    if unknown:
        return message + did_you_mean(unknown.group(1).split("=")[0], _flags(parser))
    return message


def _flags(parser) -> set[str]:
    """Every option string of a parser and of its subcommands."""
    out = set()
    for action in parser._actions:
        out.update(action.option_strings)
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                out |= _flags(sub)
    return out


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Formatter)
        kwargs.setdefault("allow_abbrev", False)  # `--trial 2` is not `--trials 2`
        super().__init__(*args, **kwargs)

    def error(self, message):  # one line, exit 2
        sys.stderr.write(f"{self.prog}: error: {suggest(message, self)}\n")
        raise SystemExit(2)


def _int(text):
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def _float(text):
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def add_strategy_options(p) -> None:
    """The strategy and the seed of a run (`evaluate`, `trajectories`): the controller and its
    parameters, then the experiment seed and evaluation index."""
    p.add_argument("--controller", choices=("lmcrw", "bn", "rbn"), default="lmcrw",
                   help="the strategy: LMCRW, a Boolean network from --network, or a random "
                        "network (RBN) of --nodes nodes")
    p.add_argument("--rho", type=_float, default=0.75, help="LMCRW turn concentration, 0 <= rho < 1")
    p.add_argument("--alpha", type=_float, default=1.8, help="LMCRW stability index, 0 < alpha <= 2")
    p.add_argument("--network", help="Boolean network JSON file (controller bn)")
    p.add_argument("--nodes", type=_int, default=20, help="RBN size N (controller rbn)")
    p.add_argument("--network-seed", type=_int, help="RBN generator seed (default: --seed)")
    p.add_argument("--fold", choices=("pairwise", "left"),
                   help="gate reduction of the network (default: a file's own, else the "
                        "authors' pairwise)")
    p.add_argument("--seed", type=_int, default=1, help="experiment seed")
    p.add_argument("--evaluation", type=_int, default=0, help="evaluation index within the seed")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Minimalist exploration strategies for Kilobot swarms.")
    p.add_argument("--version", action="version", version=f"%(prog)s {VERSION}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser,
                           help="what to do (each has its own --help)")

    ev = sub.add_parser("evaluate", help="run S trials of a strategy and fit its first passage times")
    add_strategy_options(ev)
    ev.add_argument("--trials", type=_int, default=100, help="trials S")
    ev.add_argument("--profile", default=DEFAULT_PROFILE,
                    help="argos (the setup behind the paper's numbers), paper (the paper text's "
                         "model) or a YAML file")
    ev.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a profile key, e.g. --set trial_length_s=600")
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

    ch = sub.add_parser("chaos", help="sensitivity to perturbations (Delta) and mean straight duration")
    ch.add_argument("--network", help="Boolean network JSON file")
    ch.add_argument("--nodes", type=_int, help="make an RBN of N nodes instead")
    ch.add_argument("--network-seed", type=_int, default=0, help="RBN generator seed")
    ch.add_argument("--fold", choices=("pairwise", "left"),
                    help="gate reduction (default: a file's own, else pairwise)")
    ch.add_argument("--samples", type=_int, default=100, help="random initial states")
    ch.add_argument("--steps", type=_int, default=10_000, help="steps per run")
    ch.add_argument("--seed", type=_int, default=0, help="seed of the initial states and flips")

    nw = sub.add_parser("network", help="write a Boolean network file: a random one, or one "
                                        "imported from the authors' parameters_rbn.txt format")
    src = nw.add_mutually_exclusive_group(required=True)
    src.add_argument("--nodes", type=_int, help="make an RBN of N nodes")
    src.add_argument("--import", dest="import_authors", metavar="TXT",
                     help="read the authors' format (N, C rows, G rows, initial-state rows); "
                          "its initial states become the robots' fixed states")
    src.add_argument("--network", help="read a network JSON file")
    nw.add_argument("--network-seed", type=_int, default=0, help="RBN generator seed")
    nw.add_argument("--robots", type=_int, default=20,
                    help="--import: the file must hold at least this many initial-state lines")
    nw.add_argument("--fold", choices=("pairwise", "left"),
                    help="gate reduction of the network (default: a file's own, else the "
                         "authors' pairwise)")
    nw.add_argument("--fixed-states", type=_int, metavar="ROBOTS",
                    help="also draw fixed initial states for this many robots (--states-seed)")
    nw.add_argument("--states-seed", type=_int, default=0, help="seed of --fixed-states")
    nw.add_argument("--out", help="network JSON file to write")
    nw.add_argument("--export-authors", metavar="TXT",
                    help="write the authors' format (initial-state lines need fixed states)")

    _add_trajectories_parser(sub, _int, add_strategy_options)
    from kilobot_sim.nodes.launcher import add_launch_parser

    add_launch_parser(sub, _Parser)
    from kilobot_sim.studies.cli import add_study_parser

    add_study_parser(sub)
    return p


def make_spec(args):
    from kilobot_controllers.specs import network_file_spec, spec_from_dict

    if args.controller == "bn":
        if not args.network:
            raise ConfigError("network", None, "a network JSON file (--network FILE) for controller bn")
        return network_file_spec(args.network, args.fold)
    seed = args.seed if args.network_seed is None else args.network_seed
    return spec_from_dict({"name": args.controller, "rho": args.rho, "alpha": args.alpha,
                           "nodes": args.nodes, "network_seed": seed,
                           "fold": args.fold or "pairwise"})


def cmd_evaluate(args) -> int:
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


def _load_or_make_network(args):
    from kilobot_controllers.boolean_network import BooleanNetwork

    if args.network:
        return BooleanNetwork.load(args.network, None if args.fold is None else args.fold == "left")
    if args.nodes is None:
        raise ConfigError("network", None, "a network JSON file (--network) or a size (--nodes)")
    check_int("network-seed", args.network_seed, 0, SEED_MAX)
    return BooleanNetwork.random(args.nodes, args.network_seed, args.fold == "left")


def cmd_chaos(args) -> int:
    from kilobot_controllers.boolean_network import chaos_measure

    net = _load_or_make_network(args)
    check_int("samples", args.samples, 1, 100_000)
    check_int("steps", args.steps, 1, 10_000_000)
    check_int("seed", args.seed, 0, SEED_MAX)
    m = chaos_measure(net, seed=args.seed, samples=args.samples, steps=args.steps)
    regime = "chaotic or edge of chaos" if m.delta > 0 else "ordered"
    print(json.dumps({"nodes": net.n_nodes, "delta": m.delta, "hamming": m.hamming,
                      "mean_straight_kilo_ticks": m.mean_straight_kilo_ticks,
                      "samples": m.samples, "steps": m.steps, "regime": regime}))
    return 0


def cmd_network(args) -> int:
    import numpy as np

    from kilobot_controllers.boolean_network import BooleanNetwork
    from kilobot_sim.runs import atomic_write_text, check_creatable

    left = None if args.fold is None else args.fold == "left"
    if args.import_authors:
        path = Path(args.import_authors)
        if not path.is_file():
            raise ConfigError("import", str(path), "an existing parameters_rbn.txt file")
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            raise ConfigError("import", str(path), "a text file of digits") from None
        check_int("robots", args.robots, 1, 200)
        net = BooleanNetwork.from_authors_text(text, source=path.name, min_robots=args.robots,
                                               left_fold=bool(left))
        what = f"the authors' network {path.name} ({net.initial_states.shape[0]} initial states)"
    elif args.network:
        net = BooleanNetwork.load(args.network, left)
        what = f"the network {args.network}"
    else:
        check_int("network-seed", args.network_seed, 0, SEED_MAX)
        net = BooleanNetwork.random(args.nodes, args.network_seed, bool(left))
        what = f"an RBN of {net.n_nodes} nodes (seed {args.network_seed})"
    if args.fixed_states is not None:
        check_int("fixed-states", args.fixed_states, 1, 200)
        check_int("states-seed", args.states_seed, 0, SEED_MAX)
        rng = np.random.default_rng(args.states_seed)
        net = net.replace(initial_states=rng.integers(0, 2, (args.fixed_states, net.n_nodes)))
    if not args.out and not args.export_authors:
        raise ConfigError("out", None, "--out FILE.json and/or --export-authors FILE.txt")
    for key, target in (("out", args.out), ("export-authors", args.export_authors)):
        if target:
            check_creatable(key, Path(target), folder=False)
    if args.export_authors and net.initial_states is None:
        raise ConfigError("export-authors", args.export_authors,
                          "a network with fixed initial states (the format ends with them): "
                          "import one, or add --fixed-states ROBOTS")
    from kilobot_sim.runs import removed_if_failed

    if args.out:
        with removed_if_failed(Path(args.out).parent):
            atomic_write_text(Path(args.out), json.dumps(net.to_dict(), indent=1) + "\n")
        print(f"wrote {what} to {args.out}")
    if args.export_authors:
        with removed_if_failed(Path(args.export_authors).parent):
            atomic_write_text(Path(args.export_authors), net.to_authors_text())
        print(f"wrote {what} in the authors' format to {args.export_authors}")
    return 0


def cmd_launch(args) -> int:
    from kilobot_sim.nodes.launcher import run_evolve, run_swarm, run_workers

    return {"swarm": run_swarm, "evolve": run_evolve, "workers": run_workers}[args.group](args)


def cmd_study(args) -> int:
    from kilobot_sim.studies.cli import run_study

    return run_study(args)


# ---- trajectories: the command (kilobot_sim.trajectories records and draws) ------------------
def _add_trajectories_parser(sub, int_type, add_strategy_options):
    from kilobot_sim.config import DEFAULT_PROFILE
    from kilobot_sim.trajectories import ANIMATION_DPI, ANIMATION_FRAMES, ANIMATION_SIZE_IN

    tr = sub.add_parser("trajectories", help="draw one trial's paths, a coverage heatmap over "
                                             "many trials, or an animation")
    add_strategy_options(tr)
    tr.add_argument("--trial", type=int_type, default=0, help="the trial to draw")
    tr.add_argument("--every", type=int_type, default=10, help="record poses every k steps")
    tr.add_argument("--coverage-trials", type=int_type, default=0,
                    help="also draw a coverage heatmap over this many trials (0..M-1)")
    tr.add_argument("--animate", action="store_true", help="also write an animated GIF")
    tr.add_argument("--frames", type=int_type, default=ANIMATION_FRAMES,
                    help="--animate: frames of the GIF (2 to 2000)")
    tr.add_argument("--size", type=float, default=ANIMATION_SIZE_IN,
                    help="--animate: the GIF's width and height in inches, at "
                         f"{ANIMATION_DPI} pixels per inch (1 to 20)")
    tr.add_argument("--no-progress", action="store_true", help="no progress bars")
    tr.add_argument("--profile", default=DEFAULT_PROFILE,
                    help="argos (the setup behind the paper's numbers), paper or a YAML file")
    tr.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a profile key, e.g. --set trial_length_s=600")
    tr.add_argument("--out", default="runs/trajectories", help="folder for the figures")


def _run_trajectories(args) -> int:
    from kilobot_sim.config import load_profile, parse_overrides
    from kilobot_sim.trajectories import animate, coverage, draw_trial, record

    cfg = load_profile(args.profile, **parse_overrides(args.set))
    spec = make_spec(args)
    check_int("seed", args.seed, 0, SEED_MAX)
    check_int("evaluation", args.evaluation, 0, SEED_MAX)
    check_int("trial", args.trial, 0, SEED_MAX)
    check_int("every", args.every, 1, cfg.n_steps)
    check_int("coverage-trials", args.coverage_trials, 0, 10_000)
    check_int("frames", args.frames, 2, 2000)
    check_number("size", args.size, 1, 20, allowed="a width in inches from 1 to 20")
    from tqdm import tqdm

    from kilobot_sim.config import profile_note

    if profile_note(cfg.profile) and args.profile == cfg.profile:
        print(profile_note(cfg.profile), file=sys.stderr)
    out = Path(args.out)
    name = spec.name if args.controller != "rbn" else f"rbn{args.nodes}"
    label = (f"LMCRW(ρ={args.rho:g}, α={args.alpha:g})" if args.controller == "lmcrw"
             else f"{args.controller.upper()} N={spec.n_nodes}")
    with tqdm(total=cfg.n_steps, unit="step", desc=f"trial {args.trial}", file=sys.stderr,
              disable=True if args.no_progress else None) as bar:
        traj = record(cfg, spec, args.seed, args.trial, args.evaluation, args.every,
                      progress=bar.update)
    where = f"seed {args.seed}, evaluation {args.evaluation}"
    written = draw_trial(cfg, traj, f"{label}: trial {args.trial}\n({where}), {cfg.profile} "
                                    f"profile, {cfg.trial_length_s:g} s", out / f"{name}_trial{args.trial}")
    if args.coverage_trials:
        trajs = [record(cfg, spec, args.seed, t, args.evaluation, args.every)
                 for t in tqdm(range(args.coverage_trials), unit="trial", desc="coverage",
                               file=sys.stderr, disable=True if args.no_progress else None)]
        written += coverage(cfg, trajs, f"{label}: coverage over trials 0–{args.coverage_trials - 1}"
                                        f"\n({where}), {cfg.trial_length_s:g} s each, poses "
                                        f"every {args.every} steps",
                            out / f"{name}_coverage")
    if args.animate:
        written.append(animate(cfg, traj, f"{label}: trial {args.trial}",
                               out / f"{name}_trial{args.trial}", max_frames=args.frames,
                               size_in=args.size, progress=not args.no_progress))
    for p in written:
        print(p)
    return 0


def cmd_trajectories(args) -> int:
    from kilobot_sim.runs import check_creatable, named, removed_if_failed

    check_creatable("out", Path(args.out))  # before a trial is run
    try:
        with removed_if_failed(Path(args.out)):
            return _run_trajectories(args)
    except OSError as exc:
        raise named(exc, args.out) from None


COMMANDS = {"evaluate": cmd_evaluate, "chaos": cmd_chaos, "network": cmd_network,
            "launch": cmd_launch, "study": cmd_study, "trajectories": cmd_trajectories}


def given_options(parser, argv: list[str]) -> dict[str, str]:
    """{dest: the option as typed} of every option on the command line (a subcommand's too)."""
    actions = {}

    def collect(p):
        for a in p._actions:
            for s in a.option_strings:
                actions[s] = a
            if isinstance(a, argparse._SubParsersAction):
                for sub in a.choices.values():
                    collect(sub)

    collect(parser)
    out = {}
    for token in argv:
        if token == "--":
            break
        flag = token.split("=", 1)[0]
        if flag in actions:
            out[actions[flag].dest] = flag
    return out


#: options that do nothing unless another option has a value: {dest: (what it needs, test)}
_NEEDS = {
    "evaluate": {
        "rho": ("--controller lmcrw", lambda a: a.controller == "lmcrw"),
        "alpha": ("--controller lmcrw", lambda a: a.controller == "lmcrw"),
        "network": ("--controller bn", lambda a: a.controller == "bn"),
        "nodes": ("--controller rbn", lambda a: a.controller == "rbn"),
        "network_seed": ("--controller rbn", lambda a: a.controller == "rbn"),
        "fold": ("--controller bn or rbn", lambda a: a.controller != "lmcrw"),
    },
    "chaos": {"network_seed": ("--nodes", lambda a: a.nodes is not None)},
    "network": {
        "network_seed": ("--nodes", lambda a: a.nodes is not None),
        "robots": ("--import", lambda a: a.import_authors is not None),
        "states_seed": ("--fixed-states", lambda a: a.fixed_states is not None),
    },
    "study": {
        "format": ("study export", lambda a: a.study == "export"),
        "out": ("study export", lambda a: a.study == "export"),
        "workers": ("a study that runs units", lambda a: a.study not in (
            "report", "export", "status", "merge", "repair")),
        "baseline": ("a study that runs or reports units", lambda a: a.study not in (
            "merge", "repair")),
    },
}
_NEEDS["trajectories"] = {**_NEEDS["evaluate"],
                          "frames": ("--animate", lambda a: a.animate),
                          "size": ("--animate", lambda a: a.animate)}


def _swarm_with(controller: str):
    return lambda a: a.group != "swarm" or a.controller == controller


_NEEDS["launch"] = {
    "rho": ("--controller lmcrw", _swarm_with("lmcrw")),
    "alpha": ("--controller lmcrw", _swarm_with("lmcrw")),
    "network": ("--controller bn", _swarm_with("bn")),
    "nodes": ("--controller rbn", _swarm_with("rbn")),
    "network_seed": ("--controller rbn", _swarm_with("rbn")),
}


def check_given(parser, args, argv: list[str]) -> None:
    """Refuse (ConfigError) an empty value and an option that does nothing here."""
    given = given_options(parser, argv)
    for dest, flag in given.items():
        value = getattr(args, dest, None)
        values = value if isinstance(value, list) else [value]
        if any(isinstance(v, str) and not v.strip() for v in values):
            raise ConfigError(flag.lstrip("-"), "''", "a non-empty value")
    for dest, (needs, applies) in _NEEDS.get(args.command, {}).items():
        if dest in given and not applies(args):
            raise ConfigError(given[dest].lstrip("-"), getattr(args, dest),
                              f"only with {needs} (it does nothing here)")


def main(argv=None) -> int:
    from kilobot_sim import end_quiet_start_up

    end_quiet_start_up()
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check_given(parser, args, argv)
        return COMMANDS[args.command](args)
    except ConfigError as exc:
        sys.stderr.write(f"{PROG}: error: {exc}\n")
        return 2
    except RuntimeError as exc:  # a run that failed (e.g. every ROS worker gone): one line
        sys.stderr.write(f"{PROG}: error: {str(exc).splitlines()[0] if str(exc) else exc!r}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write(f"{PROG}: interrupted; finished chunks are kept, run again to resume\n")
        return 130
    except OSError as exc:  # a full disk, a read-only folder, a file where a folder should be
        sys.stderr.write(f"{PROG}: error: {os_error_line(exc)}\n")
        return 2
    except sqlite3.Error as exc:  # the results store (e.g. a disk that filled during a study)
        sys.stderr.write(f"{PROG}: error: the results store: {str(exc).splitlines()[0]}\n")
        return 2


def os_error_line(exc: OSError) -> str:
    """'PATH: the reason' of a file-system error, in one line."""
    where = exc.filename if exc.filename is not None else ""
    if exc.filename2 is not None:
        where = f"{where} -> {exc.filename2}"
    reason = exc.strerror or (str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    return f"{where}: {reason}" if where else reason


if __name__ == "__main__":
    sys.exit(main())
