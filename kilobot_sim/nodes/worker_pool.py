"""A pool of simulator workers reached through their Evaluate actions
(kilobot_interfaces/action/Evaluate, `<worker>/evaluate`); its state machine is
protocol.PoolCore, this module its ROS side.

It discovers the workers on the domain by their action servers (those whose names start with
`prefix`, if given, and whose namespace is `namespace`, if given), sends each one goal at a time
with a request_id of this pool's own (a fresh random client id and a serial number), takes only
the results that carry the sha256 of the goal it sent (msg_tools.contract.evaluate_goal_text),
and gathers them in request order. A goal not acknowledged within resend_s is sent again with
the same request_id (the worker never runs an id twice, and ends every action goal of that id
with its one result). A worker whose server leaves the graph, or that is silent (no acceptance,
feedback or result) for job_timeout_s, is dropped and its goal sent to another; a busy worker
is asked again a little later; when a batch ends (or fails) every goal still out is cancelled.
Requests carry their own seeds, so the results do not depend on which worker ran what.
"""
from __future__ import annotations

import json
import time
import uuid
from collections import deque

from rclpy.action import ActionClient, get_action_names_and_types

from kilobot_sim.nodes.protocol import PoolCore
from msg_tools import contract as C
from msg_tools import evaluate as E

#: how long a stopping pool spins for its cancels to reach the workers (seconds of wall time)
CANCEL_SETTLE_S = 2.0


class _Sent:
    """One action goal sent for a request id: its goal-response future, then its handle."""

    def __init__(self, future):
        self.future, self.handle, self.cancelled = future, None, False


