"""`demo` mode: the main job on an embedded default, end to end, in one command.

``python -m robot_app demo``: calibrate the board (if no calibration exists), record a LASA
shape through the robot (all its demos, unless the skill folder exists), learn it (unless
the model exists), then execute it from every demo start, three seeded new starts and one
push, and write the run's log, summary and review video.

``python -m robot_app demo --paper``: the paper's robot experiment (its Fig. 5): a model of
LASA's Multi_Models_1 executed on the board from four random start points, video included.

Existing calibration, demos and models are reused, never overwritten without ``--force``.
"""

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

DEFAULT_SHAPE = "GShape"
PAPER_SHAPE = "Multi_Models_1"
NEW_STARTS = 3  # seeded random start points besides the demos' own
PAPER_STARTS = 4
PUSH_T_S = 1.0  # the push comes this long into the last start's field phase, s
PUSH_M = 0.04  # and moves the pen this far towards the board centre, m


@dataclass(frozen=True)
class DemoRequest:
    """What the demo was asked for."""

    shape: str = DEFAULT_SHAPE
    paper: bool = False
    calibration_path: Path = Path("calibration/board.json")
    demos_root: Path = Path("demos")
    models_root: Path = Path("models")
    runs_root: Path = Path("runs")
    seed: int = 0
    force: bool = False
    workers: int = None
    progress: bool = True


def ensure_calibration(req, say) -> None:
    from robot_app.sim.scene import default_board
    from robot_app.modes.calibrate import run_calibrate

    if req.calibration_path.is_file() and not req.force:
        say(f"calibration: using {req.calibration_path}")
        return
    cal = run_calibrate(req.calibration_path, default_board(), default_board(), force=True, progress=req.progress)
    say(f"calibration: touched the board {len(cal.points_base_m)} times, plane fit rms {cal.fit_rms_m * 1e3:.4f} mm "
        f"-> {req.calibration_path}")


def ensure_demos(req, say) -> Path:
    from robot_app.io.demos import demo_files
    from robot_app.modes.record import RecordRequest, run_record

    folder = req.demos_root / req.shape
    if folder.is_dir() and demo_files(folder) and not req.force:
        say(f"demos: using {folder}/ ({len(demo_files(folder))} demos)")
        return folder
    out = run_record(RecordRequest(source=f"lasa:{req.shape}", skill=req.shape, demos_root=req.demos_root,
                                   calibration_path=req.calibration_path, seed=req.seed, force=req.force,
                                   progress=req.progress))
    say(f"demos: recorded {len(out['files'])} demos of LASA {req.shape} through the robot -> {folder}/")
    return folder


def ensure_model(req, say, out: Path, **source) -> Path:
    from robot_app.modes.learn import learn

    if out.is_file() and not req.force:
        say(f"model: using {out}")
        return out
    learn(out, seed=req.seed, force=True, progress=req.progress, print_fn=say, **source)
    return out


def push_towards_centre(start_board_m, t_s=PUSH_T_S, distance_m=PUSH_M, index=None):
    """A push of `distance_m` from `start_board_m` towards the board centre (stays on the board)."""
    from robot_app.sim.executor import Push

    d = -np.asarray(start_board_m, dtype=float)
    d = d / max(np.linalg.norm(d), 1e-9) * distance_m
    return Push(t_s, float(d[0]), float(d[1]), index)


