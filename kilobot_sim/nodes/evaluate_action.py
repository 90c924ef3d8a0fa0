"""The Evaluate action (kilobot_interfaces/action/Evaluate): a worker's one way in for goals,
served by protocol.EvaluateServer, which speaks the texts of msg_tools.evaluate inside the worker
(none of them goes on the wire).

A typed goal becomes the string protocol's goal (msg_tools.contract.evaluate_goal_request, with
the goal's request_id, or one made of the action's goal id) and goes through the same checks,
queue, busy bound, cost bound, cancel and re-send; the server's replies to that id become the
goal's feedback (progress) and its result (the final reply: done succeeds, cancelled is
canceled, refused, busy and failed abort, with the reason in the result; every result carries
the sha256 of the goal's text, msg_tools.contract.evaluate_goal_text, for the client to check).
A goal re-sent with a request_id the server holds (a client that heard no answer in time sends
it again) is one goal on the server: it runs once, and every action goal of that id ends with
its one result. `ros2 action
send_goal <worker>/evaluate kilobot_interfaces/action/Evaluate "{...}"` works from the CLI.
"""
from __future__ import annotations

import threading

from rclpy.action import ActionServer, CancelResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.logging import LoggingSeverity
from rclpy.node import Node

from kilobot_sim.nodes import spin_in_background
from msg_tools import contract as C
from msg_tools import evaluate as E


#: how often a waiting goal checks for a cancel request and a stopped worker (seconds of wall time)
CANCEL_POLL_S = 0.1


class EvaluateActionServer:
    """The action `<worker>/evaluate` for the worker node `node`, its goals served by `server`
    (an EvaluateServer whose send this becomes: each reply reaches the goals of its id).

    It lives on a node of its own (`<worker>_action`, in the worker's namespace) spun by an
    executor on its own threads: a goal's execute callback waits for its final reply there,
    without holding the worker's executor (an awaiting coroutine would busy-poll it). Threads:
    one per goal the server can hold (max_queued + the running one), two for cancels and the
    action's services."""

    def __init__(self, node, server, max_queued: int):
        self.server = server
        self.action = C.evaluate_action()
        self.lock = threading.Lock()
        self.ending = threading.Event()  # the process is stopping (destroy(release=False))
        # id -> the action goals of that id (a re-sent goal is a second one), each
        # [goal handle, final reply or None, Event, sha256 of its text]
        self.goals: dict[str, list[list]] = {}
        server.send = self._route  # the server's replies go to their goals, and nowhere else
        worker = node.get_fully_qualified_name()
        # not the process's --ros-args: a `-r __node:=worker_1` would name this node too, and its
        # parameter services would answer beside the worker's
        self.node = Node(node.get_name() + "_action", namespace=node.get_namespace(),
                         context=node.context, use_global_arguments=False,
                         start_parameter_services=False)
        self.log = self.node.get_logger()
        self.server_handle = ActionServer(self.node, self.action, C.evaluate_action_name(worker),
                                          self._execute, cancel_callback=self._cancel,
                                          callback_group=ReentrantCallbackGroup())
        self.executor = MultiThreadedExecutor(num_threads=max_queued + 3, context=node.context)
        self.executor.add_node(self.node)
        self.thread = spin_in_background(self.executor, "evaluate-action")

    def _route(self, text: str) -> None:
        reply = E.parse_reply(text)
        if reply is None:
            return
        with self.lock:
            helds = list(self.goals.get(reply["id"], ()))
        for held in helds:
            handle, _, ended, sha = held
            if reply.get("request_sha256") != sha:
                continue  # another goal's answer under this id (one refused for reusing it)
            if reply["status"] == "progress":
                handle.publish_feedback(self.action.Feedback(trials_done=reply["trials_done"],
                                                             trials=reply["trials"]))
            elif reply["status"] in E.FINAL and not ended.is_set():
                held[1] = reply
                ended.set()

    def _execute(self, handle):
        key = bytes(handle.goal_id.uuid)
        id = handle.request.request_id or "action-" + key.hex()
        text = C.evaluate_goal_text(handle.request, id)
        held = [handle, None, threading.Event(), E.text_sha256(text)]
        with self.lock:
            self.goals.setdefault(id, []).append(held)
        try:
            self.log.info(f"goal {id!r} received")
            # a re-sent id the server holds: its current status (accepted, or the stored final
            # reply, which ends this goal too), never a second run
            self.server.on_request(text)
            cancel_sent = False
            while not held[2].wait(CANCEL_POLL_S):
                if self.ending.is_set() or not self.node.context.ok():
                    # the process is stopping: end without touching the handles (destroy says
                    # why); rclpy then aborts the unended goal itself (an error inside its task
                    # where the context is gone, which nothing prints), without its warning
                    # (the logger of rclpy's server)
                    self.log.get_child("action_server").set_level(LoggingSeverity.ERROR)
                    return self.action.Result(status="failed", reason="the worker stopped")
                if handle.is_cancel_requested and not cancel_sent:
                    # the goal is canceling now: its cancelled reply (at once for a queued goal,
                    # after the running chunk otherwise) ends it as canceled
                    self.server.cancel(id)
                    cancel_sent = True
        finally:
            with self.lock:
                same = [h for h in self.goals.get(id, ()) if h is not held]
                if same:
                    self.goals[id] = same
                else:
                    self.goals.pop(id, None)
        reply = held[1]
        status = reply["status"]
        if status == "done":
            handle.succeed()
        elif status == "cancelled" and handle.is_cancel_requested:
            handle.canceled()
        else:
            handle.abort()
        self.log.info(f"goal {id!r} {status}")
        return C.evaluate_result_msg(reply)

    def _cancel(self, handle) -> CancelResponse:
        """Accept a cancel of any goal the action holds (rclpy offers none that has ended): its
        execute callback passes it on once the goal is canceling, even one whose callback has
        not started yet (a cancel sent right after the acceptance)."""
        return CancelResponse.ACCEPT

    def destroy(self, release: bool) -> None:
        """Stop serving. release (a lifecycle cleanup, refused while a goal is held): the
        action's handles and node are destroyed. Not release (the process is stopping): they are
        left to the process's end, because rclpy 7.1's Executor.shutdown does not wait for the
        callbacks in flight (it tests the flag it has just set), and this executor's threads may
        still be ending goals on them (status, result): destroying them under those calls crashed
        a worker with SIGSEGV on SIGINT in CI. Whether the context is down yet says nothing here
        (rclpy shuts it down on a thread of its own after a signal, and never on SIGHUP)."""
        if not release:
            self.ending.set()
        self.executor.shutdown(timeout_sec=1.0)
        if not release:
            return
        self.thread.join(timeout=2.0)
        self.server_handle.destroy()
        self.node.destroy_node()
