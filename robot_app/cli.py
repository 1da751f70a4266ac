"""Command line of robot_app: teach a simulated Panda to draw strokes, learn a stable field, run it.

Thin by design: each subcommand parses its arguments and calls one function of the package.
Expected failures (`UserError`) become one line on stderr and exit status 2.
"""

import argparse
import errno
import sys

from robot_app.argtypes import finite_float, float_between, floats, int_at_least, int_between, positive_float
from robot_app.errors import UserError


class OneLineParser(argparse.ArgumentParser):
    """Argument errors as one ``error:`` line on stderr and exit status 2, like every other error."""

    def error(self, message):
        mode = self.prog.split()[-1]
        sys.stderr.write(f"error: {mode}: {message} (see {self.prog} --help)\n")
        sys.exit(2)


DESCRIPTION = ("Teach a simulated Franka Panda to draw strokes on a whiteboard, learn a provably stable\n"
               "motion model from the demonstrations, and execute it from any start point.")
# The modes in the order a person meets them; a mode not named here is listed after these.
MODE_ORDER = ("demo", "studio", "record", "demos", "show", "learn", "certify", "execute", "report", "calibrate",
              "benchmark")
EXAMPLES = """examples:
  python -m robot_app demo                                  # calibrate, record GShape, learn, execute, video
  python -m robot_app record --source lasa:Angle            # record a LASA shape through the robot
  python -m robot_app record --source browser               # draw demos on a pad in the browser
  python -m robot_app learn demos/Angle -o models/Angle.pt  # fit a certified stable field
  python -m robot_app execute models/Angle.pt --from-demos  # run it; runs/Angle/report.html
  python -m robot_app MODE --help                           # the options of one mode
"""


def _mode_rank(add_parser_fn) -> int:
    name = add_parser_fn.__name__.lstrip("_")
    return MODE_ORDER.index(name) if name in MODE_ORDER else len(MODE_ORDER)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="python -m robot_app", description=DESCRIPTION, epilog=EXAMPLES,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="mode", required=True, metavar="MODE")
    for add in sorted(_SUBCOMMANDS, key=_mode_rank):
        add(sub)
    return parser


CONTROL_RATES_HZ = (1000, 500, 250, 200, 125, 100)  # divisors of the 1 kHz physics offered by execute --control-hz

_SUBCOMMANDS = []


def subcommand(add_parser_fn):
    """Register a function that adds one subparser (with ``set_defaults(run=...)``)."""
    _SUBCOMMANDS.append(add_parser_fn)
    return add_parser_fn


