"""The evaluate protocol's two state machines (msg_tools.evaluate), without ROS: the worker's
server (`EvaluateServer`) and the client's pool (`PoolCore`). Each takes plain callables to send
a message and, for the pool, reads the time it is given, so that tests drive them with
hand-built strings in milliseconds. The nodes (worker.EvaluateWorker, evaluate_action's server,
worker_pool.WorkerPool) only add publishers, subscriptions, the action, the serving thread,
timers and discovery around them.
"""
from __future__ import annotations

import json
import threading
from collections import OrderedDict, deque
from typing import Callable

from msg_tools import evaluate as E


class EvaluateServer:
    """The server side: goals queue, one runs at a time (on a thread that calls next_job and
    job_ended), every reply carries its goal's id and sha256, and no input raises.

    send(text) publishes a reply; warn(line) logs a refusal. Final replies are kept, up to
    KEEP_FINISHED of them and KEEP_FINISHED_CHARS characters in all (the newest is always kept),
    to answer a re-sent goal or a cancel of a finished one."""

    KEEP_FINISHED = E.KEEP_REPLIES
    KEEP_FINISHED_CHARS = E.MAX_KEPT_REPLY_CHARS

    def __init__(self, send: Callable[[str], None], warn: Callable[[str], None], max_queued: int,
                 max_robot_ticks: int, on_accepted: Callable | None = None):
        self.send, self.warn = send, warn
        #: on_accepted(job, ahead) for each new goal queued (not for a re-sent one)
        self.on_accepted = on_accepted
        self.max_queued, self.max_robot_ticks = max_queued, max_robot_ticks
        self.cond = threading.Condition()
        # one request at a time: two threads of the action server with the same id (a re-sent
        # goal) would both find it new and queue it twice
        self.request_lock = threading.Lock()
        self.queue: deque = deque()
        self.running = None
        self.cancel_running = False
        self.finished: OrderedDict = OrderedDict()
        self.finished_chars = 0
        self.stopping = False
        self.trials_done = 0
        #: while set, every new goal is answered busy with this reason (a lifecycle worker that
        #: is not active); queued and running goals go on, re-sent and cancelled ones are answered
        self.refusing: str | None = None

    # ---- what the client sends ----------------------------------------------------------------
    def on_request(self, text) -> None:
        """Answer one message from a client (a goal, a re-sent goal or a cancel); callable
        from any thread."""
        with self.request_lock:
            self._on_request(text)

    def _on_request(self, text) -> None:
        # the sha256 of whatever text came, so that even a refusal of it can be checked
        sha = E.text_sha256(text) if isinstance(text, str) else ""
        try:
            op, id, data = E.read_envelope(text)
        except E.RequestError as exc:
            self.warn(f"refused a request: {exc}")
            self.send(E.reply_text(exc.id, "refused", sha, reason=str(exc)))
            return
        if op == "cancel":
            self.cancel(id, sha)
            return
        with self.cond:
            known = self.finished.get(id)
            queued = next((j for j in self.queue if j.id == id), None)
            running = self.running if self.running is not None and self.running.id == id else None
        if known is not None:
            if known[0] == sha:
                self.send(known[1])  # a re-sent goal: the stored final reply again
            else:
                self.send(E.reply_text(id, "refused", sha, reason=f"id = {id!r} is not allowed: "
                                       "it was used by another goal"))
            return
        same = queued or running
        if same is not None:
            if same.sha256 == sha:
                self.send(E.reply_text(id, "accepted", sha, queued=0))
            else:
                self.send(E.reply_text(id, "refused", sha, reason=f"id = {id!r} is not allowed: "
                                       "it is in use by another goal"))
            return
        try:
            job = E.parse_job(data, id, sha, self.max_robot_ticks)
        except E.RequestError as exc:
            self.warn(f"refused goal {id!r}: {exc}")
            self.finish(id, sha, E.reply_text(id, "refused", sha, reason=str(exc)))
            return
        with self.cond:
            ahead = len(self.queue) + (self.running is not None)
            busy = self.refusing is not None or len(self.queue) >= self.max_queued
            if not busy:
                # acknowledged before the serving thread can take it (and the engine the CPU)
                self.send(E.reply_text(id, "accepted", sha, queued=ahead))
                self.queue.append(job)
                self.cond.notify()
        if not busy and self.on_accepted is not None:
            self.on_accepted(job, ahead)
        if busy:
            self.send(E.reply_text(id, "busy", sha, reason=self.refusing or f"{ahead} goals are "
                                   f"queued or running (at most {self.max_queued} wait): send it "
                                   "again later"))

    def cancel(self, id: str, sha: str = "") -> None:
        with self.cond:
            job = next((j for j in self.queue if j.id == id), None)
            if job is not None:
                self.queue.remove(job)
            elif self.running is not None and self.running.id == id:
                self.cancel_running = True
                return  # the serving thread answers after its current chunk
            known = self.finished.get(id)
        if job is not None:
            self.finish(id, job.sha256, E.reply_text(id, "cancelled", job.sha256, trials_done=0))
        elif known is not None:
            self.send(known[1])
        else:
            self.send(E.reply_text(id, "refused", sha,
                                   reason=f"id = {id!r}: no such goal to cancel"))

    # ---- what the serving thread does ---------------------------------------------------------
    def next_job(self):
        """The next queued goal, now running (waits for one); None once stopping."""
        with self.cond:
            while not self.queue and not self.stopping:
                self.cond.wait()
            if self.stopping:
                return None
            job = self.running = self.queue.popleft()
            self.cancel_running = False
            self.trials_done = 0
            return job

    def should_stop(self) -> bool:
        """Whether the running goal was cancelled or the worker is stopping."""
        return self.cancel_running or self.stopping

    def progress(self, job, done: int) -> None:
        """Trials done of the running goal (a reply unless it is the last chunk: the result
        says that)."""
        self.trials_done = done
        if done < job.trials.size:
            self._send_progress(job)

    def heartbeat(self) -> None:
        """A progress reply for the running goal: clients time out on silence, not on a long
        engine call."""
        job = self.running
        if job is not None:
            self._send_progress(job)

    def _send_progress(self, job) -> None:
        self.send(E.reply_text(job.id, "progress", job.sha256, trials_done=self.trials_done,
                               trials=int(job.trials.size)))

    def job_ended(self, job, text: str) -> None:
        with self.cond:
            self.running = None
        self.finish(job.id, job.sha256, text)

    def finish(self, id: str, sha: str, text: str) -> None:
        """Keep a final reply (dropping the oldest beyond the caps) and send it."""
        with self.cond:
            old = self.finished.pop(id, None)
            if old is not None:
                self.finished_chars -= len(old[1])
            self.finished[id] = (sha, text)
            self.finished_chars += len(text)
            while len(self.finished) > 1 and (len(self.finished) > self.KEEP_FINISHED
                                               or self.finished_chars > self.KEEP_FINISHED_CHARS):
                self.finished_chars -= len(self.finished.popitem(last=False)[1][1])
        self.send(text)

    def stop(self) -> None:
        with self.cond:
            self.stopping = True
            self.cond.notify_all()


