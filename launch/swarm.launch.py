"""Lockstep trials: the evaluator, the controller processes and the simulator.

  ros2 launch kilobot_swarm swarm.launch.py robots:=20 controller:=lmcrw trial_length_s:=60
  ros2 launch kilobot_swarm swarm.launch.py namespace:=/arena_a seed:=2

The same arguments and nodes as `kilobot-swarm launch swarm` (kilobot_sim/nodes/launcher.py).
Every node loads params_file (config/nodes.yaml by default) and then the arguments, which win.
The launch ends when the simulator has run its trials.
Overrides go as name:=value launch arguments: a `-p` in a Node's ros_arguments loses to
params_file, which launch_ros puts after it (kilobot_sim/nodes/launch_files.py).
"""
from kilobot_sim.nodes.launch_files import describe
from kilobot_sim.nodes.launcher import SWARM_ARGS, swarm_nodes


def generate_launch_description():
    return describe(SWARM_ARGS, swarm_nodes,
                    namespace_help="namespace of the whole swarm, e.g. /arena_a",
                    ends_with_last="the simulator has run its trials")
