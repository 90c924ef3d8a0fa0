"""GA driver node: evolves Boolean networks, evaluating each generation on every simulator worker
it discovers in its own namespace (in any, with workers_in_any_namespace:=true), in parallel,
through their Evaluate actions (worker_pool.WorkerPool).

Each job is one genome on the generation's trials; its seeds come from the generation, never
from the worker, so any number of workers gives the same run. A worker that times out is dropped
and its job re-sent to another. The driver checkpoints every generation and, restarted, replays
the checkpoint and carries on to the same result. It prints one line per generation.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from kilobot_sim.config import (DEFAULT_PROFILE, PROFILE_NOTES as NOTES, PROFILES, SEED_MAX,
                                load_profile)
from kilobot_sim.evolution import (Checkpoint, Evolution, EvolutionSettings, fitness_from_steps,
                                   never_found, resume)
from kilobot_sim.nodes.worker_pool import WorkerPool
from msg_tools import contract as C
from msg_tools.evaluate import request_of


class GADriverNode(Node):
    def __init__(self, **kwargs):
        super().__init__("kilobot_ga_driver", **kwargs)
        def p(name, default, description, lo=None, hi=None, choices=None):
            return C.declare_read_only(self, name, default, description, lo, hi, choices)

        self.settings = EvolutionSettings(
            nodes=p("nodes", 20, "network size N (even)", 2, 60),
            population=p("population", 40, "GA population P", 2, 100_000),
            trials_per_individual=p("trials_per_individual", 8, "trials S_e per individual",
                                    1, 100_000),
            seed=p("seed", 1, "GA seed", 0, SEED_MAX),
            new_trials_each_generation=not p("fixed_trials", False, "one set of trials for the "
                                             "whole run (default: new trials each generation)"))
        self.generations = p("generations", 700, "generations to run", 1, 10**7)
        self.profile = p("profile", DEFAULT_PROFILE, "world profile", choices=PROFILES)
        trial_length_s = p("trial_length_s", 0.0, "trial length in simulated seconds (0: the "
                           "profile's)", 0.0, 1e6)
        self.overrides = {"trial_length_s": trial_length_s} if trial_length_s > 0 else {}
        self.cfg = load_profile(self.profile, **self.overrides)
        self.job_timeout_s = p("job_timeout_s", 120.0, "seconds a worker may stay silent on a "
                               "job before its job goes to another", 0.1, 1e6)
        self.worker_wait_s = p("worker_wait_s", 120.0, "seconds to wait for any worker", 0.1, 1e6)
        self.any_namespace = p("workers_in_any_namespace", False, "use every worker on the "
                               "domain (default: only those in this node's namespace)")
        self.checkpoint = Checkpoint(Path(p("checkpoint", "runs/evolve/checkpoint.jsonl",
                                            "checkpoint file (JSON lines)")),
                                     self.settings, world=self.cfg.to_dict())
        self._pool = None
        #: what the progress line's number is (the fitness is fitted in simulated seconds)
        self._what = (f"of this generation on S_e = {self.settings.trials_per_individual} trials "
                      "each (paper's s)")
        profile_note = NOTES.get(self.profile)
        if profile_note:
            self.get_logger().info(profile_note)

    def _paper_s(self, t_f_s: float) -> str:
        if never_found(t_f_s):
            return "none (no robot found the target)"
        return f"{t_f_s * self.cfg.paper_s_per_s:.1f} s"

    def evaluate(self, executor, batch):
        requests = [request_of(f"g{batch.generation}-i{i}", job)
                    for i, job in enumerate(batch.jobs(self.cfg, self.profile, self.overrides))]
        results = self.pool(executor).run(requests)
        one_short = self.cfg.compat == "original-code"
        fitness = [fitness_from_steps(r["first_passage_steps"], r["step_s"], r["n_steps"],
                                      one_short) for r in results]
        return [f[0] for f in fitness], [f[1] for f in fitness]

    def pool(self, executor) -> WorkerPool:
        if self._pool is None:
            self._pool = WorkerPool(self, executor, self.job_timeout_s, self.worker_wait_s,
                                    namespace=None if self.any_namespace else
                                    self.get_namespace())
        return self._pool

    def run(self, executor) -> int:
        evolution = Evolution(self.settings)
        done = self.checkpoint.load()
        if self.checkpoint.note:
            self.get_logger().warning(self.checkpoint.note)
        digests = resume(evolution, done)
        for rec in evolution.history:
            print(f"generation {rec['generation']}: best t_f = {self._paper_s(min(rec['t_f']))} "
                  f"{self._what} (profile {self.profile}, from checkpoint)", flush=True)
        while evolution.generation < self.generations:
            t0 = time.monotonic()
            batch = evolution.ask()
            t_f, found = self.evaluate(executor, batch)
            rec = evolution.tell(t_f, found)
            digests.append(batch.digest)
            self.checkpoint.save(evolution, digests)
            feasible = "" if rec["best_feasible"] else " (infeasible: under 20% found)"
            # the best genome evaluated in this generation, on its trials (the population's best
            # may be a survivor fitted on another generation's trials)
            print(f"generation {rec['generation']}: best t_f = {self._paper_s(min(rec['t_f']))} "
                  f"{self._what} (profile {self.profile}){feasible}, {time.monotonic() - t0:.1f} "
                  f"s wall, {self._pool.alive} workers", flush=True)
        final = {"best_genome": evolution.best_genome.tolist(),
                 "best_t_f": evolution.history[-1]["best_t_f"] if evolution.history else None}
        print(json.dumps({"result": "done", "generations": evolution.generation,
                          "best_t_f": final["best_t_f"], "profile": self.profile}), flush=True)
        return 0


def main(args=None):
    from kilobot_sim.nodes import run_node

    def body(opts, cleanup):
        node = GADriverNode()
        cleanup.append(node.destroy_node)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        return node.run(executor)

    return run_node("ga_driver", "kilobot_swarm ga_driver node: evolves Boolean networks on the "
                    "simulator workers it discovers", body, args, stopped=130,
                    one_line_errors=(RuntimeError, OSError))

if __name__ == "__main__":
    sys.exit(main())
