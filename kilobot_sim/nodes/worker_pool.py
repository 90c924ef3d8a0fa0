"""A pool of simulator workers reached through their `evaluate` services.

It discovers every worker on the domain, sends each a request at a time (set the worker's
`evaluate_request` parameter, then call `evaluate`), and gathers the results in request order.
A worker that does not answer within job_timeout_s is dropped and its job re-sent to another.
Requests carry their own seeds, so the results do not depend on which worker ran what.
"""
from __future__ import annotations

import time
from collections import deque

from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters

from msg_tools import contract as C
from msg_tools.evaluate import parse_result


class _Worker:
    def __init__(self, node, name: str):
        self.name = name
        self.set_params = node.create_client(SetParameters, f"{name}/set_parameters")
        self.trigger = node.create_client(C.EvaluateSrv, f"{name}/evaluate")
        self.job, self.future, self.stage, self.started, self.alive = None, None, "idle", 0.0, True


class WorkerPool:
    def __init__(self, node, executor, job_timeout_s: float = 120.0, worker_wait_s: float = 120.0):
        self.node, self.executor = node, executor
        self.job_timeout_s, self.worker_wait_s = job_timeout_s, worker_wait_s
        self.workers: dict[str, _Worker] = {}

    @property
    def alive(self) -> int:
        return sum(w.alive for w in self.workers.values())

    def discover(self) -> None:
        for name, types in self.node.get_service_names_and_types():
            if name.endswith("/evaluate") and "std_srvs/srv/Trigger" in types:
                base = name[: -len("/evaluate")]
                if base not in self.workers:
                    self.workers[base] = _Worker(self.node, base)
                    self.node.get_logger().info(f"worker {base} discovered")

    def run(self, requests: list[str], on_result=None) -> list[dict]:
        """Results (parsed kilobot-evaluate-result/1) of the requests, in their order."""
        pending = deque(range(len(requests)))
        results: dict[int, dict] = {}
        last_discovery, waiting_since = 0.0, time.monotonic()
        while len(results) < len(requests):
            now = time.monotonic()
            if now - last_discovery > 1.0:
                self.discover()
                last_discovery = now
            alive = [w for w in self.workers.values() if w.alive]
            if alive:
                waiting_since = now
            elif now - waiting_since > self.worker_wait_s:
                raise RuntimeError(f"no simulator worker answered within {self.worker_wait_s:g} s")
            for w in alive:
                self._advance(w, requests, pending, results, now, on_result)
            self.executor.spin_once(timeout_sec=0.005)
        return [results[i] for i in range(len(requests))]

    def _advance(self, w, requests, pending, results, now, on_result):
        if w.stage == "idle" and pending and w.set_params.service_is_ready():
            i = pending.popleft()
            req = SetParameters.Request()
            req.parameters = [Parameter(name=C.PARAM_EVALUATE_REQUEST, value=ParameterValue(
                type=ParameterType.PARAMETER_STRING, string_value=requests[i]))]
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
            results[w.job] = data
            if on_result is not None:
                on_result(w.job, data)
            w.stage, w.job, w.future = "idle", None, None
        if w.stage not in ("idle", "dead") and now - w.started > self.job_timeout_s:
            self.node.get_logger().warning(f"{w.name} did not answer job {w.job} within "
                                           f"{self.job_timeout_s:g} s: re-sending it to another "
                                           "worker")
            pending.appendleft(w.job)
            w.alive, w.stage, w.job = False, "dead", None
