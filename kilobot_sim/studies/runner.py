"""The paper's studies (Section III) as units of work in a results store.

A unit is one evaluation (S trials) of one strategy. Every unit has a key that names its S and a
digest of everything that makes its numbers, so units of different scales or configs never stand
for one another; a study runs the units its store does not hold yet and stores each as soon as it
finishes (with its three fits, recomputed here from its first passage steps, whoever ran it), so it
resumes after any interruption and ends with the same numbers. Units run on a backend: the batch engine in this
process, or simulator workers over ROS services (the same requests, the same results).

Studies: lmcrw-sweep (Fig. 2), rbn (Fig. 3, Table I), evolve (Table II, Fig. 4, fitness curves),
behaviour (Fig. 5 regressions, Fig. 6 rasters); `report` assembles what has been run.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sqlite3
import sys
import time
from pathlib import Path

import numpy as np

from kilobot_sim.config import (SEED_MAX, ConfigError, check_int, check_number, did_you_mean,
                                load_profile)
from kilobot_sim.jobs import Job
from kilobot_sim.runs import code_version
from kilobot_sim.studies.store import ResultsStore, repair_store, settings_differ, store_is_sound
from kilobot_sim.studies.strategy import Strategy, network_seed

STUDIES = ("lmcrw-sweep", "rbn", "evolve", "behaviour")
RHO_GRID = (0.0, 0.15, 0.3, 0.45, 0.6, 0.75, 0.9)
ALPHA_GRID = (1.2, 1.4, 1.6, 1.8, 2.0)
SIZES = (18, 20, 22, 24, 26, 28, 30)


@dataclasses.dataclass(frozen=True)
class Scale:
    evaluations: int  # E
    trials: int  # S
    rho: tuple = RHO_GRID
    alpha: tuple = ALPHA_GRID
    sizes: tuple = SIZES
    networks: int = 100  # M per size
    ga_runs: int = 6
    generations: int = 700
    population: int = 40
    ga_trials: int = 8  # S_e
    post_trials: int = 100
    chaos_samples: int = 100
    chaos_steps: int = 10_000


SCALES = {
    "paper": Scale(evaluations=20, trials=100),
    # the same shape, shrunk to minutes on two cores
    "quick": Scale(evaluations=5, trials=20, rho=(0.0, 0.45, 0.75, 0.9), alpha=(1.4, 1.8, 2.0),
                   sizes=(20, 24), networks=8, ga_runs=1, generations=5, population=20,
                   ga_trials=4, post_trials=20, chaos_samples=50, chaos_steps=2000),
    # docs/reproduction: what fits about two hours on two cores (the sweep at paper scale, and
    # RBNs at every N of the paper with 20 networks each)
    "reference": Scale(evaluations=20, trials=100, sizes=(18, 20, 22, 24, 26, 28, 30), networks=20,
                       ga_runs=0),
    # for tests
    "tiny": Scale(evaluations=3, trials=2, rho=(0.45, 0.75), alpha=(1.8,), sizes=(20,), networks=2,
                  ga_runs=1, generations=2, population=4, ga_trials=2, post_trials=2,
                  chaos_samples=5, chaos_steps=200),
}

#: the scale keys that change a unit's numbers (the others only say how many units there are);
#: a results folder is made for one set of them
SCALE_NUMBERS = ("trials", "post_trials", "generations", "population", "ga_trials",
                 "chaos_samples", "chaos_steps")

#: the paper's published values to set results beside (MODEL.md), in the paper's "s"
PAPER = {
    "lmcrw_best": (0.75, 1.8), "lmcrw_t_f": 988.0, "lmcrw_sd": 31.25,
    "rbn_mean": {20: 1300.0, 30: 2016.0}, "rbn_sd": {20: 492.0, 30: 209.0},
    "ebn_best_n": 20, "ebn_t_f": 913.0, "ebn_sd": 28.06,
    # Table I (RBNs) and Table II (EBNs): worse / similar / better %, per N
    "table1": {18: (87, 12, 1), 20: (65, 33, 2), 22: (91, 8, 1), 24: (98, 2, 0), 26: (100, 0, 0),
               28: (100, 0, 0), 30: (100, 0, 0)},
    "table2": {18: (0, 50, 50), 20: (0, 16.7, 83.3), 22: (33.3, 33.3, 33.3), 24: (33.3, 16.7, 50.0),
               26: (33.3, 33.3, 33.3), 28: (100, 0, 0), 30: (100, 0, 0)},
    "table1_threshold": 0.0005, "table2_threshold": 0.0083,
}


def ga_progress_line(nodes: int, run: int, generation: int, best_t_f_s: float, trials: int,
                     paper_s_per_s: float, profile: str) -> str:
    """What the GA's number is: the best of one generation, each genome fitted on its own S_e
    trials (a new set each generation), in the paper's unit (the fitness is fitted in simulated
    seconds, paper_s_per_s of the paper's unit each)."""
    from kilobot_sim.evolution import never_found

    value = ("none found the target" if never_found(best_t_f_s)
             else f"{best_t_f_s * paper_s_per_s:.0f} s")
    return (f"evolve N={nodes} run {run}: generation {generation}: t_f {value}, the best of this "
            f"generation on S_e = {trials} trials each (paper's s, profile {profile}; the "
            f"post-evaluation gives the network's t_f)")


