"""`kilobot-swarm launch swarm|evolve|workers`: the ROS node graph without `ros2 launch` (the
groups and their arguments are the launcher's, shared with the launch files)."""
from __future__ import annotations

from kilobot_sim.commands.options import _Parser


def _swarm_with(controller: str):
    return lambda a: a.group != "swarm" or a.controller == controller


NEEDS = {
    "rho": ("--controller lmcrw", _swarm_with("lmcrw")),
    "alpha": ("--controller lmcrw", _swarm_with("lmcrw")),
    "network": ("--controller bn", _swarm_with("bn")),
    "nodes": ("--controller rbn", _swarm_with("rbn")),
    "network_seed": ("--controller rbn", _swarm_with("rbn")),
}


def add_parser(sub):
    from kilobot_sim.nodes.launcher import add_launch_parser

    add_launch_parser(sub, _Parser)


def run(args) -> int:
    from kilobot_sim.nodes.launcher import run_evolve, run_swarm, run_workers

    return {"swarm": run_swarm, "evolve": run_evolve, "workers": run_workers}[args.group](args)
