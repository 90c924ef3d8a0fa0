"""Per-robot controller node (LMCRW or Boolean network): answers each tick with a motor command.

One node per robot, named kilobot_<i>. It runs the same controller kernels as the batch engine on
the robot's own stream, keyed by the (seed, evaluation, trial) that each tick carries, so the
distributed run reproduces the engine's trials.

  ros2 run kilobot_swarm controller --ros-args -p robot_id:=3 -p controller:=lmcrw -p rho:=0.75
  ros2 run kilobot_swarm controller --robots 0-9 --ros-args -p controller:=rbn -p nodes:=20
The second form hosts many robots in one process, on one executor, with the same class.
"""
from __future__ import annotations

import sys

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from kilobot_controllers.kernels import STOP
from kilobot_controllers.specs import RobotController, network_file_spec, spec_from_dict
from kilobot_sim.config import (DEFAULT_PROFILE, PROFILES, SEED_MAX, ConfigError, check_int,
                                load_profile)
from kilobot_sim.nodes.lockstep import TickAnswers, TickError
from msg_tools import contract as C


def spec_from_parameters(node: Node):
    def p(name, default, description, lo=None, hi=None, choices=None):
        return C.declare_read_only(node, name, default, description, lo, hi, choices)

    # fold "" (the default): a network file keeps its own reduction, anything else is pairwise
    fold = p("fold", "", "gate reduction of a network (empty: a network file keeps its own)",
             choices=("", "pairwise", "left"))
    controller = {"name": p("controller", "lmcrw", "controller kind",
                            choices=("lmcrw", "bn", "rbn")),
                  "fold": fold or "pairwise",
                  "rho": p("rho", 0.75, "LMCRW turn concentration, 0 <= rho < 1", 0.0, 1.0),
                  "alpha": p("alpha", 1.8, "LMCRW stability index, 0 < alpha <= 2", 0.0, 2.0),
                  "genome": list(p("genome", [0], "BN genome (controller bn, no network_file)")),
                  "nodes": p("nodes", 20, "RBN size N (controller rbn)", 2, 60),
                  "network_seed": p("network_seed", 0, "RBN generator seed", 0, SEED_MAX)}
    network_file = p("network_file", "", "network JSON file (controller bn)")
    if controller["name"] == "bn" and network_file:
        return network_file_spec(network_file, fold)
    return spec_from_dict(controller)


class ControllerNode(Node):
    """One robot. With subscribe_ticks=False the ticks come from a TickFanOut of its process."""

    def __init__(self, robot_id: int | None = None, subscribe_ticks: bool = True, **kwargs):
        name = C.robot_name(robot_id) if robot_id is not None else "kilobot_controller"
        # its parameter services are ParameterServices', on a helper node off the tick's
        # executor (main() starts them); every parameter but use_sim_time is read-only (each
        # one changes the robot's commands); use_sim_time is unused: the node has no timer
        # and its stamps are the ticks' simulated times
        kwargs.setdefault("start_parameter_services", False)
        super().__init__(name, **kwargs)
        declared = C.declare_read_only(self, "robot_id", -1 if robot_id is None else robot_id,
                                       "this robot's index (kilobot_<i>)")
        self.robot = robot_id if robot_id is not None else declared
        check_int("robot_id", self.robot, 0, allowed="an integer >= 0 (set -p robot_id:=N)")
        profile = C.declare_read_only(self, "profile", DEFAULT_PROFILE, "world profile",
                                      choices=PROFILES)
        self.cfg = load_profile(profile)
        self.spec = spec_from_parameters(self)
        # a re-sent tick (the simulator's reply was late) gets the same command again
        self.answers = TickAnswers(lambda seed, evaluation, trial: RobotController(
            self.spec, self.cfg, seed, evaluation, trial, self.robot))
        self._commands = {}
        qos = C.reliable_qos()
        self.cmd_pub = self.create_publisher(C.CmdMsg, C.cmd_vel_topic(self.robot), qos,
                                             event_callbacks=C.quiet_publisher())
        if subscribe_ticks:
            self.create_subscription(C.TickMsg, C.TOPIC_TICK, self.on_tick, qos,
                                     event_callbacks=C.quiet_subscription())
        # load the kernels now, not on the first tick (which has a reply deadline)
        RobotController(self.spec, self.cfg, 0, 0, 0, self.robot).mode_at(0)

    def on_tick(self, msg):
        seed, evaluation, trial, step = C.tick_fields(msg)
        if trial == C.PING_TRIAL:
            answer = C.mode_to_twist(STOP, 0, self.cfg, self.robot)
            answer.header.frame_id = C.PING_FRAME
            self.cmd_pub.publish(answer)
            return
        try:
            mode = self.answers.answer((seed, evaluation, trial), step)
        except TickError as exc:
            self.get_logger().error(str(exc))
            return
        msg = self._commands.get(mode)
        if msg is None:  # one message per mode, re-stamped each tick (publish copies it out)
            msg = self._commands[mode] = C.mode_to_twist(mode, step, self.cfg, self.robot)
        msg.header.stamp = C.step_to_time(step, self.cfg.step_s)
        self.cmd_pub.publish(msg)


