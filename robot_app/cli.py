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
    p.add_argument("--preset", "--method", dest="preset", default="tuned",
                   help="tuned (default), faithful, paper or linear (Lyapunov DS presets), or the baselines seds, clfdm")
    p.add_argument("--seed", type=int, default=0, help="seed of initialisation and sampling")
    p.add_argument("--iterations", type=int, help="override the preset's maximum iterations")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a preset setting, e.g. --set model.beta=0.2 --set train.lr=1e-3 (repeatable)")
    p.add_argument("--force", action="store_true", help="overwrite an existing model file")
    p.add_argument("--no-figure", action="store_true", help="do not write the field figure")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    def run(args):
        from robot_app.learn import main_learn
        return main_learn(args)

    p.set_defaults(run=run)


# --- scene, calibration and recording (issue 3) ----------------------------------------------

def _floats(n: int):
    """argparse type: `n` comma-separated numbers, e.g. ``0.6,0,0.75``."""
    def parse(text):
        try:
            values = tuple(float(x) for x in text.split(","))
        except ValueError:
            values = ()
        if len(values) != n:
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}")
        return values
    return parse


@subcommand
def _calibrate(sub):
    from robot_app.sim_defaults import BOARD_CENTER_M, BOARD_SIZE_M, BOARD_TILT_DEG

    p = sub.add_parser("calibrate", help="touch the board with the pen at >= 3 points, fit it, write board.json")
    p.add_argument("-o", "--out", default="calibration/board.json", help="file to write (default: %(default)s)")
    p.add_argument("--points", type=int, default=5, help="number of touches, >= 3 (default: 5)")
    p.add_argument("--board-center", type=_floats(3), default=BOARD_CENTER_M, metavar="X,Y,Z",
                   help="where the simulated board's centre is, base frame m (default: %(default)s)")
    p.add_argument("--board-tilt-deg", type=float, default=BOARD_TILT_DEG,
                   help="simulated board tilted back from vertical, degrees (default: %(default)s)")
    p.add_argument("--board-yaw-deg", type=float, default=0.0, help="simulated board yaw about z, degrees")
    p.add_argument("--board-size", type=_floats(2), default=BOARD_SIZE_M, metavar="W,H",
                   help="board width,height in m (default: %(default)s)")
    p.add_argument("--guess-center", type=_floats(3), metavar="X,Y,Z",
                   help="nominal centre the search starts from (default: --board-center)")
    p.add_argument("--guess-tilt-deg", type=float, help="nominal tilt (default: --board-tilt-deg)")
    p.add_argument("--guess-yaw-deg", type=float, help="nominal yaw (default: --board-yaw-deg)")
    p.add_argument("--force", action="store_true", help="replace an existing calibration file")
    p.add_argument("--gui", action="store_true", help="show the PyBullet GUI (needs a display)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    def run(args):
        import numpy as np

        from robot_app.geometry import BoardFrame, upright_board_transform
        from robot_app.sim.session import run_calibrate

        def board(center, tilt, yaw):
            return BoardFrame(upright_board_transform(center, tilt, yaw), args.board_size)

        sim_board = board(args.board_center, args.board_tilt_deg, args.board_yaw_deg)
        guess = board(args.guess_center or args.board_center,
                      args.board_tilt_deg if args.guess_tilt_deg is None else args.guess_tilt_deg,
                      args.board_yaw_deg if args.guess_yaw_deg is None else args.guess_yaw_deg)
        cal = run_calibrate(args.out, sim_board, guess, args.points, force=args.force, gui=args.gui,
                            progress=not args.quiet)
        n = cal.board.normal_world
        print(f"wrote {args.out}: {len(cal.points_base_m)} touches, plane fit rms {cal.fit_rms_m * 1e3:.4f} mm "
              f"(max {cal.fit_max_m * 1e3:.4f} mm), normal {np.round(n, 4).tolist()}, "
              f"centre {np.round(cal.board.origin_world, 4).tolist()} m")

    p.set_defaults(run=run)


@subcommand
def _record(sub):
    p = sub.add_parser("record", help="record demonstrations by dragging the compliant arm's pen along a guide")
    p.add_argument("--source", required=True,
                   help="lasa:<Shape> (all its demos), lasa:<Shape>:<i>, a path.csv (t_s,u_m,v_m or u_m,v_m), "
                        "keyboard or mouse (interactive, with --gui)")
    p.add_argument("--skill", help="skill name = folder under --demos-dir (default: from the source)")
    p.add_argument("--demos-dir", default="demos", help="root of the skill folders (default: %(default)s)")
    p.add_argument("--calibration", default="calibration/board.json", help="board calibration (default: %(default)s)")
    p.add_argument("--rate-hz", type=float, default=100.0, help="sample rate; divides the 1 kHz sim (default: 100)")
    p.add_argument("--scale", type=float, default=0.004,
                   help="LASA guides: board metres per LASA millimetre (default: 0.004, a 50 mm shape -> 0.2 m)")
    p.add_argument("--center", type=_floats(2), default=(0.0, 0.0), metavar="U,V",
                   help="LASA guides: board point of the shape's bounding-box centre, m (default: 0,0)")
    p.add_argument("--speed", type=float, default=0.1, help="untimed CSV strokes: peak speed, m/s (default: 0.1)")
    p.add_argument("--noise", type=float, default=0.0,
                   help="hand tremor and speed variation, 0 = none, 1 = 0.3 mm tremor and +-15%% speed")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise (default: 0)")
    p.add_argument("--force", action="store_true", help="replace the skill's existing demos instead of extending")
    p.add_argument("--gui", action="store_true", help="show the PyBullet GUI (needs a display)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    def run(args):
        from pathlib import Path

        from robot_app.sim.session import RecordRequest, run_record

        req = RecordRequest(source=args.source, skill=args.skill, demos_root=Path(args.demos_dir),
                            calibration_path=Path(args.calibration), rate_hz=args.rate_hz, scale_m_per_mm=args.scale,
                            center_board_m=args.center, speed_m_s=args.speed, noise=args.noise, seed=args.seed,
                            force=args.force, gui=args.gui, progress=not args.quiet)
        out = run_record(req)
        timing = ""
        if out["wall_s"]:
            timing = f" (simulated {out['sim_s']:.1f} s in {out['wall_s']:.1f} s wall, " \
                     f"{out['sim_s'] / out['wall_s']:.1f}x real time)"
        print(f"recorded {len(out['files'])} demo(s) into {out['folder']}/{timing}")

    p.set_defaults(run=run)


@subcommand
def _show(sub):
    p = sub.add_parser("show", help="plot a skill's recorded strokes on the board (PNG) and print a summary")
    p.add_argument("folder", help="a skill folder, demos/<skill>/")
    p.add_argument("-o", "--out", help="PNG to write (default: <folder>/strokes.png)")

    def run(args):
        from robot_app.show import show

        print(show(args.folder, args.out))

    p.set_defaults(run=run)


BENCHMARK_SUITES = {"lasa": "robot_app.benchmarks.lasa", "record": "robot_app.benchmarks.record"}


@subcommand
def _benchmark(sub):
    import importlib

    p = sub.add_parser("benchmark", help="measure accuracy and speed; print a table, write results/")
    suites = p.add_subparsers(dest="suite", required=True, metavar="SUITE")
    for name, module in BENCHMARK_SUITES.items():
        importlib.import_module(module).add_parser(suites)
