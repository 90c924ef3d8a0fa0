"""What the package's launch files share: their arguments and their nodes, from the launcher's
tables (kilobot_sim/nodes/launcher.py), so `ros2 launch` and `kilobot-swarm launch` start the
same nodes. Only the launch files import this module: it needs the `launch` packages, which the
PyPI wheel set lacks.

The ordering trap, for a launch file of one's own that includes these nodes: launch_ros puts
every `--params-file` (each entry of a Node's `parameters`) after the Node's `ros_arguments`, so
`ros_arguments=["-p", "seed:=5"]` loses to config/nodes.yaml, whose /** section sets every key.
Give an override as a launch argument (`seed:=5`) or as a dict in `parameters` after the file,
as these launch files do: of two values the later one wins."""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from kilobot_sim.nodes.launcher import PACKAGE, typed


PARAMS_FILE_HELP = ("parameters file that the arguments override (a `-p` in a Node's "
                    "ros_arguments does not: launch_ros puts this file after it)")


def describe(args: tuple, plans, namespace_help: str, ends_with_last: str | None = None):
    """A LaunchDescription declaring `args` (plus params_file and namespace) whose nodes are
    `plans(values)`; with `ends_with_last`, the launch shuts down, giving that reason, when the
    last planned node exits."""
    nodes_yaml = os.path.join(get_package_share_directory(PACKAGE), "config", "nodes.yaml")

    def nodes(context):
        values = typed(args, {a.name: LaunchConfiguration(a.name).perform(context)
                              for a in args})
        parameters_file = LaunchConfiguration("params_file").perform(context)
        namespace = LaunchConfiguration("namespace").perform(context)
        actions = [Node(package=PACKAGE, executable=plan.executable, name=plan.name,
                        namespace=namespace or None, arguments=plan.arguments,
                        parameters=[parameters_file, plan.parameters], output="screen")
                   for plan in plans(values)]
        if ends_with_last:
            actions.append(RegisterEventHandler(OnProcessExit(
                target_action=actions[-1],
                on_exit=[EmitEvent(event=Shutdown(reason=ends_with_last))])))
        return actions

    return LaunchDescription([
        *(DeclareLaunchArgument(a.name, default_value=str(a.default).lower()
                                if a.type is bool else str(a.default), description=a.help,
                                **({"choices": list(a.choices)} if a.choices else {}))
          for a in args),
        DeclareLaunchArgument("params_file", default_value=nodes_yaml,
                              description=PARAMS_FILE_HELP),
        DeclareLaunchArgument("namespace", default_value="", description=namespace_help),
        OpaqueFunction(function=nodes),
    ])
