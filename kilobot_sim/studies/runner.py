"""The paper's studies (Section III) as units of work in a results store.

A unit is one evaluation (S trials) of one strategy. Every unit has a key; a study runs the units
its store does not hold yet and stores each as soon as it finishes, so it resumes after any
interruption and ends with the same numbers. Units run on a backend: the batch engine in this
process, or simulator workers over ROS services (the same requests, the same results).

Studies: lmcrw-sweep (Fig. 2), rbn (Fig. 3, Table I), evolve (Table II, Fig. 4, fitness curves),
behaviour (Fig. 5 regressions, Fig. 6 rasters); `report` assembles what has been run.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from kilobot_sim.config import ConfigError, did_you_mean, load_profile
from kilobot_sim.runs import code_version
from kilobot_sim.studies.store import ResultsStore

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
    # for tests
    "tiny": Scale(evaluations=3, trials=2, rho=(0.45, 0.75), alpha=(1.8,), sizes=(20,), networks=2,
                  ga_runs=1, generations=2, population=4, ga_trials=2, post_trials=2,
                  chaos_samples=5, chaos_steps=200),
}

#: the paper's published values to set results beside (MODEL.md), in the paper's "s"
PAPER = {
    "lmcrw_best": (0.75, 1.8), "lmcrw_t_f": 988.0, "lmcrw_sd": 31.25,
    "rbn_mean": {20: 1300.0, 30: 2016.0}, "rbn_sd": {20: 492.0, 30: 209.0},
    "ebn_best_n": 20, "ebn_t_f": 913.0, "ebn_sd": 28.06,
}


def make_scale(name: str, overrides: dict) -> Scale:
    if name not in SCALES:
        raise ConfigError("scale", name, "one of " + ", ".join(SCALES))
    base = SCALES[name]
    fields = {f.name for f in dataclasses.fields(Scale)}
    for key, value in overrides.items():
        if key not in fields:
            raise ConfigError(key, value, "a scale key" + did_you_mean(key, fields) + ": "
                              + ", ".join(sorted(fields)))
    scale = dataclasses.replace(base, **{k: tuple(v) if isinstance(v, list) else v
                                         for k, v in overrides.items()})
    for key in ("evaluations", "trials", "networks", "ga_runs", "generations", "population",
                "ga_trials", "post_trials", "chaos_samples", "chaos_steps"):
        value = getattr(scale, key)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(key, value, "an integer >= 1")
    if scale.evaluations < 3:
        raise ConfigError("evaluations", scale.evaluations, "at least 3 (the comparisons need them)")
    for rho in scale.rho:
        if not isinstance(rho, (int, float)) or not 0 <= rho < 1:
            raise ConfigError("rho", rho, "grid values with 0 <= rho < 1")
    for alpha in scale.alpha:
        if not isinstance(alpha, (int, float)) or not 0 < alpha <= 2:
            raise ConfigError("alpha", alpha, "grid values with 0 < alpha <= 2")
    for n in scale.sizes:
        if not isinstance(n, int) or n < 2 or n % 2 or n > 60:
            raise ConfigError("sizes", n, "even network sizes from 2 to 60")
    return scale


def network_seed(seed: int, n: int, m: int) -> int:
    return seed * 1_000_003 + n * 1009 + m


# ---- backends: run(jobs, on_result(i, result)) --------------------------------------------------
def _run_job_locally(job: dict) -> dict:
    from kilobot_controllers.specs import spec_from_dict
    from kilobot_sim.engine import simulate
    from kilobot_sim.survival import fit_records

    cfg = load_profile(job["profile"], **job.get("overrides", {}))
    spec = spec_from_dict(job["controller"])
    t0 = time.perf_counter()
    rec = simulate(cfg, spec, job["seed"], np.asarray(job["trial_indices"]), job["evaluation"],
                   None if job.get("initial_states") is None else np.asarray(job["initial_states"]))
    return {"ok": True, "first_passage_steps": rec.first_passage_steps.tolist(),
            "step_s": rec.step_s, "n_steps": rec.n_steps,
            "fit": fit_records(rec, mle=False).summary(json_safe=True),
            "engine_s": time.perf_counter() - t0}


class Local:
    workers = 1

    def run(self, jobs: list[dict], on_result) -> None:
        for i, job in enumerate(jobs):
            on_result(i, _run_job_locally(job))


class OverRos:
    """Units on simulator workers through their evaluate services (a WorkerPool)."""

    def __init__(self, pool):
        self.pool = pool

    @property
    def workers(self) -> int:
        return max(1, self.pool.alive)

    def run(self, jobs: list[dict], on_result) -> None:
        from msg_tools.evaluate import request_text

        texts = [request_text(f"unit-{i}", j["controller"], seed=j["seed"],
                              trial_indices=j["trial_indices"], evaluation=j["evaluation"],
                              profile=j["profile"], overrides=j.get("overrides"),
                              initial_states=j.get("initial_states")) for i, j in enumerate(jobs)]
        self.pool.run(texts, on_result=on_result)


# ---- the runner ---------------------------------------------------------------------------------
class StudyRunner:
    def __init__(self, results: Path, scale: Scale, scale_name: str, profile: str, seed: int,
                 backend, progress: bool = True, overrides: dict | None = None):
        self.results = Path(results)
        self.scale, self.scale_name, self.profile, self.seed = scale, scale_name, profile, seed
        self.overrides = overrides or {}
        self.cfg = load_profile(profile, **self.overrides)
        self.backend = backend
        self.progress = progress
        self.store = ResultsStore(self.results / "results.sqlite")
        settings = {"profile": profile, "seed": seed, "overrides": self.overrides,
                    "config": self.cfg.to_dict()}
        if not self.store.claim("settings", settings):
            old = self.store.meta("settings")
            differs = [k for k in settings if old.get(k) != settings[k]]
            raise ConfigError("results", str(self.results),
                              "a new folder or one made with these same settings (it differs in "
                              + ", ".join(differs) + ")")
        self.version = code_version()

    def job(self, controller: dict, evaluation: int, trials, initial_states=None,
            seed: int | None = None) -> dict:
        """A unit's request: `trials` is a count (0..n-1) or the trial indices."""
        indices = list(range(trials)) if isinstance(trials, int) else [int(i) for i in trials]
        return {"controller": controller, "seed": self.seed if seed is None else seed,
                "evaluation": evaluation, "trial_indices": indices, "profile": self.profile,
                "overrides": self.overrides, "initial_states": initial_states}

    def run_units(self, study: str, units: list[tuple[str, str, int, dict]]) -> None:
        """units: (key, strategy, evaluation, job). Runs and stores those not done yet."""
        from tqdm import tqdm

        units = [(f"{study}/{key}", strategy, e, job) for key, strategy, e, job in units]
        done = self.store.done_keys(study)
        todo = [u for u in units if u[0] not in done]
        if not todo:
            return
        bar = tqdm(total=len(units), initial=len(units) - len(todo), unit="unit", desc=study,
                   disable=not self.progress or None)
        finished = [0, 0.0]

        def store(i, result):
            key, strategy, evaluation, job = todo[i]
            config = {**job, "world": self.cfg.to_dict(), "scale": self.scale_name,
                      "scale_values": dataclasses.asdict(self.scale)}
            self.store.put(key, study, strategy, evaluation, job["seed"], result.get("fit", {}),
                           result, config, self.version)
            bar.update(1)
            finished[0] += 1
            # calibrate on units 2 and 3 (the first one also loads the compiled kernels)
            if finished[0] == 1:
                finished[1] = time.perf_counter()
            elif finished[0] == 3 and len(todo) > 3:
                per = (time.perf_counter() - finished[1]) / 2
                bar.write(f"{study}: expect about {per * (len(todo) - 3):.0f} s more for "
                          f"{len(todo) - 3} units")

        try:
            self.backend.run([u[3] for u in todo], store)
        finally:
            bar.close()

    # ---- studies -------------------------------------------------------------------------------
    def lmcrw_sweep(self) -> None:
        s = self.scale
        units = [(f"rho={rho}/alpha={alpha}/e={e}", f"lmcrw({rho},{alpha})", e,
                  self.job({"name": "lmcrw", "rho": rho, "alpha": alpha}, e, s.trials))
                 for rho in s.rho for alpha in s.alpha for e in range(s.evaluations)]
        self.run_units("lmcrw-sweep", units)

    def baseline(self) -> tuple[float, float]:
        """The best (rho, alpha) of the sweep if it ran, else the paper's."""
        rows = self.store.units("lmcrw-sweep")
        if not rows:
            return PAPER["lmcrw_best"]
        means = {}
        for r in rows:
            means.setdefault(r["strategy"], []).append(r["t_f"] if r["t_f"] is not None else math.inf)
        best = min(means, key=lambda k: np.mean(means[k]))
        rho, alpha = best[len("lmcrw("):-1].split(",")
        return float(rho), float(alpha)

    def baseline_units(self) -> None:
        rho, alpha = self.baseline()
        s = self.scale
        units = [(f"rho={rho}/alpha={alpha}/e={e}", f"lmcrw({rho},{alpha})", e,
                  self.job({"name": "lmcrw", "rho": rho, "alpha": alpha}, e, s.trials))
                 for e in range(s.evaluations)]
        self.run_units("baseline", units)

    def rbn(self) -> None:
        s = self.scale
        self.baseline_units()
        units = [(f"N={n}/m={m}/e={e}", f"rbn(N={n},m={m})", e,
                  self.job({"name": "rbn", "nodes": n, "network_seed": network_seed(self.seed, n, m)},
                           e, s.trials))
                 for n in s.sizes for m in range(s.networks) for e in range(s.evaluations)]
        self.run_units("rbn", units)

    def evolve(self) -> None:
        from kilobot_sim.evolution import Checkpoint, Evolution, EvolutionSettings, resume

        s = self.scale
        self.baseline_units()
        for n in s.sizes:
            for run in range(s.ga_runs):
                settings = EvolutionSettings(nodes=n, population=s.population,
                                             trials_per_individual=s.ga_trials,
                                             seed=network_seed(self.seed, n, 10_000 + run),
                                             robots=self.cfg.robots)
                ck = Checkpoint(self.results / "evolve" / f"N{n}_run{run}.jsonl", settings)
                ev = Evolution(settings)
                digests = resume(ev, ck.load())
                while ev.generation < s.generations:
                    batch = ev.ask()
                    jobs = [self.job({"name": "bn", "genome": g.tolist()}, batch.evaluation,
                                     batch.trials, batch.initial_states.tolist(), batch.seed)
                            for g in batch.genomes]
                    fitness = [None] * len(jobs)

                    def keep(i, result, fitness=fitness):
                        f = result["fit"]
                        fitness[i] = (f["t_f"] if f["t_f"] is not None else math.inf,
                                      f["fraction_found"])

                    self.backend.run(jobs, keep)
                    ev.tell([f[0] for f in fitness], [f[1] for f in fitness])
                    digests.append(batch.digest)
                    ck.save(ev, digests)
                    if self.progress:
                        print(f"evolve N={n} run {run}: generation {ev.generation - 1} best t_f "
                              f"{ev.history[-1]['best_t_f']:.1f}", flush=True)
                genome = ev.best_genome.tolist()
                units = [(f"N={n}/run={run}/e={e}", f"ebn(N={n},run={run})", e,
                          self.job({"name": "bn", "genome": genome}, e, s.post_trials))
                         for e in range(s.evaluations)]
                self.run_units("evolve", units)

    def behaviour(self) -> None:
        """Delta and D-bar of every RBN and EBN that has been evaluated."""
        from kilobot_controllers.boolean_network import chaos_measure

        s = self.scale
        done = self.store.done_keys("behaviour")
        for name, net in self._networks():
            key = f"behaviour/{name}"
            if key in done:
                continue
            m = chaos_measure(net, seed=self.seed, samples=s.chaos_samples, steps=s.chaos_steps)
            result = {"delta": m.delta, "mean_straight_kilo_ticks": m.mean_straight_kilo_ticks,
                      "nodes": net.n_nodes}
            self.store.put(key, "behaviour", name, 0, self.seed, {}, result,
                           {"samples": s.chaos_samples, "steps": s.chaos_steps}, self.version)

    def _networks(self):
        from kilobot_controllers.boolean_network import BooleanNetwork

        seen = set()
        for u in self.store.units("rbn"):
            n, m = _parse_strategy(u["strategy"])
            key = f"rbn/N={n}/m={m}"
            if key not in seen:
                seen.add(key)
                yield key, BooleanNetwork.random(n, network_seed(self.seed, n, m))
        for u in self.store.units("evolve"):
            key = "ebn/" + u["strategy"][4:-1].replace(",", "/")
            if key not in seen:
                seen.add(key)
                ck = self.results / "evolve"
                n, run = (int(x.split("=")[1]) for x in u["strategy"][4:-1].split(","))
                lines = (ck / f"N{n}_run{run}.jsonl").read_text().splitlines()
                genome = json.loads(lines[-1])["best_genome"]
                yield key, BooleanNetwork.from_genome(np.array(genome))

    def status(self) -> dict:
        s = self.scale
        expected = {
            "lmcrw-sweep": len(s.rho) * len(s.alpha) * s.evaluations,
            "baseline": s.evaluations,
            "rbn": len(s.sizes) * s.networks * s.evaluations,
            "evolve": len(s.sizes) * s.ga_runs * s.evaluations,
        }
        counts = self.store.counts()
        return {k: {"done": counts.get(k, 0), "of": v} for k, v in expected.items()} | {
            "behaviour": {"done": counts.get("behaviour", 0)}}


def _parse_strategy(strategy: str) -> tuple[int, int]:
    inner = strategy[strategy.index("(") + 1:-1]
    parts = dict(p.split("=") for p in inner.split(","))
    return int(parts["N"]), int(parts.get("m", parts.get("run", 0)))
