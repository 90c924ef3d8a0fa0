"""What the package's launch files share: their arguments and their nodes, from the launcher's
tables (kilobot_sim/nodes/launcher.py), so `ros2 launch` and `kilobot-swarm launch` start the
same nodes. Only the launch files import this module: it needs the `launch` packages, which the
PyPI wheel set lacks.

The ordering trap, for a launch file of one's own that includes these nodes: launch_ros puts
every `--params-file` (each entry of a Node's `parameters`) after the Node's `ros_arguments`, so
`ros_arguments=["-p", "seed:=5"]` loses to config/nodes.yaml, whose /** section sets every key.
Give an override as a launch argument (`seed:=5`) or as a dict in `parameters` after the file,
as these launch files do: of two values the later one wins.

The simulator and the workers are lifecycle nodes: they start as `launch_ros.actions.
LifecycleNode` with autostart:=false, a ChangeState event configures each at start and, when it
reaches inactive from configuring, another activates it (a later deactivate, from `ros2
lifecycle set`, stays). Each waits in configure until it has discovered launch's reader of its
transition events (transition_listeners:=1): an event sent before is lost, and the node would
stay inactive. A node whose configure fails stays unconfigured, and launch logs it."""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown, matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState

from kilobot_sim.nodes.launcher import PACKAGE, typed
from msg_tools import contract as C


PARAMS_FILE_HELP = ("parameters file that the arguments override (a `-p` in a Node's "
                    "ros_arguments does not: launch_ros puts this file after it)")


def driven(node) -> list:
    """The lifecycle node's transitions, after its action: configure at start, and activate once
    configure has brought it to inactive."""
    Transition = C.lifecycle_types()[2]

    def change(transition_id):
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                           transition_id=transition_id))

    return [RegisterEventHandler(OnStateTransition(
                target_lifecycle_node=node, start_state="configuring", goal_state="inactive",
                entities=[change(Transition.TRANSITION_ACTIVATE)])),
            change(Transition.TRANSITION_CONFIGURE)]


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
        actions, node = [], None
        for plan in plans(values):
            if plan.managed:
                node = LifecycleNode(package=PACKAGE, executable=plan.executable,
                                     name=plan.node_name, namespace=namespace or "/",
                                     arguments=plan.arguments, output="screen",
                                     parameters=[parameters_file, plan.parameters,
                                                 {"autostart": False,
                                                  "transition_listeners": 1}])
                actions += [node, *driven(node)]
            else:
                node = Node(package=PACKAGE, executable=plan.executable, name=plan.name,
                            namespace=namespace or None, arguments=plan.arguments,
                            parameters=[parameters_file, plan.parameters], output="screen")
                actions.append(node)
        if ends_with_last:
            actions.append(RegisterEventHandler(OnProcessExit(
                target_action=node, on_exit=[EmitEvent(event=Shutdown(reason=ends_with_last))])))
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
