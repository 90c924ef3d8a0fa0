"""kilobot-swarm: evaluate a search strategy, measure a network's chaos, make random networks,
draw trajectories, launch the ROS graph and run the paper's studies.

Bad input gets one line on stderr naming the key, the value and what is allowed, and exit code 2;
nothing is written before the input has been checked.
"""
from __future__ import annotations

import argparse
import sqlite3
import sys

from kilobot_sim._version import VERSION
from kilobot_sim.commands import chaos, evaluate, launch, network, study, trajectories
from kilobot_sim.commands.options import PROG, _Parser, check_given
from kilobot_sim.config import ConfigError

#: each command's module: add_parser(sub), run(args) and NEEDS, in the order of --help
COMMANDS = {"evaluate": evaluate, "chaos": chaos, "network": network,
            "trajectories": trajectories, "launch": launch, "study": study}


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Minimalist exploration strategies for Kilobot swarms.")
    p.add_argument("--version", action="version", version=f"%(prog)s {VERSION}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser,
                           help="what to do (each has its own --help)")
    for command in COMMANDS.values():
        command.add_parser(sub)
    return p


def main(argv=None) -> int:
    from kilobot_sim import end_quiet_start_up

    end_quiet_start_up()
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    command = COMMANDS[args.command]
    try:
        check_given(parser, args, argv, command.NEEDS)
        return command.run(args)
    except ConfigError as exc:
        sys.stderr.write(f"{PROG}: error: {exc}\n")
        return 2
    except RuntimeError as exc:  # a run that failed (e.g. every ROS worker gone): one line
        sys.stderr.write(f"{PROG}: error: {str(exc).splitlines()[0] if str(exc) else exc!r}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write(f"{PROG}: interrupted; finished chunks are kept, run again to resume\n")
        return 130
    except OSError as exc:  # a full disk, a read-only folder, a file where a folder should be
        sys.stderr.write(f"{PROG}: error: {os_error_line(exc)}\n")
        return 2
    except sqlite3.Error as exc:  # the results store (e.g. a disk that filled during a study)
        sys.stderr.write(f"{PROG}: error: the results store: {str(exc).splitlines()[0]}\n")
        return 2


def os_error_line(exc: OSError) -> str:
    """'PATH: the reason' of a file-system error, in one line."""
    where = exc.filename if exc.filename is not None else ""
    if exc.filename2 is not None:
        where = f"{where} -> {exc.filename2}"
    reason = exc.strerror or (str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    return f"{where}: {reason}" if where else reason


if __name__ == "__main__":
    sys.exit(main())