class TickFanOut:
    """One tick subscription for all the robots of a process: each tick reaches every robot node
    of the process in turn, as their own subscriptions would deliver it, with one DDS reader."""

    def __init__(self, host: Node, robots: list[ControllerNode]):
        self.robots = robots
        host.create_subscription(C.TickMsg, C.TOPIC_TICK, self.on_tick, C.reliable_qos(),
                                 event_callbacks=C.quiet_subscription())

    def on_tick(self, msg):
        for robot in self.robots:
            robot.on_tick(msg)


class ParameterServices:
    """The parameter services of a process's robot nodes (`ros2 param get /kilobot_3 rho`), on
    a helper node that a thread of its own spins. On the robots' own executor they would join
    every tick's wait: 7 services a robot doubled an executor round with 20 robots in one
    process (3.7 to 7.5 ms on the loaded 2-core VM). rclpy's own ParameterService answers each
    call, on the robot's parameters, under the robot's name (/<namespace>/kilobot_<i>/...)."""

    class _Named:
        """A robot node as ParameterService sees it: its services are the helper's."""

        def __init__(self, robot: Node, helper: Node):
            self._robot, self._helper = robot, helper

        def get_name(self) -> str:
            return self._robot.get_fully_qualified_name()

        def create_service(self, *args, **kwargs):
            return self._helper.create_service(*args, **kwargs)

        def __getattr__(self, name):
            return getattr(self._robot, name)

    def __init__(self, robots: list[Node]):
        from rclpy.parameter_service import ParameterService

        from kilobot_sim.nodes import spin_in_background

        context = robots[0].context
        self.node = Node(robots[0].get_name() + "_parameters", context=context,
                         start_parameter_services=False, enable_rosout=False)
        self._named = [self._Named(r, self.node) for r in robots]  # ParameterService's weakrefs
        for named in self._named:
            ParameterService(named)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.thread = spin_in_background(self.executor, "parameters")

    def destroy(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


def parse_robots(text: str) -> list[int]:
    """'3', '0-9' or '0,2,5-7'."""
    robots = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        try:
            a, b = int(lo), int(hi or lo)
        except ValueError:
            raise ConfigError("robots", text, "robot ids like 3, 0-9 or 0,2,5-7") from None
        if a < 0 or b < a:
            raise ConfigError("robots", text, "robot ids like 3, 0-9 or 0,2,5-7")
        robots.extend(range(a, b + 1))
    return robots


def main(args=None):
    from kilobot_sim.nodes import run_node

    def robots_option(parser):
        parser.add_argument("--robots", help="host these robots in one process, e.g. 0-9 or "
                            "0,2,5-7 (default: one robot, -p robot_id:=N)")

    def body(opts, cleanup):
        nodes = []
        if opts.robots:
            for i in parse_robots(opts.robots):
                nodes.append(ControllerNode(i, subscribe_ticks=False))
                cleanup.append(nodes[-1].destroy_node)
            TickFanOut(nodes[0], nodes)
        else:
            nodes.append(ControllerNode())
            cleanup.append(nodes[-1].destroy_node)
        services = ParameterServices(nodes)
        cleanup.append(services.destroy)  # before the robots' nodes (cleanup runs last to first)
        executor = SingleThreadedExecutor()
        for n in nodes:
            executor.add_node(n)
        executor.spin()

    return run_node("controller", "kilobot_swarm controller node: one robot's LMCRW or BN "
                    "controller (kilobot_<robot_id>), or many with --robots", body, args,
                    robots_option)

if __name__ == "__main__":
    sys.exit(main())
