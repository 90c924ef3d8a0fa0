"""What the managed nodes (the simulator and the worker) share: rclpy.lifecycle's state machine,
so `ros2 lifecycle get/set/list/nodes` and launch's state-transition events drive them.

  unconfigured --configure--> inactive --activate--> active --deactivate--> inactive
  inactive --cleanup--> unconfigured;  any of them --shutdown--> finalized

- configure: reads and checks the parameters, loads what the node needs and creates its topics
  and servers (configure_node). A bad value fails the transition: its one-line ConfigError is in
  the log, and the node stays unconfigured, answering the lifecycle and parameter services.
- activate / deactivate: the node's work starts and pauses (on_active); what is running when
  it is deactivated ends first (a trial, a goal).
- cleanup: destroys what configure created (release); refused while something still runs.
- shutdown: the node's main loop ends and the process exits as after a stop (0).

The read-only parameter `autostart` (default true) keeps `ros2 run` and every direct caller as
before lifecycle: the node configures and activates itself (start), and a bad value is one line
on stderr and exit 2. The launch files and `kilobot-swarm launch` start the nodes with
autostart:=false and drive the transitions.
"""
from __future__ import annotations

import time
import traceback

from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

from kilobot_sim.config import ConfigError
from msg_tools import contract as C

#: wall seconds of one executor round while a managed node waits for a transition
WAIT_S = 0.25
#: the most wall seconds configure waits for its transition-event readers to be discovered
LISTENERS_WAIT_S = 10.0


class ManagedNode(LifecycleNode):
    """A lifecycle node whose subclass fills in configure_node (raises ConfigError for a bad
    value), release (undoes configure_node, also a partial one), on_active(active) and, where
    work may be under way, in_use() -> a reason that refuses cleanup, or None."""

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        self.autostart = C.declare_read_only(
            self, "autostart", True, "configure and activate at start (false: wait for the "
            "lifecycle transitions: ros2 lifecycle set, a launch file's events)")
        self.transition_listeners = C.declare_read_only(
            self, "transition_listeners", 0, "readers of this node's transition events to "
            "discover before configure ends (a launch that activates the node once it is "
            "inactive: an event sent before the reader is matched never reaches it)", 0, 100)
        self.active = self.finalized = False
        self.config_error: Exception | None = None
        self.starting = False  # inside start(): its transitions log nothing (the node did not)

    # ---- what a subclass fills in ----------------------------------------------------------------
    def configure_node(self) -> None:
        raise NotImplementedError

    def release(self) -> None:
        raise NotImplementedError

    def on_active(self, active: bool) -> None:
        pass

    def in_use(self) -> str | None:
        return None

    # ---- the transitions ---------------------------------------------------------------------
    def on_configure(self, state) -> TransitionCallbackReturn:
        self.config_error = None
        self._await_transition_listeners()
        try:
            self.configure_node()
        except Exception as exc:  # noqa: BLE001 - rclpy would swallow it without a word
            self.config_error = exc
            self.release()
            if not self.starting:  # at autostart, start() raises it: main() says it once
                why = exc if isinstance(exc, ConfigError) else traceback.format_exc()
                self.get_logger().error(f"configure failed: {why}")
            return TransitionCallbackReturn.FAILURE
        if not self.starting:
            self.get_logger().info("configured (inactive): activate to start")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        return self._switch(True, "active")

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        return self._switch(False, "inactive: what runs now ends first")

    def _switch(self, active: bool, line: str) -> TransitionCallbackReturn:
        self.active = active
        self.on_active(active)
        if not self.starting:  # autostart's own activation logs nothing
            self.get_logger().info(line)
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        busy = self.in_use()
        if busy:
            self.get_logger().warning(f"cleanup refused: {busy}")
            return TransitionCallbackReturn.FAILURE
        self.release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        if self.active:
            self.on_active(False)
        self.active, self.finalized = False, True
        self.get_logger().info("shutting down")
        return TransitionCallbackReturn.SUCCESS

    def _await_transition_listeners(self) -> None:
        """Until the graph shows transition_listeners readers of this node's transition events
        (at most LISTENERS_WAIT_S): a launch's OnStateTransition then hears that configure
        ended. Inside a transition callback no executor may spin: the graph is polled."""
        topic = self.get_fully_qualified_name() + C.TOPIC_TRANSITION_EVENT_SUFFIX
        deadline = time.monotonic() + LISTENERS_WAIT_S
        while self.count_subscribers(topic) < self.transition_listeners:
            if time.monotonic() > deadline:
                self.get_logger().warning(f"{self.transition_listeners} readers of {topic} "
                                          f"not discovered within {LISTENERS_WAIT_S:g} s")
                return
            time.sleep(0.01)  # a poll of the graph, not a wait for a fixed time

    # ---- for main() ------------------------------------------------------------------------------
    def start(self) -> None:
        """With autostart, at the end of a subclass's constructor: configure (a failure raises
        its error, as a node's constructor did before lifecycle: one line and exit 2 in
        run_node) and activate."""
        if not self.autostart:
            return
        self.starting = True
        try:
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise self.config_error
            self.trigger_activate()
        finally:
            self.starting = False

    def spin_until_active(self, executor) -> bool:
        """Serve the node's services until it is active (True) or finalized (False)."""
        while not self.active:
            if self.finalized:
                return False
            self.spin_round(executor, WAIT_S)
        return True

    def spin_until_finalized(self, executor) -> None:
        while not self.finalized:
            self.spin_round(executor, WAIT_S)

    def spin_round(self, executor, timeout_s: float) -> None:
        """One executor round; a shut-down context (Ctrl-C, SIGTERM) is a clean stop."""
        if not self.context.ok():
            raise ExternalShutdownException()
        executor.spin_once(timeout_sec=timeout_s)
