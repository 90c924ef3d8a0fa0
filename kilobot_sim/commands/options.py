"""What the commands share: the parser class (one-line errors with a suggestion), the number
types, the strategy, world and progress options, the range check, and the refusal of an option
that does nothing with the others given."""
from __future__ import annotations

import argparse
import re
import sys

from kilobot_sim.config import DEFAULT_PROFILE, ConfigError, did_you_mean

PROG = "kilobot-swarm"


class _Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's default in its help; no '(default: None)' for options without one."""

    def _get_help_string(self, action):
        if action.default in (None, False, ""):
            return action.help
        return super()._get_help_string(action)


def suggest(message: str, parser: argparse.ArgumentParser) -> str:
    """argparse's message, plus 'did you mean ...?' for a mistyped choice or option, or which
    commands take an option that this one does not."""
    choice = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
    if choice:
        options = re.findall(r"'([^']*)'", choice.group(2))
        return message + did_you_mean(choice.group(1), options)
    unknown = re.search(r"unrecognized arguments: (\S+)", message)
    if unknown:
        flag = unknown.group(1).split("=")[0]
        owners = [p.prog.removeprefix(f"{PROG} ") for p in every_parser(parser)
                  if any(flag in a.option_strings for a in p._actions)]
        if owners:
            return message + f" ({flag} is an option of {', '.join(owners)} only)"
        return message + did_you_mean(flag, _flags(parser))
    return message


def every_parser(parser):
    """A parser and every subcommand's parser under it."""
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from every_parser(sub)


def _flags(parser) -> set[str]:
    """Every option string of a parser and of its subcommands."""
    return {s for p in every_parser(parser) for a in p._actions for s in a.option_strings}


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Formatter)
        kwargs.setdefault("allow_abbrev", False)  # `--trial 2` is not `--trials 2`
        super().__init__(*args, **kwargs)

    def error(self, message):  # one line, exit 2
        sys.stderr.write(f"{self.prog}: error: {suggest(message, self)}\n")
        raise SystemExit(2)


def _int(text):
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def _float(text):
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def add_strategy_options(p) -> None:
    """The strategy and the seed of a run (`evaluate`, `trajectories`): the controller and its
    parameters, then the experiment seed and evaluation index."""
    p.add_argument("--controller", choices=("lmcrw", "bn", "rbn"), default="lmcrw",
                   help="the strategy: LMCRW, a Boolean network from --network, or a random "
                        "network (RBN) of --nodes nodes")
    p.add_argument("--rho", type=_float, default=0.75, help="LMCRW turn concentration, 0 <= rho < 1")
    p.add_argument("--alpha", type=_float, default=1.8, help="LMCRW stability index, 0 < alpha <= 2")
    p.add_argument("--network", help="Boolean network JSON file (controller bn)")
    p.add_argument("--nodes", type=_int, default=20, help="RBN size N (controller rbn)")
    p.add_argument("--network-seed", type=_int, help="RBN generator seed (default: --seed)")
    p.add_argument("--fold", choices=("pairwise", "left"),
                   help="gate reduction of the network (default: a file's own, else the "
                        "authors' pairwise)")
    p.add_argument("--seed", type=_int, default=1, help="experiment seed")
    p.add_argument("--evaluation", type=_int, default=0, help="evaluation index within the seed")


#: the strategy options that do nothing without their controller: {dest: (what it needs, test)}
STRATEGY_NEEDS = {
    "rho": ("--controller lmcrw", lambda a: a.controller == "lmcrw"),
    "alpha": ("--controller lmcrw", lambda a: a.controller == "lmcrw"),
    "network": ("--controller bn", lambda a: a.controller == "bn"),
    "nodes": ("--controller rbn", lambda a: a.controller == "rbn"),
    "network_seed": ("--controller rbn", lambda a: a.controller == "rbn"),
    "fold": ("--controller bn or rbn", lambda a: a.controller != "lmcrw"),
}


def add_world_options(p, profile_help: str) -> None:
    """The world of a run: a profile and overrides of its keys (`evaluate`, `trajectories`)."""
    p.add_argument("--profile", default=DEFAULT_PROFILE, help=profile_help)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a profile key, e.g. --set trial_length_s=600")


def make_spec(args):
    from kilobot_controllers.specs import network_file_spec, spec_from_dict

    if args.controller == "bn":
        if not args.network:
            raise ConfigError("network", None, "a network JSON file (--network FILE) for controller bn")
        return network_file_spec(args.network, args.fold)
    seed = args.seed if args.network_seed is None else args.network_seed
    return spec_from_dict({"name": args.controller, "rho": args.rho, "alpha": args.alpha,
                           "nodes": args.nodes, "network_seed": seed,
                           "fold": args.fold or "pairwise"})


def given_options(parser, argv: list[str]) -> dict[str, str]:
    """{dest: the option as typed} of every option on the command line (a subcommand's too)."""
    actions = {s: a for p in every_parser(parser) for a in p._actions for s in a.option_strings}
    out = {}
    for token in argv:
        if token == "--":
            break
        flag = token.split("=", 1)[0]
        if flag in actions:
            out[actions[flag].dest] = flag
    return out


def check_given(parser, args, argv: list[str], needs: dict) -> None:
    """Refuse (ConfigError) an empty value, and an option that does nothing here: `needs` is
    {dest: (what it needs, test)} of the command run."""
    given = given_options(parser, argv)
    for dest, flag in given.items():
        value = getattr(args, dest, None)
        values = value if isinstance(value, list) else [value]
        if any(isinstance(v, str) and not v.strip() for v in values):
            raise ConfigError(flag.lstrip("-"), "''", "a non-empty value")
    for dest, (what, applies) in needs.items():
        if dest in given and not applies(args):
            raise ConfigError(given[dest].lstrip("-"), getattr(args, dest),
                              f"only with {what} (it does nothing here)")
