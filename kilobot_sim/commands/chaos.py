"""`kilobot-swarm chaos`: a network's sensitivity to perturbations (Delta) and its mean straight
duration (D-bar)."""
from __future__ import annotations

import json

from kilobot_sim.commands.options import _int
from kilobot_sim.config import SEED_MAX, ConfigError, check_int

NEEDS = {"network_seed": ("--nodes", lambda a: a.nodes is not None)}


def add_parser(sub):
    ch = sub.add_parser("chaos", help="sensitivity to perturbations (Delta) and mean straight duration")
    ch.add_argument("--network", help="Boolean network JSON file")
    ch.add_argument("--nodes", type=_int, help="make an RBN of N nodes instead")
    ch.add_argument("--network-seed", type=_int, default=0, help="RBN generator seed")
    ch.add_argument("--fold", choices=("pairwise", "left"),
                    help="gate reduction (default: a file's own, else pairwise)")
    ch.add_argument("--samples", type=_int, default=100, help="random initial states")
    ch.add_argument("--steps", type=_int, default=10_000, help="steps per run")
    ch.add_argument("--seed", type=_int, default=0, help="seed of the initial states and flips")


def _load_or_make_network(args):
    from kilobot_controllers.boolean_network import BooleanNetwork

    if args.network:
        return BooleanNetwork.load(args.network, None if args.fold is None else args.fold == "left")
    if args.nodes is None:
        raise ConfigError("network", None, "a network JSON file (--network) or a size (--nodes)")
    check_int("network-seed", args.network_seed, 0, SEED_MAX)
    return BooleanNetwork.random(args.nodes, args.network_seed, args.fold == "left")


def run(args) -> int:
    from kilobot_controllers.boolean_network import chaos_measure

    net = _load_or_make_network(args)
    check_int("samples", args.samples, 1, 100_000)
    check_int("steps", args.steps, 1, 10_000_000)
    check_int("seed", args.seed, 0, SEED_MAX)
    m = chaos_measure(net, seed=args.seed, samples=args.samples, steps=args.steps)
    regime = "chaotic or edge of chaos" if m.delta > 0 else "ordered"
    print(json.dumps({"nodes": net.n_nodes, "delta": m.delta, "hamming": m.hamming,
                      "mean_straight_kilo_ticks": m.mean_straight_kilo_ticks,
                      "samples": m.samples, "steps": m.steps, "regime": regime}))
    return 0
