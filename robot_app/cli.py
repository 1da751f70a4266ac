"""Command line: ``python -m robot_app <mode> ...``.

Thin by design: each subcommand parses its arguments and calls one function of the package.
Expected failures (`UserError`) become one line on stderr and exit status 2.
"""

import argparse
import sys

from robot_app.errors import UserError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m robot_app", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="mode", required=True, metavar="MODE")
    for add in _SUBCOMMANDS:
        add(sub)
    return parser


_SUBCOMMANDS = []


def subcommand(add_parser_fn):
    """Register a function that adds one subparser (with ``set_defaults(run=...)``)."""
    _SUBCOMMANDS.append(add_parser_fn)
    return add_parser_fn


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
