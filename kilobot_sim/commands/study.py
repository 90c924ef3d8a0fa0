"""`kilobot-swarm study <kind>`: run the paper's studies, resumably, locally or on ROS workers.

Each kind is a subcommand that lists only the options it uses, so argparse refuses the others
(`study report --workers 2`, `study rbn --into x`) with its one-line usage error."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from kilobot_sim.commands.options import _Parser
from kilobot_sim.config import SEED_MAX, ConfigError, check_int

#: every option of a study kind: {name: (flags, add_argument's keywords)}
OPTIONS = {
    "sources": (("sources",), dict(nargs="+", metavar="FOLDER",
                                   help="the results folders to merge (shards of one study)")),
    "into": (("--into",), dict(required=True, help="the folder to merge them into")),
    "shard": (("--shard",), dict(
        default=None, metavar="I/N",
        help="run only shard I of N (0 <= I < N) of the study's strategies, into its own folder "
             "(default runs/study-<scale>-shard-I-of-N); `study merge` joins them")),
    "scale": (("--scale",), dict(
        default=None, help="quick (the default), paper, tiny, or reference (the default of "
                           "`reproduction`: the docs/reproduction run)")),
    "results": (("--results",), dict(
        default=None, help="results folder (SQLite store inside); default runs/study-<scale>, "
                           "docs/reproduction for `reproduction`")),
    "profile": (("--profile",), dict(
        default=None, help="world profile: argos (the default, the setup behind the paper's "
                           "numbers) or paper; report, export and status read the folder's")),
    "seed": (("--seed",), dict(
        type=int, default=None, help="study seed, 0 to 2^63 - 1 (default 1; report, export and "
                                     "status read the folder's)")),
    "set": (("--set",), dict(
        action="append", default=[], metavar="KEY=VALUE",
        help="override a scale key, e.g. --set evaluations=10 --set sizes=[20,22]")),
    "world": (("--world",), dict(
        action="append", default=[], metavar="KEY=VALUE",
        help="override a profile key, e.g. --world trial_length_s=600")),
    "workers": (("--workers",), dict(
        default="0", help="run units on this many ROS simulator workers started here (0: in this "
                          "process), or `discover`: on every evaluate worker already running on "
                          "the ROS domain (ROS_DOMAIN_ID), on any machine it reaches")),
    "baseline": (("--baseline",), dict(
        default=None, metavar="RHO,ALPHA",
        help="the LMCRW baseline (default the paper's 0.75,1.8)")),
    "format": (("--format",), dict(default="csv", help="csv or parquet")),
    "out": (("--out",), dict(default=None, help="the file to write "
                                                "(default <results>/units.<format>)")),
    "no_progress": (("--no-progress",), dict(action="store_true", help="no progress bar")),
    "verbose": (("--verbose",), dict(
        action="store_true", help="also show the ROS nodes' log lines here (by default they go "
                                  "to the log folder only)")),
}

#: what a folder's kinds share: those that read a folder, those that add units to one
_READ = ("scale", "results", "profile", "seed", "set", "world", "baseline")
_RUN = (*_READ, "workers", "no_progress", "verbose")

#: each kind of study: (its help, its options)
KINDS = {
    "lmcrw-sweep": ("Fig. 2: the LMCRW (rho, alpha) sweep", (*_RUN, "shard")),
    "rbn": ("Fig. 3 and Table I: random networks against the LMCRW baseline", (*_RUN, "shard")),
    "evolve": ("Table II and Fig. 4: evolved Boolean networks", (*_RUN, "shard")),
    "behaviour": ("Delta, D-bar, Figs. 5 and 6: the strategies' behaviour", (*_RUN, "shard")),
    "report": ("report.md and report.html of a results folder", (*_READ, "no_progress")),
    "all": ("every study (lmcrw-sweep, rbn, evolve, behaviour), then the report",
            (*_RUN, "shard")),
    "headline": ("the main job: the baseline, rbn, evolve and behaviour at N = 20, then the "
                 "report", (*_RUN, "shard")),
    "status": ("units done and left, and the time left (at the folder's or another scale)",
               _READ),
    "export": ("one tidy row per unit (csv or parquet)", (*_READ, "format", "out", "no_progress")),
    "reproduction": ("the docs/reproduction run: its studies, report and units.csv", _RUN),
    "merge": ("join the results folders of a study's shards into one", ("sources", "into")),
    "repair": ("rebuild a damaged results store from its intact units", ("results",)),
}
CHOICES = tuple(KINDS)

#: what the shared code reads of an option a kind does not take
_ABSENT = {"shard": None, "workers": "0", "format": "csv", "out": None, "no_progress": False,
           "verbose": False}

NEEDS = {}  # every kind lists only its own options: argparse refuses the rest


def add_parser(sub):
    st = sub.add_parser("study", help="run one of the paper's studies (resumable)")
    kinds = st.add_subparsers(dest="study", required=True, parser_class=_Parser,
                              help="the study (each has its own --help)")
    for kind, (text, names) in KINDS.items():
        p = kinds.add_parser(kind, help=text, description=text)
        for name in names:
            flags, keywords = OPTIONS[name]
            p.add_argument(*flags, **keywords)
        p.set_defaults(**{k: v for k, v in _ABSENT.items() if k not in names})
    return st


#: the studies that read a results folder rather than add to it
READERS = ("report", "export", "status")


def _from_folder(args, stored: dict, results: Path):
    """(scale name, scale, world overrides) of a folder, and args.profile and args.seed set to
    its own. A flag that disagrees with the folder is refused, naming the key; `status` may
    name another scale (it projects that scale's work at the folder's measured rate)."""
    from kilobot_sim.config import parse_overrides
    from kilobot_sim.studies.runner import make_scale

    def refuse(key, given, kept):
        raise ConfigError(key, given, f"{kept} as {results} was made (report, export and status "
                          "read the folder's settings: leave the flag out)")

    def same(a, b) -> bool:
        return json.loads(json.dumps(a)) == json.loads(json.dumps(b))

    if args.profile is not None and args.profile != stored["profile"]:
        refuse("profile", args.profile, stored["profile"])
    if args.seed is not None and args.seed != stored["seed"]:
        refuse("seed", args.seed, stored["seed"])
    args.profile, args.seed = stored["profile"], stored["seed"]
    world = dict(stored.get("overrides") or {})
    for key, value in parse_overrides(args.world, "--world").items():
        if key not in world or not same(world[key], value):
            refuse(f"world {key}", value, world[key] if key in world
                   else "the profile's own value (no override)")
    name = stored["scale"]
    sets = parse_overrides(args.set)
    if args.study == "status" and args.scale is not None and args.scale != name:
        return args.scale, make_scale(args.scale, sets), world  # a projection of another scale
    if args.scale is not None and args.scale != name:
        refuse("scale", args.scale, name)
    values = stored.get("scale_values") or {}
    base = make_scale(name, {})
    folder = {k: v for k, v in values.items()
              if hasattr(base, k) and not same(getattr(base, k), v)}
    for key, value in sets.items():
        kept = values.get(key, getattr(base, key, None))
        if not same(kept, value):
            refuse(f"set {key}", value, kept)
    return name, make_scale(name, folder), world


def _baseline(text):
    if text is None:
        return None
    try:
        rho, alpha = (float(x) for x in text.split(","))
    except ValueError:
        raise ConfigError("baseline", text, "RHO,ALPHA, e.g. 0.75,1.8") from None
    if not (0 <= rho < 1 and 0 < alpha <= 2):
        raise ConfigError("baseline", text, "0 <= rho < 1 and 0 < alpha <= 2")
    return rho, alpha


def run(args) -> int:
    from kilobot_sim.config import parse_overrides
    from kilobot_sim.studies.runner import StudyRunner, default_results, folder_settings, make_scale

    if args.study == "merge":
        return merge(args)
    if args.study == "repair":
        return repair(args)
    from kilobot_sim.studies.runner import parse_shard

    shard = parse_shard(args.shard)
    scale_name = args.scale or ("reference" if args.study == "reproduction" else "quick")
    results_given = Path(args.results) if args.results else None
    stored = (folder_settings(results_given or default_results(scale_name))
              if args.study in READERS else None)
    if stored is not None:
        # report, export and status read what the folder was made with; a flag may repeat it
        scale_name, scale, world = _from_folder(args, stored, results_given or default_results(
            scale_name))
    else:
        from kilobot_sim.config import DEFAULT_PROFILE

        args.profile = args.profile or DEFAULT_PROFILE
        args.seed = 1 if args.seed is None else args.seed
        scale = make_scale(scale_name, parse_overrides(args.set))
        world = parse_overrides(args.world, "--world")
    baseline = _baseline(args.baseline)
    discover = args.workers == "discover"
    try:
        args.workers = 1 if discover else int(args.workers)
    except ValueError:
        raise ConfigError("workers", args.workers, "an integer from 0 to 64, or discover") from None
    check_int("workers", args.workers, 0, 64, "an integer from 0 to 64, or discover")
    check_int("seed", args.seed, 0, SEED_MAX)
    if args.format not in ("csv", "parquet"):
        raise ConfigError("format", args.format, "csv or parquet")
    results = Path(args.results) if args.results else (
        Path("docs/reproduction") if args.study == "reproduction" else default_results(scale_name))
    if shard is not None and not args.results:
        results = results.with_name(f"{results.name}-shard-{shard[0]}-of-{shard[1]}")
    if args.study == "headline":
        import dataclasses

        scale = dataclasses.replace(scale, sizes=(20,))
    if args.study in ("status", "report", "export") and not (results / "results.sqlite").is_file():
        raise ConfigError("results", str(results), "a folder holding a study's results.sqlite "
                          "(run a study there first, or name the folder with --results)")

    def make(backend, progress, readonly=False):
        return StudyRunner(results, scale, scale_name, args.profile, args.seed, backend, progress,
                           world, baseline, readonly=readonly, shard=shard)

    if args.study == "status":
        runner = make(None, False, readonly=True)
        if runner.differs:
            print(f"{results} holds another study (it differs in {', '.join(runner.differs)}): "
                  f"none of its units count at scale {scale_name}; the rate below is measured on "
                  "them")
        for name, s in runner.status().items():
            left = f", {s['of'] - s['done']} left" if "of" in s else ""
            print(f"{name}: {s['done']}{' of ' + str(s['of']) if 'of' in s else ''} units done{left}")
        est = runner.estimate(max(args.workers, 1))
        if est is None:
            print("time left: no unit has run here yet, so no rate to estimate from")
        else:
            print(f"time left at scale {scale_name}: about {est['cpu_hours']:.1f} CPU-hours, "
                  f"{est['wall_hours']:.1f} h wall on {max(args.workers, 1)} worker(s) like the "
                  f"ones measured (the engine's rate, {est['rate_robot_steps_per_cpu_s']:.3g} "
                  f"robot-steps per CPU-second, measured over {est['rate_units']} units of this "
                  "store)")
            machines = ", ".join(f"{m} machine{'s' if m > 1 else ''} {h:.1f} h"
                                 for m, h in est["wall_hours_per_machines"].items())
            print(f"wall time with --shard over machines like this one: {machines} (a GA run "
                  f"cannot be split: the longest left takes {est['longest_ga_run_hours']:.1f} h)")
        return 0
    if args.study in ("report", "export"):
        from kilobot_sim.studies.runner import Local

        runner = make(Local(), False)
        if not any(v["done"] for v in runner.status().values()):
            print(f"no units in {results}: nothing to {args.study}", file=sys.stderr)
            return 1
        if args.study == "export":
            from kilobot_sim.studies.export import export

            path = export(runner, args.format, Path(args.out) if args.out else None)
            print(f"export: {path}")
            return 0
    t0 = time.perf_counter()
    from kilobot_sim.studies.runner import Local

    # every check (seed, results folder, its settings) before any worker starts
    runner = make(Local(), not args.no_progress)
    from kilobot_sim.config import profile_note

    if profile_note(runner.profile):
        print(profile_note(runner.profile), file=sys.stderr)
    if discover:
        with discovered_workers(args.verbose) as backend:
            runner.backend = backend
            report = _run(runner, args.study)
    elif args.workers:
        with ros_workers(args.workers, runner.profile, args.verbose) as backend:
            runner.backend = backend
            report = _run(runner, args.study)
    else:
        report = _run(runner, args.study)
    counts = runner.store.counts()
    print(f"{args.study} at scale {scale_name}, profile {runner.profile}: done in "
          f"{_minutes(time.perf_counter() - t0)}; {sum(counts.values())} units stored in "
          f"{results}")
    if report is not None:
        for line in report.findings:
            print(line)
        print(f"report: {report.out / 'report.html'} (and report.md beside it)")
    return 0


def _minutes(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.0f} min"


#: the runner's steps of each study
STEPS = {"lmcrw-sweep": ["lmcrw_sweep"], "rbn": ["rbn"], "evolve": ["evolve"],
         "behaviour": ["behaviour"], "report": [],
         "all": ["lmcrw_sweep", "rbn", "evolve", "behaviour"],
         "headline": ["baseline_units", "rbn", "evolve", "behaviour"],
         "reproduction": ["lmcrw_sweep", "rbn", "behaviour"]}


def _run(runner, study, stream=None):
    """Run a study's steps, then its report (the Report, or None where a study makes none).
    Off a terminal, where the bars are silent, one line on stderr says each step is done."""
    from kilobot_sim.studies.report import Report

    stream = stream or sys.stderr
    quiet_bars = not stream.isatty()
    for step in STEPS[study]:
        t0 = time.perf_counter()
        getattr(runner, step)()
        if runner.progress and quiet_bars:
            counts = runner.store.counts()
            print(f"{study}: step {step.replace('_', ' ')} done in "
                  f"{_minutes(time.perf_counter() - t0)} ({sum(counts.values())} units stored)",
                  file=stream, flush=True)
    if study in ("report", "all", "headline", "reproduction") and runner.shard is None:
        report = Report(runner)
        report.write()
        if study == "reproduction":
            from kilobot_sim.studies.export import export

            export(runner, "csv", runner.results / "report" / "units.csv")
        return report
    return None


def repair(args) -> int:
    """Rebuild a damaged results store from its intact units (the next run computes the rest)."""
    from kilobot_sim.studies.runner import intact_unit
    from kilobot_sim.studies.store import repair_store, store_is_sound

    if not args.results:
        raise ConfigError("results", None, "the folder to repair: --results DIR")
    db = Path(args.results) / "results.sqlite"
    if not db.is_file():
        raise ConfigError("results", args.results, "a folder that holds a results.sqlite")
    if store_is_sound(db):
        print(f"{db} is whole: nothing to repair")
        return 0
    kept, damaged = repair_store(db, intact_unit)
    print(f"{db} was damaged: kept its {kept} intact units (the damaged file is now "
          f"{damaged.name}); run the study again to compute the units lost")
    return 0


def merge(args) -> int:
    from kilobot_sim.studies.store import merge_stores

    added = merge_stores([Path(s) for s in args.sources], Path(args.into))
    print(f"merged {len(args.sources)} folder(s) into {args.into}: units added "
          f"{json.dumps(added, sort_keys=True)}; report with: kilobot-swarm study report "
          f"--scale <scale> --results {args.into}")
    return 0


def _ros_args(verbose: bool) -> list[str]:
    """rclpy.init's arguments for this process's node: its log lines go to the ROS log folder
    (ROS_LOG_DIR) only, not to the terminal, unless verbose."""
    return [] if verbose else ["--ros-args", "--disable-stdout-logs"]


class _study_node:
    """This study's own ROS node and executor on a domain, with a WorkerPool over them."""

    def _pool(self, domain: int, **pool_options):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from kilobot_sim.nodes.worker_pool import WorkerPool
        from kilobot_sim.studies.runner import OverRos

        self.ctx = rclpy.Context()
        rclpy.init(args=_ros_args(self.verbose), context=self.ctx, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("kilobot_study", context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        return OverRos(WorkerPool(self.node, self.executor, job_timeout_s=120.0, **pool_options))

    def _end_node(self):
        import rclpy

        try:
            self.executor.shutdown()
            self.node.destroy_node()
        finally:
            if self.ctx.ok():
                rclpy.shutdown(context=self.ctx)


class discovered_workers(_study_node):
    """A WorkerPool over every evaluate worker on the user's ROS domain (none started here).
    Each unit's request carries its profile and world, so which worker runs it, or how many
    there are, never changes a result."""

    def __init__(self, verbose: bool = False):
        self.verbose = verbose

    def __enter__(self):
        import os

        domain = int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
        print(f"using every evaluate worker discovered on ROS domain {domain}", file=sys.stderr)
        return self._pool(domain)

    def __exit__(self, *exc):
        self._end_node()
        return False


class ros_workers(_study_node):
    """Start simulator worker processes and a WorkerPool on a domain of this run's own."""

    def __init__(self, count: int, profile: str, verbose: bool = False):
        self.count, self.profile, self.verbose = count, profile, verbose

    def __enter__(self):
        import os
        import uuid

        from kilobot_sim import nodes as N
        from kilobot_sim.nodes.launcher import new_group

        domain, self.group, self.shm_before = new_group("kilobot-study-")
        # names of this run's own: two studies on one domain never share a worker
        prefix = f"study_{uuid.uuid4().hex[:10]}_worker"
        for w in range(self.count):
            self.group.start(f"worker_{w}", N.WORKER, ["--ros-args", "-r",
                                                         f"__node:={prefix}_{w}"])
        print(f"{self.count} ROS simulator workers on domain {domain}, logs in {self.group.log_dir}",
              file=sys.stderr)
        # this process's own ROS log beside the workers' (read before the first init)
        os.environ.setdefault("ROS_LOG_DIR", str(self.group.log_dir))
        return self._pool(domain, prefix=f"/{prefix}_")

    def __exit__(self, *exc):
        from kilobot_sim.nodes.processes import clean_fastdds_shm

        try:
            self.group.stop()
        finally:
            try:
                self._end_node()
            finally:
                clean_fastdds_shm(self.shm_before)
        return False