def folder_settings(results: Path) -> dict | None:
    """What a results folder was made with, read without changing it: its stored settings
    (profile, seed, world overrides, config, scale name) and `scale_values`, the scale of its
    latest unit (every key, counting keys included); None for a folder without settings."""
    db = Path(results) / "results.sqlite"
    if not db.is_file():
        return None
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
        try:
            row = con.execute("SELECT value FROM meta WHERE key = 'settings'").fetchone()
            unit = con.execute("SELECT config FROM units WHERE config LIKE '%\"scale_values\"%' "
                               "ORDER BY finished DESC LIMIT 1").fetchone()  # behaviour rows lack it
        finally:
            con.close()
    except sqlite3.Error:
        return None  # a damaged store: StudyRunner says so, naming the repair
    if row is None:
        return None
    settings = json.loads(row[0])
    settings["scale_values"] = json.loads(unit[0]).get("scale_values") if unit else None
    return settings


def default_results(scale_name: str) -> Path:
    """Each scale its own folder by default, so scales never share a store."""
    return Path("runs") / f"study-{scale_name}"


def unit_identity(job: Job, world: dict) -> str:
    """A digest of everything that changes a unit's numbers: the controller, seed, evaluation,
    trial indices (so S), fixed initial states, profile and world config."""
    # the overrides are in the world config, spelt one way (120 and 120.0 are one config)
    job = {k: v for k, v in job.as_dict().items() if k != "overrides"}
    text = json.dumps({"job": job, "world": world}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def intact_unit(key: str, config: dict) -> bool:
    """Whether a stored unit's request is the one its key names (its digest, `/id=...`): a
    check on a unit read back from a damaged store. Behaviour units carry no digest."""
    if "/id=" not in key:
        return key.startswith("behaviour/")
    world = config.get("world")
    if set(config) - {"world", "scale", "scale_values"} != {
            f.name for f in dataclasses.fields(Job)} or not isinstance(world, dict):
        return False
    try:
        job = Job.from_dict(config)
    except (TypeError, ValueError):
        return False
    return key.rsplit("/id=", 1)[1] == unit_identity(job, world)


def records_of(result: dict, cfg):
    """A unit's stored first passage steps as TrialRecords (no poses)."""
    from kilobot_sim.engine import TrialRecords

    steps = np.asarray(result["first_passage_steps"], np.int64)
    f = cfg.kilo_ticks_per_step
    seg = result.get("segments")
    return TrialRecords(np.arange(steps.shape[0]), steps, np.zeros(steps.shape + (3,)),
                        np.zeros((steps.shape[0], 2)), float(result["step_s"]),
                        int(result["n_steps"]), (f.numerator, f.denominator),
                        None if seg is None else np.asarray(seg, np.int64))


def unit_fits(result: dict, cfg) -> dict:
    """Every fit of a unit in the paper's unit (kilo-ticks / 32), recomputed from its stored first
    passage steps, whoever ran it: ours (least squares on the KM CDF), the censored MLE and the
    authors' capped fit, with the fraction found and the extrapolation flag."""
    from kilobot_sim.survival import fit_records

    return fit_records(records_of(result, cfg), unit="paper_s", mle=True,
                       at_risk_one_short=cfg.compat == "original-code").summary(json_safe=True)


def make_scale(name: str, overrides: dict) -> Scale:
    if name not in SCALES:
        raise ConfigError("scale", name, "one of " + ", ".join(SCALES))
    base = SCALES[name]
    fields = {f.name for f in dataclasses.fields(Scale)}
    for key, value in overrides.items():
        if key not in fields:
            raise ConfigError(key, value, "a scale key" + did_you_mean(key, fields) + ": "
                              + ", ".join(sorted(fields)))
    grids = ("rho", "alpha", "sizes")
    for key in grids:
        if key in overrides and (not isinstance(overrides[key], list) or not overrides[key]):
            raise ConfigError(key, overrides[key], f"a non-empty list, e.g. {key}="
                              + {"rho": "[0.45,0.75]", "alpha": "[1.8,2.0]", "sizes": "[20,22]"}[key])
    for key in grids:
        if key in overrides:
            values = [float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v
                      for v in overrides[key]]
            dupes = sorted({str(v) for v in values if values.count(v) > 1})
            if dupes:
                raise ConfigError(key, overrides[key], "a grid without repeats (it has "
                                  + ", ".join(dupes) + " more than once)")
    scale = dataclasses.replace(base, **{k: tuple(v) if isinstance(v, list) else v
                                         for k, v in overrides.items()})
    for key in ("evaluations", "trials", "networks", "ga_runs", "generations", "population",
                "ga_trials", "post_trials", "chaos_samples", "chaos_steps"):
        low = 0 if key == "ga_runs" else 2 if key == "population" else 1  # ga_runs = 0: no GA
        check_int(key, getattr(scale, key), low,
                  10**7 if key in ("generations", "chaos_steps") else 100_000)
    if scale.evaluations < 3:
        raise ConfigError("evaluations", scale.evaluations, "at least 3 (the comparisons need them)")
    for rho in scale.rho:
        check_number("rho", rho, 0, 1, hi_open=True, allowed="grid values with 0 <= rho < 1")
    for alpha in scale.alpha:
        check_number("alpha", alpha, 0, 2, lo_open=True, allowed="grid values with 0 < alpha <= 2")
    from kilobot_controllers.boolean_network import check_nodes

    for n in scale.sizes:
        check_nodes(n, key="sizes")
    return scale


def parse_shard(text: str | None) -> tuple[int, int] | None:
    """`i/n` (0 <= i < n <= 100 000) as (i, n); None for no shard."""
    if text is None:
        return None
    try:
        i, n = (int(x) for x in str(text).split("/"))
    except ValueError:
        raise ConfigError("shard", text, "I/N with 0 <= I < N, e.g. 0/4") from None
    if not (1 <= n <= 100_000 and 0 <= i < n):
        raise ConfigError("shard", text, "I/N with 0 <= I < N <= 100000, e.g. 0/4")
    return i, n


def shard_of(strategy: Strategy, n: int) -> int:
    """The shard (of n) a strategy belongs to: a hash of its name, the same on every machine.
    All units of a strategy (and so its behaviour measures, and a GA run with its post
    evaluation) fall in one shard."""
    return int(hashlib.sha256(strategy.name.encode()).hexdigest()[:15], 16) % n


# ---- backends: run(jobs, on_result(i, result)) --------------------------------------------------
def _run_job_locally(job: Job) -> dict:
    return _run_jobs_locally([job])[0]


def _run_jobs_locally(jobs: list[Job], fits: bool = True) -> list[dict]:
    """Jobs of one world config in one multi-strategy kernel call; each result as a worker's.
    The batch's engine time is shared among its units by their trials. fits=False leaves out
    the lifelines fit (the GA fits its fitness from the first passage steps)."""
    import numba

    from kilobot_sim.engine import simulate_many
    from kilobot_sim.survival import fit_records

    cfg = jobs[0].cfg()
    units = [j.unit() for j in jobs]
    t0, c0 = time.perf_counter(), time.process_time()
    records = simulate_many(cfg, units)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    total = sum(r.trials.size for r in records)
    out = []
    for rec in records:
        share = rec.trials.size / total
        result = {"ok": True, "first_passage_steps": rec.first_passage_steps.tolist(),
                  "step_s": rec.step_s, "n_steps": rec.n_steps, "segments": rec.segments.tolist(),
                  "threads": numba.get_num_threads(),
                  "engine_s": wall * share, "engine_cpu_s": cpu * share}
        if fits:
            result["fit"] = fit_records(rec, mle=False,
                                        at_risk_one_short=cfg.compat == "original-code"
                                        ).summary(json_safe=True)
        out.append(result)
    return out


class TimeLeft:
    """The time a run of `total` units has left, from the rate at which units were stored.

    Backends hand results on in batches (the local engine runs about four units per kernel call,
    and their stores follow one another within milliseconds), so the rate is measured from the
    end of the first batch (after the kernels were loaded or compiled) to the end of a later
    one, at least `settle_s` on: a store that comes more than `burst_s` after the one before it
    starts a new batch, so the one before it ended the last (a backend that hands on one unit at
    a time makes every unit a batch). `stored()` is called after each
    unit is stored; it returns the seconds left once, when the measurement has settled, and None
    otherwise.
    """

    def __init__(self, total: int, clock=time.perf_counter, settle_s: float = 10.0,
                 burst_s: float = 0.05):
        self.total, self.clock, self.settle_s, self.burst_s = total, clock, settle_s, burst_s
        self.done = 0
        self._first = None  # the first store's time
        self._first_batch = 0  # units of the first batch
        self._in_first_batch = True
        self._last = (0.0, 0)  # the previous store: time, units done
        self._told = False

    def stored(self) -> float | None:
        now = self.clock()
        self.done += 1
        last, self._last = self._last, (now, self.done)
        if self._first is None:
            self._first, self._first_batch = now, 1
            return None
        if now - last[0] <= self.burst_s:  # within a batch
            if self._in_first_batch:
                self._first_batch = self.done
            return None
        # a new batch began with this store: the one before it ended the last batch
        self._in_first_batch = False
        ref_time, ref_done = last
        if (self._told or self.done >= self.total or ref_done <= self._first_batch
                or ref_time - self._first < self.settle_s):
            return None
        self._told = True
        per_unit = (ref_time - self._first) / (ref_done - self._first_batch)
        return per_unit * (self.total - self.done)


def _duration(seconds: float) -> str:
    """'40 s', '12 min', '2.3 h'."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


class Local:
    """Units on this machine's engine, many per kernel call (at least `pairs_per_call`
    (strategy, trial) pairs where there are that many), each batch's results handed on inside
    one store transaction (`group`)."""

    workers = 1
    pairs_per_call = 320

    def run(self, jobs: list[Job], on_result, group=None, fits: bool = True) -> None:
        import contextlib

        group = group or contextlib.nullcontext
        start = 0
        while start < len(jobs):
            stop, pairs = start, 0
            while (stop < len(jobs) and pairs < self.pairs_per_call
                   and jobs[stop].world_key == jobs[start].world_key):
                pairs += len(jobs[stop].trial_indices)
                stop += 1
            results = _run_jobs_locally(jobs[start:stop], fits)
            with group():
                for i, result in zip(range(start, stop), results):
                    on_result(i, result)
            start = stop


class OverRos:
    """Units on simulator workers through their Evaluate actions (a WorkerPool)."""

    def __init__(self, pool):
        self.pool = pool

    @property
    def workers(self) -> int:
        return max(1, self.pool.alive)

    def run(self, jobs: list[Job], on_result, group=None, fits: bool = True) -> None:
        from msg_tools.evaluate import request_of, result_of

        texts = [request_of(f"unit-{i}", j) for i, j in enumerate(jobs)]
        # stored as a local unit is (its segment tallies included), without the reply's envelope
        self.pool.run(texts, on_result=lambda i, reply: on_result(i, result_of(reply)))


# ---- the runner ---------------------------------------------------------------------------------
class StudyRunner:
    def __init__(self, results: Path, scale: Scale, scale_name: str, profile: str, seed: int,
                 backend, progress: bool = True, overrides: dict | None = None,
                 baseline: tuple[float, float] | None = None, readonly: bool = False,
                 shard: tuple[int, int] | None = None):
        self.results = Path(results)
        self.shard = shard
        self.scale, self.scale_name, self.profile, self.seed = scale, scale_name, profile, seed
        self.overrides = overrides or {}
        self.cfg = load_profile(profile, **self.overrides)
        self.backend = backend
        self.progress = progress
        check_int("seed", seed, 0, SEED_MAX)
        self.baseline_choice = tuple(baseline) if baseline is not None else PAPER["lmcrw_best"]
        from kilobot_sim.runs import check_creatable

        check_creatable("results", self.results)
        db = self.results / "results.sqlite"
        if db.is_file() and not store_is_sound(db):
            if readonly:
                raise ConfigError("results", str(self.results), "a readable results store (it is "
                                  "damaged: `kilobot-swarm study repair --results "
                                  f"{self.results}` keeps its intact units)")
            kept, damaged = repair_store(db, intact_unit)
            print(f"{db} was damaged: kept its {kept} intact units (the damaged file is now "
                  f"{damaged.name}); the units lost are computed again", file=sys.stderr,
                  flush=True)
        from kilobot_sim.runs import removed_if_failed

        try:
            with removed_if_failed(self.results, (OSError, sqlite3.Error)):
                self.store = ResultsStore(db)
        except sqlite3.OperationalError as exc:
            raise OSError(None, str(exc), str(db)) from None
        except sqlite3.DatabaseError:
            raise ConfigError("results", str(self.results),
                              "a folder whose results.sqlite is a readable results store") from None
        settings = {"profile": profile, "seed": seed, "overrides": self.overrides,
                    "config": self.cfg.to_dict(), "scale": scale_name,
                    "scale_numbers": {k: getattr(scale, k) for k in SCALE_NUMBERS}}
        settings = json.loads(json.dumps(settings))  # as stored (tuples become lists)
        self.version = code_version()
        self.differs: list[str] = []
        old = self.store.meta("settings")
        if readonly and old is None:
            self.differs = ["everything (it holds no settings)"]
        elif (old != settings) if readonly else not self.store.claim(
                "settings", settings):
            differs = settings_differ(old, settings)
            if old.get("scale_numbers") != settings["scale_numbers"]:
                changed = [k for k in SCALE_NUMBERS
                           if (old.get("scale_numbers") or {}).get(k) != getattr(scale, k)]
                differs.append("scale keys " + "/".join(changed))
            self.differs = differs
            if readonly:
                return
            raise ConfigError("results", str(self.results),
                              "a new folder or one made with these same settings (it differs in "
                              + ", ".join(differs) + ")")
        if not readonly:
            # a shard's store holds only its shard's units: never mix shards in one folder
            text = None if shard is None else f"{shard[0]}/{shard[1]}"
            if not self.store.claim("shard", text):
                raise ConfigError("shard", text or "none", "the shard this folder was made for ("
                                  + str(self.store.meta("shard") or "none")
                                  + "); merge shards with `study merge`")

    def mine(self, strategy: Strategy) -> bool:
        """Whether this run's shard holds the strategy (every strategy without a shard)."""
        return self.shard is None or shard_of(strategy, self.shard[1]) == self.shard[0]

    def job(self, controller: dict, evaluation: int, trials: int) -> Job:
        """A unit's request: trials 0..trials-1 of (this study's seed, evaluation)."""
        return Job(controller, self.seed, evaluation, range(trials), self.profile, self.overrides)

    def run_units(self, study: str, units: list[tuple[str, Strategy, int, Job]]) -> None:
        """units: (key, strategy, evaluation, job). Runs and stores those not done yet."""
        from tqdm import tqdm

        world = self.cfg.to_dict()
        units = [(f"{study}/{key}/S={len(job.trial_indices)}/id={unit_identity(job, world)}",
                  strategy, e, job) for key, strategy, e, job in units]
        done = self.store.done_keys(study)
        units = [u for u in units if self.mine(u[1])]
        todo = [u for u in units if u[0] not in done]
        if not todo:
            return
        bar = tqdm(total=len(units), initial=len(units) - len(todo), unit="unit", desc=study,
                   disable=not self.progress or None)
        eta = TimeLeft(len(todo))

        def store(i, result):
            key, strategy, evaluation, job = todo[i]
            config = {**job.as_dict(), "world": world, "scale": self.scale_name,
                      "scale_values": dataclasses.asdict(self.scale)}
            if result.get("first_passage_steps") is not None:
                result = {**result, "fits_paper_s": unit_fits(result, self.cfg)}
            self.store.put(key, study, strategy, evaluation, job.seed, result.get("fit", {}),
                           result, config, self.version)
            bar.update(1)
            left = eta.stored()
            if left is not None:
                bar.write(f"{study}: expect about {_duration(left)} more for "
                          f"{eta.total - eta.done} units", file=sys.stderr)

        try:
            self.backend.run([u[3] for u in todo], store, group=self.store.transaction)
        finally:
            bar.close()

    # ---- studies -------------------------------------------------------------------------------
    def lmcrw_sweep(self) -> None:
        s = self.scale
        self.run_units("lmcrw-sweep", [self._lmcrw_unit(Strategy.lmcrw(rho, alpha), e)
                                       for rho in s.rho for alpha in s.alpha
                                       for e in range(s.evaluations)])

    def _lmcrw_unit(self, strategy: Strategy, e: int) -> tuple:
        return (f"rho={strategy.rho}/alpha={strategy.alpha}/e={e}", strategy, e,
                self.job(strategy.controller(), e, self.scale.trials))

    def baseline(self) -> tuple[float, float]:
        """The baseline (rho, alpha): the paper's LMCRW(0.75, 1.8) unless the user named one. The
        sweep's best never replaces it silently (the report says whether it is a tie)."""
        return tuple(float(x) for x in self.baseline_choice)

    def baseline_strategy(self) -> Strategy:
        return Strategy.lmcrw(*self.baseline())

    def baseline_units(self) -> None:
        base = self.baseline_strategy()
        self.run_units("baseline", [self._lmcrw_unit(base, e)
                                    for e in range(self.scale.evaluations)])

    def rbn(self) -> None:
        s = self.scale
        self.baseline_units()
        units = [(f"N={n}/m={m}/e={e}", strategy, e,
                  self.job(strategy.controller(self.seed), e, s.trials))
                 for n in s.sizes for m in range(s.networks)
                 for strategy in [Strategy.rbn(n, m)] for e in range(s.evaluations)]
        self.run_units("rbn", units)

    def evolve(self) -> None:
        from kilobot_sim.evolution import Checkpoint, Evolution, EvolutionSettings, resume

        s = self.scale
        self.baseline_units()
        for n in s.sizes:
            for run in range(s.ga_runs):
                strategy = Strategy.ebn(n, run)
                if not self.mine(strategy):
                    continue
                settings = EvolutionSettings(nodes=n, population=s.population,
                                             trials_per_individual=s.ga_trials,
                                             seed=network_seed(self.seed, n, 10_000 + run),
                                             robots=self.cfg.robots)
                ck = Checkpoint(self.checkpoint_path(n, run), settings, world=self.cfg.to_dict())
                ev = Evolution(settings)
                digests = resume(ev, ck.load())
                if ck.note:
                    print(ck.note, file=sys.stderr, flush=True)
                while ev.generation < s.generations:
                    digests.append(self.evolve_generation(ev)["digest"])
                    ck.save(ev, digests)
                    if self.progress:
                        # the best genome evaluated in this generation, on this generation's
                        # trials (the population's best may be a survivor fitted on earlier ones)
                        print(ga_progress_line(n, run, ev.generation - 1,
                                               min(ev.history[-1]["t_f"]), s.ga_trials,
                                               self.cfg.paper_s_per_s, self.profile),
                              file=sys.stderr, flush=True)
                controller = strategy.controller(genome=ev.best_genome.tolist(), cfg=self.cfg)
                units = [(f"N={n}/run={run}/e={e}", strategy, e,
                          self.job(controller, e, s.post_trials)) for e in range(s.evaluations)]
                self.run_units("evolve", units)

    def checkpoint_path(self, nodes: int, run: int) -> Path:
        """Where the GA run (N, run) of this folder checkpoints its generations."""
        return self.results / "evolve" / f"N{nodes}_run{run}.jsonl"

    def evolve_generation(self, ev) -> dict:
        """One GA generation: ask, evaluate every genome on the backend, tell. Returns the
        batch's digest and the engine seconds its units reported (their sum)."""
        from kilobot_sim.evolution import fitness_from_steps

        batch = ev.ask()
        jobs = batch.jobs(self.cfg, self.profile, self.overrides)
        fitness = [None] * len(jobs)
        engine = [0.0]
        one_short = self.cfg.compat == "original-code"

        def keep(i, result):
            # fitted here from the first passage steps, whichever backend ran them
            t_f, found = fitness_from_steps(result["first_passage_steps"], result["step_s"],
                                            result["n_steps"], one_short)
            fitness[i] = (t_f if math.isfinite(t_f) else math.inf, found)
            engine[0] += result.get("engine_s", 0.0)

        self.backend.run(jobs, keep, fits=False)
        ev.tell([f[0] for f in fitness], [f[1] for f in fitness])
        return {"digest": batch.digest, "engine_s": engine[0]}

    def behaviour(self) -> None:
        """Delta (chaos runs) and D-bar (exploration trials) of every RBN and EBN evaluated.

        D-bar is the mean straight duration the robots' networks decided during the network's
        stored exploration trials (the engine's segment tallies, which workers' replies carry as a
        local run stores them). Units of an older store that lack the tallies are re-run here
        for evaluation 0 (the same seed gives the same trials)."""
        from kilobot_controllers.boolean_network import chaos_measure

        s = self.scale
        done = self.store.done_keys("behaviour")
        for net, study, strategy in self._networks():
            key = f"behaviour/{strategy.behaviour_key}"
            if key in done:
                continue
            m = chaos_measure(net, seed=self.seed, samples=s.chaos_samples, steps=s.chaos_steps)
            decisions, decided = self._exploration_tallies(study, strategy)
            result = {"delta": m.delta, "nodes": net.n_nodes,
                      "mean_straight_kilo_ticks": decided / decisions if decisions else None,
                      "decisions": decisions,
                      "chaos_mean_straight_kilo_ticks": m.mean_straight_kilo_ticks}
            self.store.put(key, "behaviour", strategy, 0, self.seed, {}, result,
                           {"samples": s.chaos_samples, "steps": s.chaos_steps}, self.version)

    def _exploration_tallies(self, study: str, strategy: Strategy) -> tuple[int, int]:
        units = self.store.units(study, strategy.name)
        segs = [np.asarray(u["result"]["segments"]) for u in units if u["result"].get("segments")]
        if not segs and units:
            job = Job.from_dict(json.loads(self.store.config(units[0]["key"])))
            segs = [np.asarray(_run_job_locally(job)["segments"])]
        if not segs:
            return 0, 0
        total = np.concatenate(segs).sum(axis=0)
        return int(total[0]), int(total[1])

    def _networks(self):
        """(network, study, strategy) of every RBN and EBN evaluated, once each."""
        seen = set()
        for study in ("rbn", "evolve"):
            for u in self.store.units(study):
                strategy = u["parameters"]
                if strategy not in seen:
                    seen.add(strategy)
                    yield self.network(strategy), study, strategy

    def network(self, strategy: Strategy):
        """An RBN's or EBN's Boolean network: the RBN made from this study's seed, the EBN its GA
        run's best genome."""
        from kilobot_controllers.boolean_network import BooleanNetwork
        from kilobot_sim.evolution import Checkpoint

        if strategy.kind == "rbn":
            return BooleanNetwork.random(strategy.nodes, network_seed(
                self.seed, strategy.nodes, strategy.network_index))
        genome = Checkpoint(self.checkpoint_path(strategy.nodes, strategy.run)).best_genome()
        return BooleanNetwork.from_genome(np.array(genome),
                                          hankel=self.cfg.compat == "original-code")

    def expected_units(self) -> dict[str, int]:
        s = self.scale
        return {
            "lmcrw-sweep": len(s.rho) * len(s.alpha) * s.evaluations,
            "baseline": s.evaluations,
            "rbn": len(s.sizes) * s.networks * s.evaluations,
            "evolve": len(s.sizes) * s.ga_runs * s.evaluations,
        }

    def status(self) -> dict:
        counts = {} if self.differs else self.store.counts()
        return {k: {"done": counts.get(k, 0), "of": v} for k, v in self.expected_units().items()} | {
            "behaviour": {"done": counts.get("behaviour", 0)}}

    def estimate(self, workers: int = 1) -> dict | None:
        """The work left, in CPU-hours and wall hours, at the rate measured on this store's units
        (robot-steps per CPU second, and per wall second of a unit, which is as loaded as the
        machine was); None before any unit has run here. The fits and the GA's bookkeeping are
        not counted."""
        from kilobot_sim.evolution import Checkpoint

        rows = self.store.db.execute("SELECT result FROM units WHERE study != 'behaviour'")
        work = wall = cpu = 0.0
        measured = 0
        for (text,) in rows:
            r = json.loads(text)
            if "engine_s" not in r or not r.get("first_passage_steps"):
                continue
            measured += 1
            w = len(r["first_passage_steps"]) * len(r["first_passage_steps"][0]) * r["n_steps"]
            work += w
            wall += r["engine_s"]
            # CPU time where the unit measured it (a loaded machine stretches wall time only)
            cpu += r.get("engine_cpu_s", r["engine_s"] * r.get("threads", 1))
        if work == 0 or wall <= 0:
            return None
        s, robots, steps = self.scale, self.cfg.robots, self.cfg.n_steps
        counts = {} if self.differs else self.store.counts()
        left_units = {k: max(v - counts.get(k, 0), 0) for k, v in self.expected_units().items()}
        per_unit = {"lmcrw-sweep": s.trials, "baseline": s.trials, "rbn": s.trials,
                    "evolve": s.post_trials}
        trials = sum(left_units[k] * per_unit[k] for k in left_units)
        # evolution: every generation of every run not finished yet
        longest_run = 0
        for n in s.sizes:
            for run in range(s.ga_runs):
                done = 0 if self.differs else Checkpoint(self.checkpoint_path(n, run)).done()
                run_trials = max(s.generations - done, 0) * s.population * s.ga_trials
                trials += run_trials
                longest_run = max(longest_run, run_trials)
        left = trials * robots * steps
        wall_rate = work / wall  # robot-steps per wall second of one machine like this one
        wall_one = left / wall_rate / 3600
        # a GA run's generations follow one another: a shard holds whole runs, so no number of
        # machines finishes before the longest run left does
        run_floor = longest_run * robots * steps / wall_rate / 3600
        return {"robot_steps_left": left, "cpu_hours": left / (work / cpu) / 3600,
                "wall_hours": wall_one / max(workers, 1),
                "wall_hours_per_machines": {m: max(wall_one / m, run_floor) for m in (1, 4, 16)},
                "longest_ga_run_hours": run_floor,
                "rate_robot_steps_per_cpu_s": work / cpu,
                "rate_robot_steps_per_wall_s": wall_rate, "measured_on_units": counts,
                "rate_units": measured}