class PoolWorker:
    """What a pool knows of one worker: the goal it holds (by request index), that goal's id,
    text and sha256, when it was sent and last heard from."""

    def __init__(self, name: str):
        self.name = name
        self.job = self.id = self.text = self.sha = None
        self.sent = self.heard = self.retry_at = 0.0
        self.accepted, self.alive, self.gone_since = False, True, None


class PoolCore:
    """The client side: one goal at a time per worker, with ids of this client's own; only the
    replies that carry a goal's id and sha256 count; results in request order.

    A goal not acknowledged within resend_s is sent again with the same id (the worker never
    runs an id twice). A worker that leaves the graph for gone_s, or is silent (no acceptance,
    progress or result) for job_timeout_s, is dropped and its goal goes to another; a busy
    worker is asked again half a second later. send(worker, text) sends a goal or a cancel to a
    worker; warn(line) logs a dropped worker; digest(text) is the sha256 a worker's replies to
    that goal text carry (the transport's: the Evaluate action's is that of the goal as the worker
    reads it, msg_tools.contract.evaluate_goal_text). The caller gives the time (`now`) and
    whether each worker can be reached (`ready`)."""

    def __init__(self, client: str, send: Callable[[PoolWorker, str], None],
                 warn: Callable[[str], None], job_timeout_s: float = 120.0,
                 resend_s: float = 2.0, gone_s: float = 1.0,
                 digest: Callable[[str], str] = E.text_sha256):
        self.client, self.send, self.warn, self.digest = client, send, warn, digest
        self.job_timeout_s, self.resend_s, self.gone_s = job_timeout_s, resend_s, gone_s
        self.serial = 0
        self.workers: dict[str, PoolWorker] = {}
        self.ignored = 0  # replies to other clients' ids (or to none of ours): never used
        self.texts: list[str] = []
        self.pending: deque = deque()
        self.results: dict[int, dict] = {}
        self.on_result = None

    @property
    def alive(self) -> int:
        return sum(w.alive for w in self.workers.values())

    def add_worker(self, name: str) -> PoolWorker:
        w = self.workers[name] = PoolWorker(name)
        return w

    def start(self, requests: list[str], on_result=None) -> None:
        """Take a batch of goal texts, each given an id of this client's own."""
        self.texts = []
        for text in requests:
            data = json.loads(text)
            self.serial += 1
            data["id"] = f"{self.client}/{self.serial}"
            self.texts.append(json.dumps(data))
        self.pending = deque(range(len(self.texts)))
        self.results = {}
        self.on_result = on_result

    @property
    def complete(self) -> bool:
        return len(self.results) == len(self.texts)

    def ordered_results(self) -> list[dict]:
        return [self.results[i] for i in range(len(self.texts))]

    def advance(self, w: PoolWorker, ready: bool, now: float) -> None:
        """Give worker w a goal, re-send an unacknowledged one, or drop it."""
        if not w.alive:
            return
        if w.job is None:
            if self.pending and ready and now >= w.retry_at:
                w.job = self.pending.popleft()
                w.text = self.texts[w.job]
                w.id, w.sha = json.loads(w.text)["id"], self.digest(w.text)
                w.accepted, w.heard = False, now
                self._send(w, now)
            return
        if not ready:
            w.gone_since = w.gone_since or now
            if now - w.gone_since > self.gone_s:
                self._drop(w, "left the ROS graph")
            return
        w.gone_since = None
        if not w.accepted and now - w.sent > self.resend_s:
            self._send(w, now)  # the same id: the worker answers once whatever it hears twice
        if now - w.heard > self.job_timeout_s:
            self._drop(w, f"did not answer job {w.job} within {self.job_timeout_s:g} s")

    def on_reply(self, w: PoolWorker, text: str, now: float) -> None:
        """A reply text heard from worker w (see on_answer)."""
        self.on_answer(w, E.parse_reply(text), now)

    def on_answer(self, w: PoolWorker, data: dict | None, now: float) -> None:
        """A reply from worker w, as a dict (id, status, request_sha256 and the status's fields;
        None for one that could not be read): a RuntimeError if the worker refused or failed one
        of this client's goals."""
        if data is None or w.id is None or data["id"] != w.id or data.get("request_sha256") != w.sha:
            self.ignored += 1
            return
        status = data["status"]
        w.heard = now
        if status in ("accepted", "progress"):
            w.accepted = True
            return
        job, w.job, w.id = w.job, None, None
        if status == "done":
            self.results[job] = data
            if self.on_result is not None:
                self.on_result(job, data)
        elif status in ("busy", "cancelled"):
            self.pending.appendleft(job)
            w.retry_at = now + 0.5
        else:
            raise RuntimeError(f"{w.name} {status} job {job}: {data.get('reason')}")

    def cancel_outstanding(self) -> None:
        """Cancel every goal a worker still holds (the batch ended or failed)."""
        for w in self.workers.values():
            if w.job is not None and w.id is not None:
                try:
                    self.send(w, E.cancel_text(w.id))
                except Exception:  # noqa: BLE001 - the context may be going down
                    pass
                w.job, w.id = None, None

    def _send(self, w: PoolWorker, now: float) -> None:
        self.send(w, w.text)
        w.sent = now

    def _drop(self, w: PoolWorker, why: str) -> None:
        self.warn(f"{w.name} {why}: re-sending its job to another worker")
        self.pending.appendleft(w.job)
        w.alive, w.job, w.id = False, None, None