def run_demo(req: DemoRequest, say=print) -> dict:
    """Run the whole demo; returns the execute summary."""
    from robot_app.modes.execute import ExecuteRequest

    ensure_calibration(req, say)
    if req.paper:
        model = ensure_model(req, say, req.models_root / f"lasa_{PAPER_SHAPE}.pt", lasa_shape=PAPER_SHAPE)
        execute = ExecuteRequest(model_path=model, random=PAPER_STARTS, seed=req.seed,
                                 calibration_path=req.calibration_path, runs_root=req.runs_root,
                                 workers=req.workers, progress=req.progress)
        return _reuse_or_execute(req, execute, f"paper_{PAPER_SHAPE}", say, f"{PAPER_STARTS} random starts")
    folder = ensure_demos(req, say)
    model = ensure_model(req, say, req.models_root / f"{req.shape}.pt", source_folder=folder)
    base = ExecuteRequest(model_path=model, from_demos=True, random=NEW_STARTS, seed=req.seed,
                          calibration_path=req.calibration_path, runs_root=req.runs_root,
                          workers=req.workers, progress=req.progress, skip_infeasible=True)
    starts, labels = _planned_starts(base)
    push = push_towards_centre(starts[-1], index=len(starts) - 1)
    execute = replace(base, starts=tuple(map(tuple, starts)), start_labels=tuple(labels), from_demos=False, random=0,
                      pushes=(push,))
    return _reuse_or_execute(req, execute, f"demo_{req.shape}", say,
                             f"{len(starts)} starts ({len(starts) - NEW_STARTS} demo starts, {NEW_STARTS} new), push "
                             f"of ({push.du_m:+.3f}, {push.dv_m:+.3f}) m at {push.t_s:g} s into the last one")


def up_to_date_run(runs_root: Path, stem: str, execute) -> Path | None:
    """The newest complete run ``runs_root/stem[_N]`` made from the same model, calibration and request, or None.

    Complete: its summary has the same input digests (`run_inputs`), and its video and report exist.
    """
    import json
    import re

    from robot_app.modes.execute import run_inputs

    wanted = run_inputs(execute)
    found = []
    for folder in Path(runs_root).glob(f"{stem}*"):
        if not re.fullmatch(re.escape(stem) + r"(_\d+)?", folder.name):
            continue
        try:
            s = json.loads((folder / "summary.json").read_text())
        except (OSError, ValueError):
            continue
        videos = (s.get("video") or {}).get("files") or []
        if (isinstance(s, dict) and s.get("inputs") == wanted and videos and (folder / "report.html").is_file()
                and all((folder / Path(f).name).is_file() for f in videos)):
            found.append((folder.stat().st_mtime, folder))
    return max(found)[1] if found else None


def _reuse_or_execute(req, execute, stem: str, say, what: str) -> dict:
    """Run `execute` into a new ``stem[_N]`` folder, unless an up-to-date run exists (and not ``--force``)."""
    import json

    from robot_app.modes.execute import free_run_folder, run_execute

    if not req.force:
        folder = up_to_date_run(req.runs_root, stem, execute)
        if folder is not None:
            say(f"execute: {folder}/ is up to date (same model, calibration and starts: their digests match); "
                f"reusing its log, video and report instead of rendering again (--force renders again)")
            say(f"open {folder / 'report.html'}")
            return {**json.loads((folder / "summary.json").read_text()), "folder": str(folder), "reused": True}
    say(f"execute: {what}")
    return run_execute(replace(execute, name=free_run_folder(req.runs_root, stem).name), print_fn=say)


def _planned_starts(req):
    """The start points (S, 2) and labels `run_execute` would gather for `req`."""
    from robot_app.board_model import default_placement, load_board_model, model_demos
    from robot_app.modes.execute import gather_starts
    from robot_app.io.calibration import load_calibration
    from robot_app.robot.field import BoardField
    from robot_app.robot.kinematics import PandaKinematics
    from robot_app.sim.executor import ExecuteConfig

    model = load_board_model(req.model_path, req.allow_uncertified)
    cal = load_calibration(req.calibration_path)
    placement = default_placement(model, req.scale, req.goal)
    field = BoardField(model, placement)
    demos_board = [placement.to_board(d) for d in model_demos(model)]
    return gather_starts(req, PandaKinematics(pen_offset_m=cal.pen_offset_m), cal.board, field, model, demos_board,
                         ExecuteConfig(time_limit_s=req.time_limit_s))
