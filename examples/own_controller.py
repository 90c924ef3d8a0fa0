"""Bring your own controller: a minimal node that drives kilobot_swarm robots through the contract.

It knows nothing of the project's controllers: it subscribes to the simulator's tick (a
kilobot_interfaces/Tick: seed, evaluation, trial, step) and answers each one with a cmd_vel per
robot (the tick's step in the stamp), as msg_tools/contract.py specifies. Its rule is
deliberately simple: go straight for STRAIGHT_TICKS ticks, then pivot left for TURN_TICKS ticks,
each robot starting its cycle `robot` ticks later than robot 0.

  python examples/own_controller.py --robots 20          # then start a simulator:
  ros2 run kilobot_swarm simulator --ros-args -p trial_length_s:=60.0

A trial it drives is reproducible: the simulator steps the same world for the same commands.
"""
from __future__ import annotations

import argparse
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from kilobot_controllers.kernels import LEFT, STOP, STRAIGHT
from kilobot_sim.config import DEFAULT_PROFILE, load_profile
from msg_tools import contract as C

STRAIGHT_TICKS = 96
TURN_TICKS = 40


def mode_at(step: int, robot: int) -> int:
    """The motor mode of a robot at a step: the whole controller."""
    phase = (step + robot) % (STRAIGHT_TICKS + TURN_TICKS)
    return STRAIGHT if phase < STRAIGHT_TICKS else LEFT


class OwnController(Node):
    """Every robot of the swarm in one node: one tick subscription, one cmd_vel per robot."""

    def __init__(self, robots: int, profile: str):
        super().__init__("own_controller")
        self.cfg = load_profile(profile)  # only for the speeds the Twist carries
        qos = C.reliable_qos()
        self.pubs = [self.create_publisher(C.CmdMsg, C.cmd_vel_topic(r), qos)
                     for r in range(robots)]
        self.create_subscription(C.TickMsg, C.TOPIC_TICK, self.on_tick, qos)

    def on_tick(self, msg):
        _, _, trial, step = C.tick_fields(msg)
        for robot, pub in enumerate(self.pubs):
            if trial == C.PING_TRIAL:  # the simulator's readiness ping: answer once per robot
                answer = C.mode_to_twist(STOP, 0, self.cfg, robot)
                answer.header.frame_id = C.PING_FRAME
            else:
                answer = C.mode_to_twist(mode_at(step, robot), step, self.cfg, robot)
            pub.publish(answer)


def main(args=None):
    argv = sys.argv if args is None else args
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--robots", type=int, default=20, help="robots to drive (0 .. N-1)")
    parser.add_argument("--profile", default=DEFAULT_PROFILE, help="the simulator's profile")
    opts = parser.parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    node = None
    try:
        node = OwnController(opts.robots, opts.profile)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
