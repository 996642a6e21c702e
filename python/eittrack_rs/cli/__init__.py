"""The ``eittrack`` command: the paper's experiment, tracking from a measurement file, and a
forward-model demo. One module per command."""

from __future__ import annotations

import sys

from .._core import __version__
from .args import OneLineParser
from .experiment import add_experiment_parser, cmd_experiment
from .forward import add_forward_parser, cmd_forward
from .track import add_track_parser, cmd_track

COMMANDS = {"experiment": cmd_experiment, "forward": cmd_forward, "track": cmd_track}


def build_parser() -> OneLineParser:
    p = OneLineParser(
        prog="eittrack",
        description="Track a moving target on a conductive surface from EIT voltage frames "
        "(JAC, Kalman filter and the HMM of Huuhtanen, Lankinen and Jung).",
    )
    p.add_argument("--version", action="version", version=f"eittrack-rs {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    add_experiment_parser(sub)
    add_forward_parser(sub)
    add_track_parser(sub)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return COMMANDS[args.command](args)
    except (ValueError, TypeError, OSError, KeyError) as e:
        print(f"eittrack {args.command}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
