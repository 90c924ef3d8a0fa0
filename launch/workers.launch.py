"""Batch simulator workers (worker_<k>) for a GA driver or a study elsewhere on the ROS domain.

  ros2 launch kilobot_swarm workers.launch.py workers:=4 first_worker:=8

Start it on each machine (each with its own first_worker) and one GA driver or
`kilobot-swarm study ... --workers N` anywhere on the domain: it uses every worker it discovers,
and the results do not depend on how many. Every node loads params_file (config/nodes.yaml by
default), then the arguments, which win.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from kilobot_sim.nodes.launcher import PACKAGE, WORKERS_ARGS, typed, worker_nodes

NODES_YAML = os.path.join(get_package_share_directory(PACKAGE), "config", "nodes.yaml")


def _nodes(context):
    values = typed(WORKERS_ARGS, {a.name: LaunchConfiguration(a.name).perform(context)
                                  for a in WORKERS_ARGS})
    parameters_file = LaunchConfiguration("params_file").perform(context)
    namespace = LaunchConfiguration("namespace").perform(context)
    return [Node(package=PACKAGE, executable=plan.executable, name=plan.name,
                 namespace=namespace or None, parameters=[parameters_file, plan.parameters],
                 output="screen")
            for plan in worker_nodes(values)]


def generate_launch_description():
    return LaunchDescription([
        *(DeclareLaunchArgument(a.name, default_value=str(a.default), description=a.help,
                                **({"choices": list(a.choices)} if a.choices else {}))
          for a in WORKERS_ARGS),
        DeclareLaunchArgument("params_file", default_value=NODES_YAML,
                              description="parameters file that the arguments override"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace, e.g. /lab"),
        OpaqueFunction(function=_nodes),
    ])
