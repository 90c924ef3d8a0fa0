"""Evolving Boolean networks (EBN) with pymoo's GA, ask/tell, no ROS.

`Evolution.ask()` proposes genomes with the batch of trials every one of them is to be evaluated
on; whoever evaluates (the batch engine in `evaluate_locally`, or simulator workers over ROS
services) stands between ask and tell; `tell()` takes back each genome's t_f and found fraction.

The model (MODEL.md): P = 40, S_e = 8 trials per individual, the same trials for every individual
of a generation (a new set each generation by default, or one fixed set), the robots' initial
network states fixed for the whole run, binary tournament, SBX (p = 0.5, eta = 10, 0.5 per
variable) and polynomial mutation (p = 0.05, eta = 25) rounded to {0, 1, 2}, duplicate
elimination, elitist survival, and the constraint that at least 20% of the robots find the target.

A checkpoint is the list of what each generation's evaluation returned: since the GA is seeded,
replaying those answers restores it exactly, so a restarted run ends where an uninterrupted one
would.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from kilobot_controllers.boolean_network import check_nodes, genome_length
from kilobot_sim.config import ConfigError, check_int, check_number
from kilobot_sim.runs import atomic_write_text
from kilobot_controllers.rng import new_stream, uniform

INIT_STATE_PURPOSE = 7  # the random stream of the run's fixed initial network states


@dataclasses.dataclass(frozen=True)
class EvolutionSettings:
    nodes: int = 20
    population: int = 40
    trials_per_individual: int = 8
    seed: int = 1
    new_trials_each_generation: bool = True
    crossover_prob: float = 0.5
    crossover_eta: float = 10.0
    crossover_var_prob: float = 0.5
    mutation_prob: float = 0.05
    mutation_eta: float = 25.0
    min_found_fraction: float = 0.2
    robots: int = 20

    def __post_init__(self):
        check_nodes(self.nodes)
        # the upper bounds: pymoo's duplicate elimination holds a P x P distance matrix (a
        # population of 10^5 asked for 75 GB), and the engine's own ranges
        for key, lo, hi in (("population", 2, 2000), ("trials_per_individual", 1, 10**5),
                            ("robots", 1, 1000)):
            check_int(key, getattr(self, key), lo, hi)
        check_number("min_found_fraction", self.min_found_fraction, 0, 1)


@dataclasses.dataclass
class Batch:
    """What to evaluate: genomes, on which trials, with which initial states."""

    generation: int
    genomes: np.ndarray  # (P, L) ints in {0, 1, 2}
    seed: int
    evaluation: int  # the world seed key: every individual sees the same trials
    trials: np.ndarray
    initial_states: np.ndarray  # (robots, N), fixed for the whole run

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.genomes.astype(np.int8).tobytes()).hexdigest()[:16]


def initial_states(settings: EvolutionSettings) -> np.ndarray:
    st = new_stream(settings.seed, 0, 0, -1, INIT_STATE_PURPOSE)
    return np.array([[uniform(st, 0) < 0.5 for _ in range(settings.nodes)]
                     for _ in range(settings.robots)], np.uint8)


class Evolution:
    def __init__(self, settings: EvolutionSettings):
        from pymoo.algorithms.soo.nonconvex.ga import GA
        from pymoo.core.problem import Problem
        from pymoo.core.termination import NoTermination
        from pymoo.operators.crossover.sbx import SBX
        from pymoo.operators.mutation.pm import PM
        from pymoo.operators.repair.rounding import RoundingRepair
        from pymoo.operators.sampling.rnd import IntegerRandomSampling

        self.settings = s = settings
        self.problem = Problem(n_var=genome_length(s.nodes), n_obj=1, n_ieq_constr=1, xl=0, xu=2,
                               vtype=int)
        self.algorithm = GA(
            pop_size=s.population, sampling=IntegerRandomSampling(),
            crossover=SBX(prob=s.crossover_prob, prob_var=s.crossover_var_prob,
                          eta=s.crossover_eta, vtype=float, repair=RoundingRepair()),
            mutation=PM(prob=s.mutation_prob, eta=s.mutation_eta, vtype=float,
                        repair=RoundingRepair()),
            eliminate_duplicates=True)
        self.algorithm.setup(self.problem, termination=NoTermination(), seed=s.seed, verbose=False)
        self.states = initial_states(s)
        self.generation = 0
        self.history: list[dict] = []
        self._pending = None

    def ask(self) -> Batch:
        if self._pending is not None:
            raise RuntimeError("tell() the last batch before asking for another")
        pop = self.algorithm.ask()
        self._pending = pop
        s = self.settings
        evaluation = self.generation if s.new_trials_each_generation else 0
        return Batch(self.generation, pop.get("X").astype(np.int64), s.seed, evaluation,
                     np.arange(s.trials_per_individual), self.states)

    def tell(self, t_f, found_fraction) -> dict:
        from pymoo.core.evaluator import Evaluator
        from pymoo.problems.static import StaticProblem

        pop, self._pending = self._pending, None
        t_f = np.asarray(t_f, float).reshape(-1, 1)
        found = np.asarray(found_fraction, float).reshape(-1, 1)
        if t_f.shape[0] != len(pop) or found.shape != t_f.shape:
            raise ValueError(f"expected {len(pop)} fitness values, got {t_f.shape[0]}")
        t_f = np.where(np.isfinite(t_f), t_f, 1e12)  # a network that never finds the target
        G = self.settings.min_found_fraction - found
        Evaluator().eval(StaticProblem(self.problem, F=t_f, G=G), pop)
        self.algorithm.tell(infills=pop)
        best = self.algorithm.opt[0]
        record = {"generation": self.generation, "t_f": t_f.ravel().tolist(),
                  "found": found.ravel().tolist(), "best_t_f": float(best.F[0]),
                  "best_feasible": bool(best.CV[0] <= 0), "best_violation": float(best.CV[0]),
                  "best_genome": best.X.astype(int).tolist()}
        self.history.append(record)
        self.generation += 1
        return record

    @property
    def best_genome(self) -> np.ndarray:
        return self.algorithm.opt[0].X.astype(np.int64)


class Checkpoint:
    """JSON lines, one per finished generation; written atomically each generation. The head
    line records the GA settings and the world config the run is evaluated under: a checkpoint
    of other settings or another world is refused, never resumed."""

    def __init__(self, path: Path, settings: EvolutionSettings, world: dict | None = None):
        self.path = Path(path)
        self.settings = settings
        self.world = None if world is None else json.loads(json.dumps(world))  # as stored
        self.note: str | None = None  # what load() salvaged from a damaged file, in one line

    def load(self) -> list[dict]:
        """The whole generations recorded. A damaged line (cut by a crash mid-write, or garbage)
        ends what is read: the generations before it are kept and the rest are computed again
        (`note` says so in one line); only a damaged head line is refused."""
        self.note = None
        if not self.path.is_file():
            return []
        try:
            lines = self.path.read_bytes().split(b"\n")
            if not any(lines):
                return []
            head = json.loads(lines[0].decode("utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            raise ConfigError("checkpoint", str(self.path),
                              "a readable checkpoint (or a new path)") from None
        if not isinstance(head, dict) or head.get("settings") != dataclasses.asdict(self.settings):
            raise ConfigError("checkpoint", str(self.path),
                              "a checkpoint of a run with these same settings (or a new path)")
        if self.world is not None and head.get("world") != self.world:
            differs = sorted(k for k in self.world
                             if (head.get("world") or {}).get(k) != self.world[k])
            raise ConfigError("checkpoint", str(self.path),
                              "a checkpoint of a run under this same world config (it differs in "
                              + (", ".join(differs[:6]) or "its world") + "), or a new path")
        body = []
        rest = lines[1:]
        while rest and not rest[-1]:
            rest.pop()  # the file's last newline
        for number, raw in enumerate(rest):
            try:
                rec = json.loads(raw.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
                rec = None
            if not (isinstance(rec, dict) and rec.get("generation") == number
                    and isinstance(rec.get("digest"), str) and isinstance(rec.get("t_f"), list)
                    and isinstance(rec.get("found"), list)):
                self.note = (f"checkpoint {self.path}: line {number + 2} is damaged; resuming "
                             f"from the {number} whole generation(s) before it")
                break
            body.append(rec)
        return body

    def save(self, evolution: Evolution, digests: list[str]) -> None:
        head = json.dumps({"settings": dataclasses.asdict(self.settings), "world": self.world})
        body = [json.dumps({**rec, "digest": d}) for rec, d in zip(evolution.history, digests)]
        atomic_write_text(self.path, "\n".join([head, *body]) + "\n")


def resume(evolution: Evolution, done: list[dict]) -> list[str]:
    """Replay recorded generations into a fresh Evolution; return their digests."""
    digests = []
    for rec in done:
        batch = evolution.ask()
        if batch.digest != rec["digest"]:
            raise ConfigError("checkpoint", f"generation {rec['generation']}",
                              "the genomes this seed proposes (the code or settings changed)")
        evolution.tell(rec["t_f"], rec["found"])
        digests.append(batch.digest)
    return digests


def genome_controller(genome, cfg) -> dict:
    """The controller request of a genome: row-major decoding, or the authors' Hankel decoding
    when the world is run with compat original-code (on purpose only)."""
    controller = {"name": "bn", "genome": [int(g) for g in genome]}
    if cfg.compat == "original-code":
        controller["decoding"] = "hankel"
    return controller


def evaluate_locally(cfg, batch: Batch):
    """Evaluate a batch on this machine's engine: (t_f, found fraction) per genome. Every
    (genome, trial) pair of the batch runs in one kernel call; each genome's fitness is the
    least-squares Weibull t_f on its Kaplan-Meier CDF (survival.quick_fitness)."""
    from kilobot_controllers.specs import spec_from_dict
    from kilobot_sim.engine import Unit, simulate_many
    from kilobot_sim.survival import quick_fitness_of_records

    units = [Unit(spec_from_dict(genome_controller(g, cfg)), batch.seed, batch.trials,
                  batch.evaluation, batch.initial_states) for g in batch.genomes]
    one_short = cfg.compat == "original-code"
    fits = [quick_fitness_of_records(rec, one_short) for rec in simulate_many(cfg, units)]
    return np.array([f[0] for f in fits]), np.array([f[1] for f in fits])


def fitness_from_steps(first_passage_steps, step_s: float, n_steps: int,
                       at_risk_one_short: bool = False):
    """(t_f, found fraction) from a worker's first passage steps, as evaluate_locally fits them."""
    from kilobot_sim.survival import quick_fitness

    steps = np.asarray(first_passage_steps)
    found = steps >= 0
    return quick_fitness(np.where(found, steps, n_steps) * step_s, found, n_steps * step_s,
                         at_risk_one_short)