class WorkerPool:
    """The pool's state machine (protocol.PoolCore) on this node: an ActionClient per
    discovered worker, the executor spun between its steps. The action's answers reach the core
    as the replies it knows: the goal's acceptance as accepted, its feedback as progress, its
    result as the final status."""

    def __init__(self, node, executor, job_timeout_s: float = 120.0, worker_wait_s: float = 120.0,
                 prefix: str = "", resend_s: float = 2.0, gone_s: float = 1.0,
                 namespace: str | None = None):
        self.node, self.executor = node, executor
        self.worker_wait_s = worker_wait_s
        self.prefix = prefix.rstrip("/")
        self.namespace = None if namespace is None else namespace.rstrip("/")
        self.action = C.evaluate_action()
        self.core = PoolCore(f"{node.get_name()}-{uuid.uuid4().hex[:12]}", self._send,
                             node.get_logger().warning, job_timeout_s, resend_s, gone_s,
                             digest=lambda text: self._goal(text)[1])
        self.clients: dict[str, ActionClient] = {}
        self._goals: dict[str, tuple] = {}  # goal text -> (Evaluate.Goal, sha256), this batch
        self._sent: dict[str, list[_Sent]] = {}  # request id -> its action goals still out
        self._cancelled: list[_Sent] = []  # cancelled in this batch's end
        self._replies: deque = deque()

    @property
    def alive(self) -> int:
        return self.core.alive

    @property
    def ignored(self) -> int:
        return self.core.ignored

    def discover(self) -> None:
        for name, types in get_action_names_and_types(self.node):
            if not name.endswith(C.ACTION_EVALUATE_SUFFIX) or C.EVALUATE_ACTION_TYPE not in types:
                continue
            base = name[: -len(C.ACTION_EVALUATE_SUFFIX)]
            if self.prefix and not base.startswith(self.prefix):
                continue
            if self.namespace is not None and base.rpartition("/")[0] != self.namespace:
                continue  # a worker of another namespace (another lab's swarm)
            if base not in self.clients:
                # an action's name is on the graph while any client of it is (this one too):
                # a worker is one whose server answers
                self.clients[base] = ActionClient(self.node, self.action, name)
        self._take_ready()

    def _take_ready(self) -> None:
        """Add the workers whose server has come to answer (checked between discoveries: a new
        client matches its server a moment after it is made)."""
        for base, client in self.clients.items():
            if base not in self.core.workers and client.server_is_ready():
                self.core.add_worker(base)
                self.node.get_logger().info(f"worker {base} discovered")

    def _goal(self, text: str) -> tuple:
        """(Evaluate.Goal, the sha256 its worker's result carries) of a goal text with its id."""
        if text not in self._goals:
            request = json.loads(text)
            goal = C.evaluate_goal_msg(request)
            self._goals[text] = goal, E.text_sha256(C.evaluate_goal_text(goal, request["id"]))
        return self._goals[text]

    def _send(self, w, text: str) -> None:
        request = json.loads(text)
        id = request["id"]
        if request.get("op") == "cancel":
            for sent in self._sent.pop(id, ()):
                sent.cancelled = True
                self._cancelled.append(sent)
                if sent.handle is not None:
                    sent.handle.cancel_goal_async()
            return
        goal, sha = self._goal(text)

        def feedback(msg):
            self._replies.append((w, {"id": id, "status": "progress", "request_sha256": sha,
                                      "trials_done": msg.feedback.trials_done,
                                      "trials": msg.feedback.trials}))

        sent = _Sent(self.clients[w.name].send_goal_async(goal, feedback_callback=feedback))
        self._sent.setdefault(id, []).append(sent)
        sent.future.add_done_callback(lambda f: self._goal_answered(w, id, sha, sent))

    def _goal_answered(self, w, id: str, sha: str, sent: _Sent) -> None:
        handle = sent.future.result()
        if not handle.accepted:
            self._replies.append((w, {"id": id, "status": "busy", "request_sha256": sha,
                                      "reason": "the worker rejected the goal"}))
            return
        sent.handle = handle
        if sent.cancelled:  # cancelled before its acceptance came
            handle.cancel_goal_async()
            return
        self._replies.append((w, {"id": id, "status": "accepted", "request_sha256": sha}))
        handle.get_result_async().add_done_callback(lambda f: self._result(w, id, f.result()))

    def _result(self, w, id: str, response) -> None:
        self._sent.pop(id, None)
        reply = C.evaluate_result_fields(response.result)  # its status and the worker's sha256
        self._replies.append((w, {"id": id, **reply}))

    def run(self, requests: list[str], on_result=None) -> list[dict]:
        """Results (the `done` replies) of the requests (goal texts), in their order."""
        core = self.core
        self._goals, self._sent = {}, {}  # a dropped worker's goals of the last batch too
        core.start(requests, on_result)
        last_discovery, waiting_since = 0.0, time.monotonic()
        try:
            while not core.complete:
                now = time.monotonic()
                if now - last_discovery > 1.0:
                    self.discover()
                    last_discovery = now
                elif len(self.clients) > len(core.workers):
                    self._take_ready()
                alive = [w for w in core.workers.values() if w.alive]
                if alive:
                    waiting_since = now
                elif now - waiting_since > self.worker_wait_s:
                    raise RuntimeError(f"no simulator worker answered within {self.worker_wait_s:g} s")
                while self._replies:
                    worker, reply = self._replies.popleft()
                    core.on_answer(worker, reply, time.monotonic())
                for w in alive:
                    core.advance(w, self.clients[w.name].server_is_ready(), now)
                self.executor.spin_once(timeout_sec=0.005)
        finally:
            core.cancel_outstanding()
            self._settle()
        return core.ordered_results()

    def _settle(self) -> None:
        """Spin until every cancelled goal's acceptance has come (and its cancel gone out), for
        at most CANCEL_SETTLE_S: a goal cancelled before the worker answered it is cancelled
        once it does."""
        deadline = time.monotonic() + CANCEL_SETTLE_S
        cancelled, self._cancelled = self._cancelled, []
        try:
            while (any(not s.future.done() for s in cancelled)
                   and time.monotonic() < deadline and self.node.context.ok()):
                self.executor.spin_once(timeout_sec=0.01)
        except Exception:  # noqa: BLE001 - the context may be going down
            pass
