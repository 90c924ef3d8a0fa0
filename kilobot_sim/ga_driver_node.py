"""GA driver node: evolves Boolean networks, evaluating each generation on every simulator worker
it discovers, in parallel, through their `evaluate` services.

Each job is one genome on the generation's trials; its seeds come from the generation, never
from the worker, so any number of workers gives the same run. A worker that times out is dropped
and its job re-sent to another. The driver checkpoints every generation and, restarted, replays
the checkpoint and carries on to the same result. It prints one line per generation.
"""
from __future__ import annotations

import json
import sys
import time
from collections import deque
from pathlib import Path

import rclpy
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from kilobot_sim.config import ConfigError, load_profile
from kilobot_sim.evolution import (Checkpoint, Evolution, EvolutionSettings, fitness_from_steps,
                                   resume)
from msg_tools import contract as C
from msg_tools.evaluate import parse_result, request_text


class Worker:
    def __init__(self, node: Node, name: str):
        self.name = name
        self.set_params = node.create_client(SetParameters, f"{name}/set_parameters")
        self.trigger = node.create_client(C.EvaluateSrv, f"{name}/evaluate")
        self.job = None
        self.future = None
        self.stage = "idle"
        self.started = 0.0
        self.alive = True


class GADriverNode(Node):
    def __init__(self, **kwargs):
        super().__init__("kilobot_ga_driver", **kwargs)
        p = self.declare_parameter
        self.settings = EvolutionSettings(
            nodes=p("nodes", 20).value, population=p("population", 40).value,
            trials_per_individual=p("trials_per_individual", 8).value, seed=p("seed", 1).value,
            new_trials_each_generation=not p("fixed_trials", False).value)
        self.generations = p("generations", 700).value
        self.profile = p("profile", "paper").value
        trial_length_s = p("trial_length_s", 0.0).value
        self.overrides = {"trial_length_s": trial_length_s} if trial_length_s > 0 else {}
        self.cfg = load_profile(self.profile, **self.overrides)
        self.job_timeout_s = p("job_timeout_s", 120.0).value
        self.worker_wait_s = p("worker_wait_s", 120.0).value
        self.checkpoint = Checkpoint(Path(p("checkpoint", "runs/evolve/checkpoint.jsonl").value),
                                     self.settings)
        self.workers: dict[str, Worker] = {}

    def discover(self) -> None:
        for name, types in self.get_service_names_and_types():
            if name.endswith("/evaluate") and "std_srvs/srv/Trigger" in types:
                base = name[: -len("/evaluate")]
                if base not in self.workers:
                    self.workers[base] = Worker(self, base)
                    self.get_logger().info(f"worker {base} discovered")

    def evaluate(self, executor, batch):
        pending = deque(range(len(batch.genomes)))
        results: dict[int, tuple[float, float]] = {}
        attempts = [0] * len(batch.genomes)
        last_discovery, waiting_since = 0.0, time.monotonic()
        while len(results) < len(batch.genomes):
            now = time.monotonic()
            if now - last_discovery > 1.0:
                self.discover()
                last_discovery = now
            alive = [w for w in self.workers.values() if w.alive]
            if not alive:
                if now - waiting_since > self.worker_wait_s:
                    raise RuntimeError(f"no simulator worker answered within {self.worker_wait_s:g} s")
            else:
                waiting_since = now
            for w in alive:
                if w.stage == "idle" and pending and w.set_params.service_is_ready():
                    i = pending.popleft()
                    attempts[i] += 1
                    text = request_text(
                        f"g{batch.generation}-i{i}-a{attempts[i]}",
                        {"name": "bn", "genome": batch.genomes[i].tolist()}, seed=batch.seed,
                        trial_indices=batch.trials, evaluation=batch.evaluation,
                        profile=self.profile, overrides=self.overrides,
                        initial_states=batch.initial_states)
                    req = SetParameters.Request()
                    req.parameters = [Parameter(name=C.PARAM_EVALUATE_REQUEST, value=ParameterValue(
                        type=ParameterType.PARAMETER_STRING, string_value=text))]
                    w.job, w.stage, w.started = i, "setting", now
                    w.future = w.set_params.call_async(req)
                elif w.stage == "setting" and w.future.done():
                    res = w.future.result().results[0]
                    if not res.successful:
                        raise RuntimeError(f"{w.name} refused job {w.job}: {res.reason}")
                    w.stage, w.future = "running", w.trigger.call_async(C.EvaluateSrv.Request())
                elif w.stage == "running" and w.future.done():
                    data = parse_result(w.future.result().message)
                    if not data.get("ok"):
                        raise RuntimeError(f"{w.name} failed job {w.job}: {data.get('reason')}")
                    results[w.job] = fitness_from_steps(data["first_passage_steps"],
                                                        data["step_s"], data["n_steps"])
                    w.stage, w.job, w.future = "idle", None, None
                if w.stage != "idle" and now - w.started > self.job_timeout_s:
                    self.get_logger().warning(f"{w.name} did not answer job {w.job} within "
                                              f"{self.job_timeout_s:g} s: re-sending it to another "
                                              "worker")
                    pending.appendleft(w.job)
                    w.alive, w.stage, w.job = False, "dead", None
            executor.spin_once(timeout_sec=0.005)
        order = range(len(batch.genomes))
        return [results[i][0] for i in order], [results[i][1] for i in order]

    def run(self, executor) -> int:
        evolution = Evolution(self.settings)
        done = self.checkpoint.load()
        digests = resume(evolution, done)
        for rec in evolution.history:
            print(f"generation {rec['generation']}: best t_f = {rec['best_t_f']:.1f} s (from checkpoint)",
                  flush=True)
        while evolution.generation < self.generations:
            t0 = time.monotonic()
            batch = evolution.ask()
            t_f, found = self.evaluate(executor, batch)
            rec = evolution.tell(t_f, found)
            digests.append(batch.digest)
            self.checkpoint.save(evolution, digests)
            feasible = "" if rec["best_feasible"] else " (infeasible: under 20% found)"
            print(f"generation {rec['generation']}: best t_f = {rec['best_t_f']:.1f} s{feasible}, "
                  f"{time.monotonic() - t0:.1f} s wall, "
                  f"{sum(w.alive for w in self.workers.values())} workers", flush=True)
        final = {"best_genome": evolution.best_genome.tolist(),
                 "best_t_f": evolution.history[-1]["best_t_f"] if evolution.history else None}
        print(json.dumps({"result": "done", "generations": evolution.generation,
                          "best_t_f": final["best_t_f"]}), flush=True)
        return 0


def main(args=None):
    rclpy.init(args=args)
    node = None
    try:
        node = GADriverNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        return node.run(executor)
    except ConfigError as exc:
        sys.stderr.write(f"ga_driver: error: {exc}\n")
        return 2
    except RuntimeError as exc:
        sys.stderr.write(f"ga_driver: error: {exc}\n")
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
