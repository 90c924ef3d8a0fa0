"""A pool of simulator workers reached through the evaluate protocol (msg_tools.evaluate).

It discovers the workers on the domain (those whose names start with `prefix`, if given), sends
each one goal at a time with an id of this pool's own (a fresh random client id and a serial
number), takes only the replies that carry that id and the goal's sha256, and gathers the
results in request order. A goal not acknowledged within resend_s is sent again with the same
id (the worker never runs an id twice). A worker that leaves the graph, or is silent (no
acceptance, progress or result) for job_timeout_s, is dropped and its goal sent to another;
a busy worker is asked again a little later. Requests carry their own seeds, so the results do
not depend on which worker ran what.
"""
from __future__ import annotations

import json
import time
import uuid
from collections import deque

from msg_tools import contract as C
from msg_tools import evaluate as E


class _Worker:
    def __init__(self, pool, name: str):
        node = pool.node
        self.name = name
        qos = C.evaluate_qos()
        self.pub = node.create_publisher(C.EvaluateRequestMsg, C.evaluate_request_topic(name), qos)
        self.sub = node.create_subscription(C.EvaluateReplyMsg, C.evaluate_reply_topic(name),
                                            lambda m: pool._on_reply(self, m), qos)
        self.job = self.id = self.text = self.sha = None
        self.sent = self.heard = self.retry_at = 0.0
        self.accepted, self.alive, self.gone_since = False, True, None


class WorkerPool:
    def __init__(self, node, executor, job_timeout_s: float = 120.0, worker_wait_s: float = 120.0,
                 prefix: str = "", resend_s: float = 2.0, gone_s: float = 1.0):
        self.node, self.executor = node, executor
        self.job_timeout_s, self.worker_wait_s = job_timeout_s, worker_wait_s
        self.prefix = prefix.rstrip("/")
        self.resend_s, self.gone_s = resend_s, gone_s
        self.client = f"{node.get_name()}-{uuid.uuid4().hex[:12]}"
        self.serial = 0
        self.workers: dict[str, _Worker] = {}
        self.ignored = 0  # replies to other clients' ids (or to none of ours): never used
        self._replies: deque = deque()

    @property
    def alive(self) -> int:
        return sum(w.alive for w in self.workers.values())

    def discover(self) -> None:
        for name, types in self.node.get_topic_names_and_types():
            if not name.endswith(C.EVALUATE_REQUEST_SUFFIX) or "std_msgs/msg/String" not in types:
                continue
            base = name[: -len(C.EVALUATE_REQUEST_SUFFIX)]
            if self.prefix and not base.startswith(self.prefix):
                continue
            if base not in self.workers and self.node.count_subscribers(name) > 0:
                self.workers[base] = _Worker(self, base)
                self.node.get_logger().info(f"worker {base} discovered")

    def _on_reply(self, worker: _Worker, msg) -> None:
        self._replies.append((worker, msg.data))

    def run(self, requests: list[str], on_result=None) -> list[dict]:
        """Results (the `done` replies) of the requests (goal texts), in their order."""
        texts = []
        for text in requests:
            data = json.loads(text)
            self.serial += 1
            data["id"] = f"{self.client}/{self.serial}"
            texts.append(json.dumps(data))
        pending = deque(range(len(texts)))
        results: dict[int, dict] = {}
        last_discovery, waiting_since = 0.0, time.monotonic()
        try:
            while len(results) < len(texts):
                now = time.monotonic()
                if now - last_discovery > 1.0:
                    self.discover()
                    last_discovery = now
                alive = [w for w in self.workers.values() if w.alive]
                if alive:
                    waiting_since = now
                elif now - waiting_since > self.worker_wait_s:
                    raise RuntimeError(f"no simulator worker answered within {self.worker_wait_s:g} s")
                while self._replies:
                    worker, text = self._replies.popleft()
                    self._take(worker, text, pending, results, on_result)
                for w in alive:
                    self._advance(w, texts, pending, now)
                self.executor.spin_once(timeout_sec=0.005)
        finally:
            self._cancel_outstanding()
        return [results[i] for i in range(len(texts))]

    def _send(self, w: _Worker, now: float) -> None:
        w.pub.publish(C.EvaluateRequestMsg(data=w.text))
        w.sent = now

    def _advance(self, w: _Worker, texts, pending, now) -> None:
        ready = w.pub.get_subscription_count() > 0
        if w.job is None:
            if pending and ready and now >= w.retry_at:
                w.job = pending.popleft()
                w.text = texts[w.job]
                w.id, w.sha = json.loads(w.text)["id"], E.text_sha256(w.text)
                w.accepted, w.heard = False, now
                self._send(w, now)
            return
        if not ready:
            w.gone_since = w.gone_since or now
            if now - w.gone_since > self.gone_s:
                self._drop(w, pending, "left the ROS graph")
            return
        w.gone_since = None
        if not w.accepted and now - w.sent > self.resend_s:
            self._send(w, now)  # the same id: the worker answers once whatever it hears twice
        if now - w.heard > self.job_timeout_s:
            self._drop(w, pending, f"did not answer job {w.job} within {self.job_timeout_s:g} s")

    def _drop(self, w: _Worker, pending, why: str) -> None:
        self.node.get_logger().warning(f"{w.name} {why}: re-sending its job to another worker")
        pending.appendleft(w.job)
        w.alive, w.job, w.id = False, None, None

    def _take(self, w: _Worker, text: str, pending, results, on_result) -> None:
        data = E.parse_reply(text)
        if data is None or w.id is None or data["id"] != w.id or data.get("request_sha256") != w.sha:
            self.ignored += 1
            return
        status, now = data["status"], time.monotonic()
        w.heard = now
        if status in ("accepted", "progress"):
            w.accepted = True
            return
        job, w.job, w.id = w.job, None, None
        if status == "done":
            results[job] = data
            if on_result is not None:
                on_result(job, data)
        elif status in ("busy", "cancelled"):
            pending.appendleft(job)
            w.retry_at = now + 0.5
        else:
            raise RuntimeError(f"{w.name} {status} job {job}: {data.get('reason')}")

    def _cancel_outstanding(self) -> None:
        for w in self.workers.values():
            if w.job is not None and w.id is not None:
                try:
                    w.pub.publish(C.EvaluateRequestMsg(data=E.cancel_text(w.id)))
                except Exception:  # noqa: BLE001 - the context may be going down
                    pass
                w.job, w.id = None, None
