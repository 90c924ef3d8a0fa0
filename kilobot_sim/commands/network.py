"""`kilobot-swarm network`: write a Boolean network file, a random one or one imported from the
authors' parameters_rbn.txt format, and export the authors' format."""
from __future__ import annotations

import json
from pathlib import Path

from kilobot_sim.commands.options import _int
from kilobot_sim.config import SEED_MAX, ConfigError, check_int

NEEDS = {
    "network_seed": ("--nodes", lambda a: a.nodes is not None),
    "robots": ("--import", lambda a: a.import_authors is not None),
    "states_seed": ("--fixed-states", lambda a: a.fixed_states is not None),
}


def add_parser(sub):
    nw = sub.add_parser("network", help="write a Boolean network file: a random one, or one "
                                        "imported from the authors' parameters_rbn.txt format")
    src = nw.add_mutually_exclusive_group(required=True)
    src.add_argument("--nodes", type=_int, help="make an RBN of N nodes")
    src.add_argument("--import", dest="import_authors", metavar="TXT",
                     help="read the authors' format (N, C rows, G rows, initial-state rows); "
                          "its initial states become the robots' fixed states")
    src.add_argument("--network", help="read a network JSON file")
    nw.add_argument("--network-seed", type=_int, default=0, help="RBN generator seed")
    nw.add_argument("--robots", type=_int, default=20,
                    help="--import: the file must hold at least this many initial-state lines")
    nw.add_argument("--fold", choices=("pairwise", "left"),
                    help="gate reduction of the network (default: a file's own, else the "
                         "authors' pairwise)")
    nw.add_argument("--fixed-states", type=_int, metavar="ROBOTS",
                    help="also draw fixed initial states for this many robots (--states-seed)")
    nw.add_argument("--states-seed", type=_int, default=0, help="seed of --fixed-states")
    nw.add_argument("--out", help="network JSON file to write")
    nw.add_argument("--export-authors", metavar="TXT",
                    help="write the authors' format (initial-state lines need fixed states)")


def run(args) -> int:
    import numpy as np

    from kilobot_controllers.boolean_network import BooleanNetwork
    from kilobot_sim.runs import atomic_write_text, check_creatable

    left = None if args.fold is None else args.fold == "left"
    if args.import_authors:
        path = Path(args.import_authors)
        if not path.is_file():
            raise ConfigError("import", str(path), "an existing parameters_rbn.txt file")
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            raise ConfigError("import", str(path), "a text file of digits") from None
        check_int("robots", args.robots, 1, 200)
        net = BooleanNetwork.from_authors_text(text, source=path.name, min_robots=args.robots,
                                               left_fold=bool(left))
        what = f"the authors' network {path.name} ({net.initial_states.shape[0]} initial states)"
    elif args.network:
        net = BooleanNetwork.load(args.network, left)
        what = f"the network {args.network}"
    else:
        check_int("network-seed", args.network_seed, 0, SEED_MAX)
        net = BooleanNetwork.random(args.nodes, args.network_seed, bool(left))
        what = f"an RBN of {net.n_nodes} nodes (seed {args.network_seed})"
    if args.fixed_states is not None:
        check_int("fixed-states", args.fixed_states, 1, 200)
        check_int("states-seed", args.states_seed, 0, SEED_MAX)
        rng = np.random.default_rng(args.states_seed)
        net = net.replace(initial_states=rng.integers(0, 2, (args.fixed_states, net.n_nodes)))
    if not args.out and not args.export_authors:
        raise ConfigError("out", None, "--out FILE.json and/or --export-authors FILE.txt")
    for key, target in (("out", args.out), ("export-authors", args.export_authors)):
        if target:
            check_creatable(key, Path(target), folder=False)
    if args.export_authors and net.initial_states is None:
        raise ConfigError("export-authors", args.export_authors,
                          "a network with fixed initial states (the format ends with them): "
                          "import one, or add --fixed-states ROBOTS")
    from kilobot_sim.runs import removed_if_failed

    if args.out:
        with removed_if_failed(Path(args.out).parent):
            atomic_write_text(Path(args.out), json.dumps(net.to_dict(), indent=1) + "\n")
        print(f"wrote {what} to {args.out}")
    if args.export_authors:
        with removed_if_failed(Path(args.export_authors).parent):
            atomic_write_text(Path(args.export_authors), net.to_authors_text())
        print(f"wrote {what} in the authors' format to {args.export_authors}")
    return 0