def add_progress_flags(p) -> None:
    """``--quiet`` and ``--progress``: how a mode shows its progress on stderr (see `robot_app.progress`)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--quiet", action="store_true", help="no progress output")
    g.add_argument("--progress", action="store_true",
                   help="live progress bars even when stderr is not a terminal (default there: a plain line "
                        "at most every 10 s)")


def main(argv=None) -> int:
    from robot_app.signals import install_sigterm_as_interrupt, interrupt_seen, interrupts_raise

    try:
        args = build_parser().parse_args(argv)  # imports the modes' parsers: a Ctrl-C until here just exits
        install_sigterm_as_interrupt()  # SIGTERM unwinds like Ctrl-C: temp files removed, workers stopped
        interrupts_raise()
        if getattr(args, "progress", False):
            from robot_app.progress import set_style

            set_style("bar")
        return int(args.run(args) or 0)
    except UserError as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)  # always one line
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except ImportError:
        if not interrupt_seen():
            raise
        print("interrupted", file=sys.stderr)  # a Ctrl-C inside a C extension's import
        return 130
    except OSError as e:
        if e.errno not in SYSTEM_REFUSALS:
            raise
        print(f"error: {system_refusal(e)}", file=sys.stderr)
        return 2


# What the system refuses while a command writes (a full disk, a file-size limit, ...): one line, not a
# traceback. Every writer is atomic, so the files that were in place before are unchanged.
SYSTEM_REFUSALS = {errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EROFS, errno.EIO, errno.EXDEV, errno.ENAMETOOLONG,
                   errno.EACCES, errno.EPERM, errno.EMFILE, errno.ENFILE}


def system_refusal(e: OSError) -> str:
    """One line for an `OSError` of `SYSTEM_REFUSALS`: the file, what the system said, what was kept."""
    where = f"{e.filename}: " if e.filename else ""
    name = errno.errorcode.get(e.errno, str(e.errno))
    return f"{where}{e.strerror or name} ({name}); files that were in place before are unchanged"


# --- learning core -----------------------------------------------------------------------

@subcommand
def _learn(sub):
    p = sub.add_parser("learn", help="fit a stable DS to demonstrations or a LASA shape")
    p.add_argument("demo_folder", nargs="?", help="a recorded skill folder, demos/<skill>/")
    p.add_argument("--lasa", metavar="SHAPE", help="learn a LASA handwriting shape instead (e.g. GShape)")
    p.add_argument("--demos", help="comma-separated demos to use (default: all): for a folder the NNN of its demo_NNN.npz "
                                    "files (as `demos SKILL` lists them), for --lasa the shape's demo numbers, e.g. 0")
    p.add_argument("-o", "--out", required=True, help="model file to write, e.g. models/lasa_GShape.pt")
    p.add_argument("--preset", "--method", dest="preset", default="tuned",
                   help="lyapunov = tuned (default), accurate, faithful, paper or linear (presets of the Lyapunov DS), "
                        "or the baselines seds and clfdm")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seed of initialisation and sampling")
    p.add_argument("--iterations", type=int_at_least(1),
                   help="override the preset's maximum velocity-fit iterations (train.iterations; the energy "
                        "warm-up keeps train.warmup_iterations; Lyapunov presets only)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a preset setting, e.g. --set model.beta=0.2 --set train.lr=1e-3 (repeatable)")
    p.add_argument("--force", action="store_true", help="overwrite an existing model file")
    p.add_argument("--figure", action="store_true",
                   help="also write the field figure (<model>.png: streamlines, level sets, reproductions)")
    add_progress_flags(p)

    def run(args):
        from robot_app.modes.learn import main_learn
        return main_learn(args)

    p.set_defaults(run=run)


@subcommand
def _certify(sub):
    p = sub.add_parser("certify", help="recompute a model's stability certificate and store it, tied to its weights")
    p.add_argument("model", help="a model file, e.g. models/lasa_GShape.pt")
    p.add_argument("--seed", type=int_at_least(0), help="seed of the random starts (default: the model's training seed)")

    def run(args):
        from robot_app.modes.certify import main_certify
        return main_certify(args)

    p.set_defaults(run=run)


# --- scene, calibration and recording (issue 3) ----------------------------------------------

@subcommand
def _calibrate(sub):
    from robot_app.sim_defaults import BOARD_CENTER_M, BOARD_SIZE_M, BOARD_TILT_DEG, TOUCH_POINTS_MAX, TOUCH_POINTS_MIN

    p = sub.add_parser("calibrate", help="touch the board with the pen at >= 3 points, fit it, write board.json")
    p.add_argument("-o", "--out", default="calibration/board.json", help="file to write (default: %(default)s)")
    p.add_argument("--points", type=int_between(TOUCH_POINTS_MIN, TOUCH_POINTS_MAX), default=5,
                   help=f"number of touches, {TOUCH_POINTS_MIN}-{TOUCH_POINTS_MAX} (default: 5)")
    p.add_argument("--board-center", type=floats(3), default=BOARD_CENTER_M, metavar="X,Y,Z",
                   help="where the simulated board's centre is, base frame m (default: %(default)s)")
    p.add_argument("--board-tilt-deg", type=finite_float, default=BOARD_TILT_DEG,
                   help="simulated board tilted back from vertical, degrees (default: %(default)s)")
    p.add_argument("--board-yaw-deg", type=finite_float, default=0.0, help="simulated board yaw about z, degrees")
    p.add_argument("--board-size", type=floats(2), default=BOARD_SIZE_M, metavar="W,H",
                   help="board width,height in m (default: %(default)s)")
    p.add_argument("--guess-center", type=floats(3), metavar="X,Y,Z",
                   help="nominal centre the search starts from (default: --board-center)")
    p.add_argument("--guess-tilt-deg", type=finite_float, help="nominal tilt (default: --board-tilt-deg)")
    p.add_argument("--guess-yaw-deg", type=finite_float, help="nominal yaw (default: --board-yaw-deg)")
    p.add_argument("--force", action="store_true", help="replace an existing calibration file")
    p.add_argument("--gui", action="store_true", help="show the PyBullet GUI (needs a display)")
    add_progress_flags(p)

    def run(args):
        from robot_app.io.paths import check_output_file

        check_output_file(args.out, (".json",), "-o")  # before importing the simulator
        import numpy as np

        from robot_app.geometry import BoardFrame, upright_board_transform
        from robot_app.modes.calibrate import run_calibrate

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
                        "keyboard or mouse (teleop in the PyBullet window, with --gui) or browser (a drawing "
                        "pad served on --host:--port)")
    p.add_argument("--skill", help="skill name = folder under --demos-dir (default: from the source)")
    p.add_argument("--demos-dir", default="demos", help="root of the skill folders (default: %(default)s)")
    p.add_argument("--calibration", default="calibration/board.json", help="board calibration (default: %(default)s)")
    p.add_argument("--rate-hz", type=positive_float, default=100.0, help="sample rate; divides the 1 kHz sim (default: 100)")
    p.add_argument("--scale", type=positive_float, default=0.004,
                   help="LASA guides: board metres per LASA millimetre (default: 0.004, a 50 mm shape -> 0.2 m)")
    p.add_argument("--center", type=floats(2), default=(0.0, 0.0), metavar="U,V",
                   help="LASA guides: board point of the shape's bounding-box centre, m (default: 0,0)")
    p.add_argument("--speed", type=float_between(1e-3, 1.0), default=0.1,
                   help="untimed CSV strokes: peak speed, 0.001-1 m/s (default: 0.1)")
    p.add_argument("--noise", type=finite_float, default=0.0,
                   help="hand tremor and speed variation, 0 = none, 1 = 0.3 mm tremor and +-15%% speed")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seed of the noise (default: 0)")
    p.add_argument("--force", action="store_true", help="replace the skill's existing demos instead of extending")
    p.add_argument("--gui", action="store_true", help="show the PyBullet GUI (needs a display)")
    p.add_argument("--teleop-speed", type=float_between(0.001, 1.0), default=0.08, metavar="M_S",
                   help="teleop: pen speed while an arrow/WASD key is held, m/s (default: %(default)s)")
    p.add_argument("--draw-speed", type=float_between(0.001, 1.0), default=0.3, metavar="M_S",
                   help="teleop: speed cap of the pen following a drawn path, m/s; faster parts are drawn at it "
                        "(default: %(default)s)")
    p.add_argument("--stroke-per-episode", action=argparse.BooleanOptionalAction, default=True,
                   help="teleop: pointer down starts an episode, pointer up ends and saves it (default); with "
                        "--no-stroke-per-episode only Start/Stop (SPACE) frame episodes")
    p.add_argument("--host", default="127.0.0.1", help="browser pad: interface to bind (default: %(default)s)")
    p.add_argument("--port", type=int_between(0, 65535), default=0, help="browser pad: port (default: 0 = any free port)")
    p.add_argument("--trace", help="teleop: write a timing trace (JSON) of ticks and inputs here")
    add_progress_flags(p)

    def run(args):
        from pathlib import Path

        from robot_app.io.paths import check_apart, check_output_dir, check_output_file
        from robot_app.teleop.core import INTERACTIVE_SOURCES

        check_output_dir(args.demos_dir, "--demos-dir")  # before importing the simulator
        if args.trace:
            check_output_file(args.trace, (".json",), "--trace")
            check_apart(args.trace, "--trace", folders=[args.demos_dir], files=[args.calibration, args.source])
        views = None
        if args.source in INTERACTIVE_SOURCES:  # the window opens while the simulator loads
            from robot_app.teleop.run import start_views

            views = start_views(args.source, args.gui)
        from robot_app.modes.record import RecordRequest, run_record

        req = RecordRequest(source=args.source, skill=args.skill, demos_root=Path(args.demos_dir),
                            calibration_path=Path(args.calibration), rate_hz=args.rate_hz, scale_m_per_mm=args.scale,
                            center_board_m=args.center, speed_m_s=args.speed, noise=args.noise, seed=args.seed,
                            force=args.force, gui=args.gui, progress=not args.quiet,
                            teleop_speed_m_s=args.teleop_speed, draw_speed_m_s=args.draw_speed,
                            stroke_per_episode=args.stroke_per_episode, host=args.host, port=args.port,
                            trace=Path(args.trace) if args.trace else None)
        out = run_record(req, views=views)
        timing = ""
        if out["wall_s"]:
            timing = f" (simulated {out['sim_s']:.1f} s in {out['wall_s']:.1f} s wall, " \
                     f"{out['sim_s'] / out['wall_s']:.1f}x real time)"
        partial = sum(Path(f).stem.endswith("_partial") for f in out["files"])
        kept = f" ({partial} partial, kept as demo_NNN_partial.npz)" if partial else ""
        print(f"recorded {len(out['files'])} demo(s){kept} into {out['folder']}/{timing}")

    p.set_defaults(run=run)


@subcommand
def _show(sub):
    p = sub.add_parser("show", help="plot a skill's recorded strokes on the board (PNG) and print a summary")
    p.add_argument("folder", help="a skill folder, demos/<skill>/")
    p.add_argument("-o", "--out", help="PNG to write (default: <folder>/strokes.png)")

    def run(args):
        from robot_app.modes.show import show

        print(show(args.folder, args.out))

    p.set_defaults(run=run)


@subcommand
def _demos(sub):
    p = sub.add_parser("demos", help="list a skill's demos, or delete some by index (--delete N[,M...])")
    p.add_argument("skill", help="a skill name (a folder under --demos-dir) or a folder path, e.g. demos/GShape")
    p.add_argument("--demos-dir", "--demos-root", dest="demos_dir", default="demos",
                   help="root of the skill folders (default: %(default)s)")
    p.add_argument("--delete", metavar="N[,M...]",
                   help="delete demo_NNN.npz (or demo_NNN_partial.npz) of these indices; the others keep their "
                        "names; a bad index deletes nothing")

    def run(args):
        from robot_app.modes.demos import run_demos

        print(run_demos(args.skill, args.demos_dir, args.delete))

    p.set_defaults(run=run)


BENCHMARK_SUITES = {"lasa": "robot_app.benchmarks.lasa", "record": "robot_app.benchmarks.record",
                    "execute": "robot_app.benchmarks.execute", "teleop": "robot_app.benchmarks.teleop",
                    "grid": "robot_app.benchmarks.grid", "learn": "robot_app.benchmarks.learn",
                    "reference": "robot_app.benchmarks.reference", "studio": "robot_app.benchmarks.studio"}


@subcommand
def _benchmark(sub):
    import importlib

    p = sub.add_parser("benchmark", help="measure accuracy and speed; print a table, write results/")
    suites = p.add_subparsers(dest="suite", required=True, metavar="SUITE")
    for name, module in BENCHMARK_SUITES.items():
        importlib.import_module(module).add_parser(suites)


# --- execute and demo (issue 4) ---------------------------------------------------------------

def _push(text):
    """argparse type: ``T_S,DU_M,DV_M`` or ``T_S,DU_M,DV_M,START`` (1-based) -> (t_s, du_m, dv_m, 0-based start or None)."""
    parts = text.split(",")
    try:
        values = [float(x) for x in parts]
    except ValueError:
        values = []
    import math

    if len(values) not in (3, 4) or not all(math.isfinite(v) for v in values) or \
            (len(values) == 4 and not (values[3].is_integer() and values[3] >= 1)):
        raise argparse.ArgumentTypeError(f"expected T_S,DU_M,DV_M[,START] with START counted from 1 (e.g. 1.5,0.03,0 "
                                         f"or 1.5,0.03,0,2), got {text!r}")
    return values[0], values[1], values[2], int(values[3]) - 1 if len(values) == 4 else None


VIDEO_SIZE_MIN, VIDEO_SIZE_MAX = (320, 180), (3840, 2160)  # --video-size bounds, px


def _video_size(text):
    """argparse type: ``WxH`` -> (w, h), even numbers within `VIDEO_SIZE_MIN`..`VIDEO_SIZE_MAX`."""
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT (e.g. 1280x720), got {text!r}") from None
    (w0, h0), (w1, h1) = VIDEO_SIZE_MIN, VIDEO_SIZE_MAX
    if not (w0 <= w <= w1 and h0 <= h <= h1) or w % 2 or h % 2:
        raise argparse.ArgumentTypeError(f"{text!r}: width and height must be even, {w0}..{w1} x {h0}..{h1}")
    return w, h


@subcommand
def _execute(sub):
    p = sub.add_parser("execute", help="drive the pen on the board with a learned field; log, summary, video")
    p.add_argument("model", help="a model file, e.g. models/GShape.pt")
    p.add_argument("--start", type=floats(2), action="append", default=[], metavar="U,V",
                   help="start point on the board, m (repeatable)")
    p.add_argument("--from-demos", action="store_true", help="start from the first point of every demonstration")
    p.add_argument("--random", type=int_at_least(0), default=0, metavar="N", help="add N seeded random start points")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seed of --random (default: 0)")
    p.add_argument("--goal", type=floats(2), metavar="U,V", help="move the attractor to this board point, m")
    p.add_argument("--scale", type=positive_float,
                   help="board metres per model unit (default: 1 for board skills, 0.004 for LASA mm models)")
    p.add_argument("--push", type=_push, action="append", default=[], metavar="T,DU,DV[,I]",
                   help="T s into the field phase, a hand pushes the pen by (DU, DV) m on the board; on every "
                        "start or on start I only (numbered from 1, as the table, report and video show; "
                        "repeatable)")
    p.add_argument("--speed-scale", type=positive_float, default=1.0, help="multiply the field's speed (default: 1)")
    p.add_argument("--max-speed", type=positive_float, metavar="M_S", help="cap the commanded pen speed, m/s")
    p.add_argument("--time-limit", type=float_between(1e-3, 3600.0), default=60.0,
                   help="longest field phase per start, s, at most 3600 (default: 60)")
    p.add_argument("--control-hz", type=int_between(1, 1000), default=250, choices=CONTROL_RATES_HZ, metavar="HZ",
                   help="control loop and log rate; divides the 1 kHz physics "
                        f"({', '.join(map(str, CONTROL_RATES_HZ))}; default: %(default)s)")
    p.add_argument("--calibration", default="calibration/board.json", help="board calibration (default: %(default)s)")
    p.add_argument("--runs-dir", default="runs", help="root of the run folders (default: %(default)s)")
    p.add_argument("--name", help="run folder name (default: the model's name, numbered if taken)")
    p.add_argument("--skip-infeasible", action="store_true",
                   help="drop (and report) start points that fail the checks before moving, instead of stopping")
    p.add_argument("--grid", type=int, metavar="N",
                   help="convergence map: an N x N grid of starts over the board (unreachable ones skipped), "
                        "simulated in --workers processes, without video unless --video")
    p.add_argument("--executor", choices=("process", "ray"), default="process",
                   help="where --grid starts run: process (a local pool of --workers) or ray (one Ray task per start; "
                        "pip install -r requirements-cluster.txt)")
    p.add_argument("--address", help="with --executor ray: a running cluster, e.g. ray://head:10001 or auto "
                                     "(default: a local Ray instance started and stopped here)")
    p.add_argument("--no-video", action="store_true", help="skip the review video")
    p.add_argument("--video", action="store_true", help="render the review video of a --grid run too")
    p.add_argument("--video-per-start", action="store_true", help="one video file per start")
    p.add_argument("--video-size", type=_video_size, default=(1280, 720), metavar="WxH",
                   help="review video frame size (default: 1280x720)")
    p.add_argument("--video-fps", type=int_between(5, 60), default=30, metavar="N",
                   help="review video frame rate (default: 30)")
    p.add_argument("--no-report", action="store_true", help="do not write report.html nor refresh the runs' index.html")
    p.add_argument("--workers", type=int_at_least(1),
                   help="render processes, and simulation processes of --grid (default: CPU count, at most 4)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing --name folder (only once the new run is complete)")
    p.add_argument("--allow-uncertified", action="store_true",
                   help="run a model whose stability certificate is missing or failed")
    add_progress_flags(p)

    def run(args):
        from pathlib import Path

        from robot_app.modes.execute import ExecuteRequest, check_outputs, run_execute

        check_outputs(args.runs_dir, args.name, args.force)  # before importing the simulator
        from robot_app.sim.executor import Push

        run_execute(ExecuteRequest(
            model_path=Path(args.model), starts=tuple(args.start), from_demos=args.from_demos, random=args.random,
            seed=args.seed, goal=args.goal, scale=args.scale, pushes=tuple(Push(*p) for p in args.push),
            calibration_path=Path(args.calibration), runs_root=Path(args.runs_dir), name=args.name,
            force=args.force, allow_uncertified=args.allow_uncertified, speed_scale=args.speed_scale,
            max_speed_m_s=args.max_speed,
            time_limit_s=args.time_limit, control_hz=float(args.control_hz), video=_wants_video(args), video_per_start=args.video_per_start,
            video_size=args.video_size, video_fps=args.video_fps,
            workers=args.workers, skip_infeasible=args.skip_infeasible, progress=not args.quiet, grid=args.grid,
            report=not args.no_report, executor=args.executor, address=args.address))

    p.set_defaults(run=run)


def _wants_video(args) -> bool:
    """A run renders its video unless --no-video; a --grid run only with --video or --video-per-start."""
    if args.video and args.no_video:
        raise UserError("--video and --no-video contradict each other")
    if args.video_per_start and args.no_video:
        raise UserError("--video-per-start and --no-video contradict each other")
    return args.video or args.video_per_start or (args.grid is None and not args.no_video)


@subcommand
def _report(sub):
    p = sub.add_parser("report", help="rebuild a run's report.html (and the runs' index.html)")
    p.add_argument("run_folder", nargs="?", help="a run folder, runs/<name>/")
    p.add_argument("--index", nargs="?", const="runs", metavar="RUNS_DIR",
                   help="rebuild RUNS_DIR/index.html (default: runs; with a run folder: its parent)")

    def run(args):
        from pathlib import Path

        from robot_app.io.runs import run_folder_lock
        from robot_app.report import write_index, write_report

        if args.run_folder is None and args.index is None:
            raise UserError("give a run folder (runs/<name>) or --index [RUNS_DIR]")
        if args.run_folder is not None:
            folder = Path(args.run_folder)
            with run_folder_lock(folder):
                write_report(folder, print_fn=print)
            write_index(folder.parent if args.index is None else Path(args.index), print_fn=print)
        else:
            root = Path(args.index)
            if not root.is_dir():
                raise UserError(f"{root}: no such runs folder")
            write_index(root, print_fn=print)

    p.set_defaults(run=run)


@subcommand
def _studio(sub):
    p = sub.add_parser("studio", help="one browser page: draw takes, learn them, watch the robot run the field")
    p.add_argument("--skill", default="studio", help="skill name: demos/<skill>/, models/<skill>.pt (default: %(default)s)")
    p.add_argument("--host", default="127.0.0.1", help="interface to bind; 0.0.0.0 for a tablet on the LAN "
                                                       "(default: %(default)s)")
    p.add_argument("--port", type=int_between(0, 65535), default=0, help="port (default: 0 = any free port)")
    p.add_argument("--calibration", default="calibration/board.json",
                   help="board calibration, made if missing (default: %(default)s)")
    p.add_argument("--demos-dir", default="demos", help="root of the skill folders (default: %(default)s)")
    p.add_argument("--models-dir", default="models", help="where the skill's model goes (default: %(default)s)")
    p.add_argument("--runs-dir", default="runs", help="where executions are saved (default: %(default)s)")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seed of training (default: 0)")
    p.add_argument("--trace", help="write the live loops' tick stamps and the learn/run events here (JSON) at exit")
    p.add_argument("--video-size", type=_video_size, default=(1280, 720), metavar="WxH",
                   help="frame size of the review videos rendered on request (default: 1280x720)")
    p.add_argument("--video-fps", type=int_between(5, 60), default=30, metavar="N",
                   help="their frame rate (default: 30)")

    def run(args):
        from pathlib import Path

        from robot_app.io.paths import check_output_dir, check_output_file

        for folder, flag in ((args.demos_dir, "--demos-dir"), (args.models_dir, "--models-dir"),
                             (args.runs_dir, "--runs-dir")):
            check_output_dir(folder, flag)
        if args.trace:
            check_output_file(args.trace, (".json",), "--trace")
        from robot_app.studio.session import StudioRequest

        req = StudioRequest(skill=args.skill, host=args.host, port=args.port, calibration_path=Path(args.calibration),
                            demos_root=Path(args.demos_dir), models_root=Path(args.models_dir),
                            runs_root=Path(args.runs_dir), seed=args.seed, trace=Path(args.trace) if args.trace else None,
                            video_size=args.video_size, video_fps=args.video_fps)
        from robot_app.teleop.run import start_views

        camera = start_views("browser", False)[0]  # the camera view's process comes up while the rest loads
        from robot_app.modes.studio import run_studio

        run_studio(req, camera=camera)

    p.set_defaults(run=run)


@subcommand
def _demo(sub):
    p = sub.add_parser("demo", help="the main job end to end: calibrate, record a LASA shape, learn, execute, video")
    p.add_argument("--shape", help="LASA shape to record and learn (default: GShape; e.g. Sshape)")
    p.add_argument("--paper", action="store_true",
                   help="the paper's robot experiment instead: LASA Multi_Models_1 from 4 random starts")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seed of training and of the new start points")
    p.add_argument("--workers", type=int_at_least(1), help="render processes (default: CPU count, at most 4)")
    p.add_argument("--force", action="store_true", help="re-measure, re-record and re-train instead of reusing")
    add_progress_flags(p)

    def run(args):
        from robot_app.modes.demo import DEFAULT_SHAPE, PAPER_SHAPE, DemoRequest, run_demo

        if args.paper and args.shape:
            raise UserError(f"--paper runs the paper's experiment on {PAPER_SHAPE}; leave out --shape {args.shape}")
        run_demo(DemoRequest(shape=args.shape or DEFAULT_SHAPE, paper=args.paper, seed=args.seed, force=args.force,
                             workers=args.workers, progress=not args.quiet))

    p.set_defaults(run=run)
