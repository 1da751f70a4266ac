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


# --- learning core -----------------------------------------------------------------------

@subcommand
def _learn(sub):
    p = sub.add_parser("learn", help="fit a stable DS to demonstrations or a LASA shape")
    p.add_argument("demo_folder", nargs="?", help="a recorded skill folder, demos/<skill>/")
    p.add_argument("--lasa", metavar="SHAPE", help="learn a LASA handwriting shape instead (e.g. GShape)")
    p.add_argument("--demos", help="comma-separated demo indices to use (default: all), e.g. 0")
    p.add_argument("-o", "--out", required=True, help="model file to write, e.g. models/lasa_GShape.pt")
    p.add_argument("--preset", default="tuned", help="tuned (default), faithful, paper or linear")
    p.add_argument("--seed", type=int, default=0, help="seed of initialisation and sampling")
    p.add_argument("--iterations", type=int, help="override the preset's maximum iterations")
    p.add_argument("--force", action="store_true", help="overwrite an existing model file")
    p.add_argument("--no-figure", action="store_true", help="do not write the field figure")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    def run(args):
        from robot_app.learn import main_learn
        return main_learn(args)

    p.set_defaults(run=run)


BENCHMARK_SUITES = {"lasa": "robot_app.benchmarks.lasa"}


@subcommand
def _benchmark(sub):
    import importlib

    p = sub.add_parser("benchmark", help="measure accuracy and speed; print a table, write results/")
    suites = p.add_subparsers(dest="suite", required=True, metavar="SUITE")
    for name, module in BENCHMARK_SUITES.items():
        importlib.import_module(module).add_parser(suites)
