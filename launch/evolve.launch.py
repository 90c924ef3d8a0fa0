"""Evolve Boolean networks: batch simulator workers and the GA driver.

  ros2 launch kilobot_swarm evolve.launch.py nodes:=20 workers:=2 generations:=5

The same arguments and nodes as `kilobot-swarm launch evolve` (kilobot_sim/nodes/launcher.py);
every node loads params_file (config/nodes.yaml by default), then the arguments, which win. The
driver resumes from its checkpoint; the launch ends when the driver does.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from kilobot_sim.nodes.launcher import EVOLVE_ARGS, PACKAGE, evolve_nodes, typed

NODES_YAML = os.path.join(get_package_share_directory(PACKAGE), "config", "nodes.yaml")


def _nodes(context):
    values = typed(EVOLVE_ARGS, {a.name: LaunchConfiguration(a.name).perform(context)
                                 for a in EVOLVE_ARGS})
    parameters_file = LaunchConfiguration("params_file").perform(context)
    namespace = LaunchConfiguration("namespace").perform(context)
    actions = [Node(package=PACKAGE, executable=plan.executable, name=plan.name,
                    namespace=namespace or None, arguments=plan.arguments,
                    parameters=[parameters_file, plan.parameters], output="screen")
               for plan in evolve_nodes(values)]
    actions.append(RegisterEventHandler(OnProcessExit(
        target_action=actions[-1],
        on_exit=[EmitEvent(event=Shutdown(reason="the GA driver has finished"))])))
    return actions


def generate_launch_description():
    return LaunchDescription([
        *(DeclareLaunchArgument(a.name, default_value=str(a.default).lower()
                                if a.type is bool else str(a.default), description=a.help,
                                **({"choices": list(a.choices)} if a.choices else {}))
          for a in EVOLVE_ARGS),
        DeclareLaunchArgument("params_file", default_value=NODES_YAML,
                              description="parameters file that the arguments override"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace, e.g. /lab"),
        OpaqueFunction(function=_nodes),
    ])
