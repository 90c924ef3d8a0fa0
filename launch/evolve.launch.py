"""Evolve Boolean networks: batch simulator workers and the GA driver.

  ros2 launch kilobot_swarm evolve.launch.py nodes:=20 workers:=2 generations:=5

The same arguments and nodes as `kilobot-swarm launch evolve` (kilobot_sim/nodes/launcher.py);
every node loads params_file (config/nodes.yaml by default), then the arguments, which win. The
driver resumes from its checkpoint; the launch ends when the driver does.
Overrides go as name:=value launch arguments: a `-p` in a Node's ros_arguments loses to
params_file, which launch_ros puts after it (kilobot_sim/nodes/launch_files.py).
"""
from kilobot_sim.nodes.launch_files import describe
from kilobot_sim.nodes.launcher import EVOLVE_ARGS, evolve_nodes


def generate_launch_description():
    return describe(EVOLVE_ARGS, evolve_nodes, namespace_help="namespace, e.g. /lab",
                    ends_with_last="the GA driver has finished")
