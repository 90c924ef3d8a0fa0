"""The lockstep barrier's intake: the robots' cmd_vel subscriptions, handed to the simulator one
message at a time through poll(timeout_s).

Two ways, one behaviour (a test runs a lockstep trial through each and compares it with the
batch engine):
- `WaitSetGate` (the default) waits once on all subscriptions and takes their messages straight
  from the handles, with no executor round per message. It uses rclpy internals
  (`rclpy.impl.implementation_singleton`, subscription handles), the only code of this package
  that does; an rclpy that changes them breaks only this class.
- `ExecutorGate` uses the public API only: subscriptions with callbacks, spun by an executor of
  its own. It is slower with many robots (one executor round per message). Select it with the
  simulator's `public_command_gate:=true`, or fall back to it if the internals are missing.
Both keep their subscriptions on a helper node that no other executor spins.
"""
from __future__ import annotations

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from msg_tools import contract as C


def _helper_node(node: Node) -> Node:
    # not the process's --ros-args: a `-r __node:=...` (launch_ros names a lifecycle node so)
    # would give it the simulator's own name
    return Node(node.get_name() + "_commands", namespace=node.get_namespace(),
                context=node.context, use_global_arguments=False,
                start_parameter_services=False, enable_rosout=False)


class WaitSetGate:
    def __init__(self, node: Node, robots: int, on_cmd):
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        self.node = _helper_node(node)
        qos = C.reliable_qos()
        self.subs = [self.node.create_subscription(C.CmdMsg, C.cmd_vel_topic(r), lambda m: None,
                                                   qos, event_callbacks=C.quiet_subscription())
                     for r in range(robots)]
        self.on_cmd = on_cmd
        try:
            self.wait_set = _rclpy.WaitSet(len(self.subs), 0, 0, 0, 0, 0, node.context.handle)
        except Exception:
            self.node.destroy_node()
            raise

    def _drain(self) -> int:
        taken = 0
        for robot, sub in enumerate(self.subs):
            with sub.handle:
                while True:
                    got = sub.handle.take_message(C.CmdMsg, False)
                    if got is None:
                        break
                    self.on_cmd(robot, got[0])
                    taken += 1
        return taken

    def poll(self, timeout_s: float) -> int:
        """Hand every waiting command to on_cmd; wait up to timeout_s if none is waiting."""
        taken = self._drain()
        if taken or timeout_s <= 0:
            return taken
        self.wait_set.clear_entities()
        for sub in self.subs:
            with sub.handle:
                self.wait_set.add_subscription(sub.handle)
        self.wait_set.wait(int(timeout_s * 1e9))
        return self._drain()

    def destroy(self):
        self.node.destroy_node()


class ExecutorGate:
    def __init__(self, node: Node, robots: int, on_cmd):
        self.node = _helper_node(node)
        self.taken = 0
        qos = C.reliable_qos()

        def take(robot):
            def callback(msg):
                on_cmd(robot, msg)
                self.taken += 1
            return callback

        self.subs = [self.node.create_subscription(C.CmdMsg, C.cmd_vel_topic(r), take(r), qos,
                                                   event_callbacks=C.quiet_subscription())
                     for r in range(robots)]
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(self.node)

    def poll(self, timeout_s: float) -> int:
        """Hand every waiting command to on_cmd; wait up to timeout_s if none is waiting."""
        before = self.taken
        self.executor.spin_once(timeout_sec=max(timeout_s, 0.0))
        while True:  # the rest of what is waiting, without waiting again
            count = self.taken
            self.executor.spin_once(timeout_sec=0.0)
            if self.taken == count:
                break
        return self.taken - before

    def destroy(self):
        self.executor.remove_node(self.node)
        self.executor.shutdown(timeout_sec=0)
        self.node.destroy_node()


def command_gate(node: Node, robots: int, on_cmd, public: bool = False):
    """The barrier's intake: WaitSetGate, or ExecutorGate if asked for or if this rclpy lacks
    the internals WaitSetGate reads."""
    if not public:
        try:
            return WaitSetGate(node, robots, on_cmd)
        except (ImportError, AttributeError, TypeError) as exc:
            node.get_logger().warning(f"rclpy internals unavailable ({exc}): the command gate "
                                      "uses the public API")
    return ExecutorGate(node, robots, on_cmd)
