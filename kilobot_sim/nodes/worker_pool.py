"""A pool of simulator workers reached through the evaluate protocol (msg_tools.evaluate); its
state machine is protocol.PoolCore, this module its ROS side.

It discovers the workers on the domain (those whose names start with `prefix`, if given, and
whose namespace is `namespace`, if given), sends
each one goal at a time with an id of this pool's own (a fresh random client id and a serial
number), takes only the replies that carry that id and the goal's sha256, and gathers the
results in request order. A goal not acknowledged within resend_s is sent again with the same
id (the worker never runs an id twice). A worker that leaves the graph, or is silent (no
acceptance, progress or result) for job_timeout_s, is dropped and its goal sent to another;
a busy worker is asked again a little later. Requests carry their own seeds, so the results do
not depend on which worker ran what.
"""
from __future__ import annotations

import time
import uuid
from collections import deque

from kilobot_sim.nodes.protocol import PoolCore
from msg_tools import contract as C


class WorkerPool:
    """The pool's state machine (protocol.PoolCore) on this node: a publisher and a
    subscription per discovered worker, the executor spun between its steps."""

    def __init__(self, node, executor, job_timeout_s: float = 120.0, worker_wait_s: float = 120.0,
                 prefix: str = "", resend_s: float = 2.0, gone_s: float = 1.0,
                 namespace: str | None = None):
        self.node, self.executor = node, executor
        self.worker_wait_s = worker_wait_s
        self.prefix = prefix.rstrip("/")
        self.namespace = None if namespace is None else namespace.rstrip("/")
        self.core = PoolCore(f"{node.get_name()}-{uuid.uuid4().hex[:12]}", self._publish,
                             node.get_logger().warning, job_timeout_s, resend_s, gone_s)
        self.pubs: dict[str, object] = {}
        self.subs: dict[str, object] = {}
        self._replies: deque = deque()

    @property
    def alive(self) -> int:
        return self.core.alive

    @property
    def ignored(self) -> int:
        return self.core.ignored

    def discover(self) -> None:
        for name, types in self.node.get_topic_names_and_types():
            if not name.endswith(C.EVALUATE_REQUEST_SUFFIX) or "std_msgs/msg/String" not in types:
                continue
            base = name[: -len(C.EVALUATE_REQUEST_SUFFIX)]
            if self.prefix and not base.startswith(self.prefix):
                continue
            if self.namespace is not None and base.rpartition("/")[0] != self.namespace:
                continue  # a worker of another namespace (another lab's swarm)
            if base not in self.core.workers and self.node.count_subscribers(name) > 0:
                w = self.core.add_worker(base)
                qos = C.evaluate_qos()
                self.pubs[base] = self.node.create_publisher(
                    C.EvaluateRequestMsg, C.evaluate_request_topic(base), qos)
                self.subs[base] = self.node.create_subscription(
                    C.EvaluateReplyMsg, C.evaluate_reply_topic(base),
                    lambda m, w=w: self._replies.append((w, m.data)), qos)
                self.node.get_logger().info(f"worker {base} discovered")

    def _publish(self, w, text: str) -> None:
        self.pubs[w.name].publish(C.EvaluateRequestMsg(data=text))

    def run(self, requests: list[str], on_result=None) -> list[dict]:
        """Results (the `done` replies) of the requests (goal texts), in their order."""
        core = self.core
        core.start(requests, on_result)
        last_discovery, waiting_since = 0.0, time.monotonic()
        try:
            while not core.complete:
                now = time.monotonic()
                if now - last_discovery > 1.0:
                    self.discover()
                    last_discovery = now
                alive = [w for w in core.workers.values() if w.alive]
                if alive:
                    waiting_since = now
                elif now - waiting_since > self.worker_wait_s:
                    raise RuntimeError(f"no simulator worker answered within {self.worker_wait_s:g} s")
                while self._replies:
                    worker, text = self._replies.popleft()
                    core.on_reply(worker, text, time.monotonic())
                for w in alive:
                    core.advance(w, self.pubs[w.name].get_subscription_count() > 0, now)
                self.executor.spin_once(timeout_sec=0.005)
        finally:
            core.cancel_outstanding()
        return core.ordered_results()
