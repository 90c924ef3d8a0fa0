"""Lockstep trials: the evaluator, the controller processes and the simulator.

  ros2 launch kilobot_swarm swarm.launch.py robots:=20 controller:=lmcrw trial_length_s:=60
  ros2 launch kilobot_swarm swarm.launch.py namespace:=/arena_a seed:=2

The same arguments and nodes as `kilobot-swarm launch swarm` (kilobot_sim/nodes/launcher.py).
Every node loads params_file (config/nodes.yaml by default) and then the arguments, which win.
The launch ends when the simulator has run its trials.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from kilobot_sim.nodes.launcher import PACKAGE, SWARM_ARGS, swarm_nodes, typed

NODES_YAML = os.path.join(get_package_share_directory(PACKAGE), "config", "nodes.yaml")


def _nodes(context):
    values = typed(SWARM_ARGS, {a.name: LaunchConfiguration(a.name).perform(context)
                                for a in SWARM_ARGS})
    parameters_file = LaunchConfiguration("params_file").perform(context)
    namespace = LaunchConfiguration("namespace").perform(context)
    actions = [Node(package=PACKAGE, executable=plan.executable, name=plan.name,
                    namespace=namespace or None, arguments=plan.arguments,
                    parameters=[parameters_file, plan.parameters], output="screen")
               for plan in swarm_nodes(values)]
    simulator = actions[-1]
    actions.append(RegisterEventHandler(OnProcessExit(
        target_action=simulator,
        on_exit=[EmitEvent(event=Shutdown(reason="the simulator has run its trials"))])))
    return actions


def generate_launch_description():
    return LaunchDescription([
        *(DeclareLaunchArgument(a.name, default_value=str(a.default), description=a.help,
                                **({"choices": list(a.choices)} if a.choices else {}))
          for a in SWARM_ARGS),
        DeclareLaunchArgument("params_file", default_value=NODES_YAML,
                              description="parameters file that the arguments override"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of the whole swarm, e.g. /arena_a"),
        OpaqueFunction(function=_nodes),
    ])
