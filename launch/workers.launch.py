"""Batch simulator workers (worker_<k>) for a GA driver or a study elsewhere on the ROS domain.

  ros2 launch kilobot_swarm workers.launch.py workers:=4 first_worker:=8

Start it on each machine (each with its own first_worker) and one GA driver or
`kilobot-swarm study ... --workers N` anywhere on the domain: it uses every worker it discovers,
and the results do not depend on how many. Every node loads params_file (config/nodes.yaml by
default), then the arguments, which win.
Overrides go as name:=value launch arguments: a `-p` in a Node's ros_arguments loses to
params_file, which launch_ros puts after it (kilobot_sim/nodes/launch_files.py).
"""
from kilobot_sim.nodes.launch_files import describe
from kilobot_sim.nodes.launcher import WORKERS_ARGS, worker_nodes


def generate_launch_description():
    return describe(WORKERS_ARGS, worker_nodes, namespace_help="namespace, e.g. /lab")
