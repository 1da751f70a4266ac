"""`execute` mode: a learned field drives the simulated pen on the board; log, summary, video.

Order of work: read and check the model (2-D, known units, certificate passed unless
``force``), the calibration and every start (on the board, reachable, the field's own path
too) before the arm moves; then simulate all starts (`robot_app.sim.executor`), write
``runs/<name>/log.npz`` and ``summary.json``, then render the review video from the log
(`robot_app.sim.review`).
"""

import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from robot_app.progress import progress_bar
from robot_app.board_model import check_model, default_placement, load_board_model, model_demos
from robot_app.errors import UserError
from robot_app.io.atomic import write_json_atomic, write_npz_compressed_atomic
from robot_app.io.paths import check_name_length, check_output_dir
from robot_app.io.runs import RunFolder
from robot_app.sim.run_metrics import control_step_timing, start_metrics

RUN_SCHEMA = "robot_app.run"
RUN_SCHEMA_VERSION = 1
RANDOM_MARGIN_M = 0.02  # random starts keep this far inside the board, m
RANDOM_MIN_GOAL_DIST_M = 0.05  # ... and at least this far from the goal, m
RANDOM_CANDIDATES = 8  # candidates drawn per requested random start
VIDEO_FPS = 30  # review video frame rate (execute --video-fps)
VIDEO_SIZE = (1280, 720)  # review video frame size, px (execute --video-size)
OFF_PLANE_FAIL_MM = 5.0  # a start whose pen leaves the plane by more than this (field or push) failed, mm
JOINT_SPEED_FAIL_RATIO = 1.0  # ... or whose joints ran faster than their URDF limits


@dataclass(frozen=True)
class ExecuteRequest:
    """Everything the execute mode was asked for."""

    model_path: Path
    starts: tuple = ()  # explicit start points (u, v), board m
    start_labels: tuple = None  # optional names of the explicit starts (default "given")
    from_demos: bool = False  # add the first point of every demonstration
    random: int = 0  # add this many seeded random start points
    seed: int = 0
    goal: tuple = None  # board point (u, v) of the attractor (default: see the module doc)
    scale: float = None  # board metres per model unit (default: 1 for m, 0.004 per mm)
    pushes: tuple = ()  # Push objects
    calibration_path: Path = Path("calibration/board.json")
    runs_root: Path = Path("runs")
    name: str = None  # run folder name (default: the model's file stem, numbered if taken)
    force: bool = False  # replace an existing --name folder (once the new run is complete)
    allow_uncertified: bool = False  # run a model whose stability certificate is missing or failed
    speed_scale: float = 1.0
    max_speed_m_s: float = None
    time_limit_s: float = 60.0
    control_hz: float = 250.0  # control loop and log rate (divides the 1 kHz physics)
    skip_infeasible: bool = False  # drop starts that fail the checks (reported) instead of stopping
    video: bool = True
    video_per_start: bool = False
    video_size: tuple = VIDEO_SIZE  # review video frame (width, height), px, even
    video_fps: int = VIDEO_FPS  # review video frame rate
    workers: int = None
    progress: bool = True
    grid: int = None  # run an N x N grid of starts over the board instead (robot_app.modes.grid)
    report: bool = True  # write report.html and refresh the runs' index.html
    executor: str = "process"  # where --grid jobs run: "process" (local pool of `workers`) or "ray"
    address: str = None  # with executor "ray": a running cluster (default: a local instance)


# ----- start points ---------------------------------------------------------------------------
def random_starts(n, rng, kin, board, field, model, config) -> list:
    """`n` seeded random starts on the board, in the model's region, reachable, with on-board paths."""
    from robot_app.sim.executor import plan

    half = board.size_m / 2 - RANDOM_MARGIN_M
    lo, hi = -half, half
    cert = getattr(model, "certificate", None) or {}
    if "box_lo" in cert:
        corners = field.placement.to_board(np.array([cert["box_lo"], cert["box_hi"]], dtype=float))
        lo, hi = np.maximum(lo, corners.min(axis=0)), np.minimum(hi, corners.max(axis=0))
    chosen = []
    for _ in range(RANDOM_CANDIDATES):
        for cand in rng.uniform(lo, hi, size=(n, 2)):
            if len(chosen) == n:
                return chosen
            if np.linalg.norm(cand - field.goal_board_m) < RANDOM_MIN_GOAL_DIST_M:
                continue
            if plan(kin, board, field, cand[None], config, skip_infeasible=True)[0]:
                chosen.append(cand)
    if len(chosen) < n:
        raise UserError(f"--random {n}: found only {len(chosen)} reachable start(s) with on-board paths in "
                        f"u {lo[0]:.3f}..{hi[0]:.3f}, v {lo[1]:.3f}..{hi[1]:.3f} m")
    return chosen


def gather_starts(req, kin, board, field, model, demos_board, config) -> tuple:
    """Start points (S, 2) and a label per start ("start", "demo 3", "random")."""
    starts = [np.asarray(s, dtype=float) for s in req.starts]
    labels = list(req.start_labels) if req.start_labels else ["given"] * len(starts)
    if len(labels) != len(starts):
        raise UserError(f"{len(labels)} start labels for {len(starts)} starts")
    if req.from_demos:
        if not demos_board:
            src = (getattr(model, "provenance", {}) or {}).get("source", "?")
            raise UserError(f"{req.model_path}: --from-demos: the model's demonstrations ({src}) were not found")
        starts += [d[0] for d in demos_board]
        labels += [f"demo {i + 1}" for i in range(len(demos_board))]
    if req.random:
        if req.random < 0:
            raise UserError(f"--random {req.random} must be >= 0")
        rnd = random_starts(req.random, np.random.default_rng(req.seed), kin, board, field, model, config)
        starts += rnd
        labels += ["random"] * len(rnd)
    if not starts:
        raise UserError("no start points: give --start U,V (repeatable), --from-demos or --random N")
    return np.array(starts), labels


# ----- run folder ------------------------------------------------------------------------------
def check_outputs(runs_root, name, force: bool) -> None:
    """The run folder's root and name, checked before anything is read or simulated."""
    check_output_dir(runs_root, "--runs-dir")
    if name is not None:
        if not name or "/" in name or name.startswith("."):
            raise UserError(f"--name {name!r}: expected a plain folder name")
        check_name_length(name, "--name")
        folder = Path(runs_root) / name
        if folder.exists() and not force:
            raise UserError(f"{folder}: exists; pass --force to replace it or choose another --name")


def free_run_folder(root, stem: str) -> Path:
    """``root/stem``, or ``root/stem_2``, ``root/stem_3``, ... whichever does not exist yet."""
    folder, k = Path(root) / stem, 2
    while folder.exists():
        folder, k = Path(root) / f"{stem}_{k}", k + 1
    return folder


def report_failures(st: dict, p_board_m, board) -> None:
    """Mark a start failed (not converged) if it left the board, broke a joint limit or left the plane.

    Parameters
    ----------
    st : dict
        The start's metrics (`start_metrics`), updated in place: ``failures`` (list of str).
    p_board_m : ndarray (K, 2)
        The start's logged pen positions, board m.
    board : BoardFrame
    """
    failures = []
    off = ~board.contains(p_board_m)
    if off.any():
        u, v = p_board_m[np.argmax(off)]
        failures.append(f"left the board at (u, v) = ({u:.3f}, {v:.3f}) m")
    ratio = st["peak_joint_speed_ratio_whole_start"]
    if ratio > JOINT_SPEED_FAIL_RATIO:
        failures.append(f"joint speed {ratio:.2f}x the limit")
    if st["min_joint_margin_rad"] < 0:
        failures.append(f"joint limit exceeded by {-st['min_joint_margin_rad']:.3f} rad")
    lift = max(st["max_off_plane_mm"] or 0.0, st.get("max_off_plane_during_push_mm", 0.0))
    if lift > OFF_PLANE_FAIL_MM:
        failures.append(f"pen {lift:.1f} mm off the board's plane (tolerance {OFF_PLANE_FAIL_MM:g} mm)")
    st["failures"] = failures
    st["converged"] = st["converged"] and not failures


# ----- video ----------------------------------------------------------------------------------
def video_captions(a, ticks, starts, labels, goal_board_m, model_label) -> list:
    """The caption line of each frame: model, start k/N (1-based), field time, distance to the goal, phase."""
    from robot_app.sim.executor import FIELD, PHASE_NAMES, PUSH

    field_t0 = {}
    for i in range(len(starts)):
        f = np.flatnonzero((a["start"] == i) & (a["phase"] == FIELD))
        field_t0[i] = a["t_s"][f[0]] if len(f) else np.inf
    captions = []
    for k in ticks:
        i, phase = int(a["start"][k]), int(a["phase"][k])
        t_field = a["t_s"][k] - field_t0[i]
        when = f"field t {t_field:5.2f} s" if t_field >= 0 else "field t   -  "
        dist_mm = np.linalg.norm(a["p_board_m"][k] - goal_board_m) * 1e3
        captions.append(f"{model_label}  |  start {i + 1}/{len(starts)} ({labels[i]})  |  {when}  |  "
                        f"{dist_mm:6.1f} mm to goal  |  {'PUSH' if phase == PUSH else PHASE_NAMES[phase]}")
    return captions


def build_video(folder, a, starts, labels, field, demos_board, board, scene_config, model_label, per_start,
                workers, progress, size=VIDEO_SIZE, fps=VIDEO_FPS) -> dict:
    """Render the review video(s) of a run from its log arrays (`size` (w, h) px, `fps`)."""
    from robot_app.io.video import frame_ticks
    from robot_app.report.data import per_start_video_name
    from robot_app.report.figures import start_colours
    from robot_app.sim.executor import PUSH
    from robot_app.sim.review import (INK_CONTACT_M, VideoJob, board_background, ink_strokes, push_directions,
                                      render_videos, review_camera, video_layout)

    touching = np.abs(a["w_board_m"]) <= INK_CONTACT_M
    ink_w, ink_b, ink_t, ink_brk = ink_strokes(a["tip_world_m"], a["p_board_m"], touching)
    if per_start:
        groups = [np.flatnonzero(a["start"] == i) for i in range(len(starts))]
        ticks = [frame_ticks(a["t_s"], fps, a["t_s"][g[0]], a["t_s"][g[-1]]) for g in groups]
        paths = [folder / per_start_video_name(i) for i in range(len(starts))]
    else:
        ticks, paths = [frame_ticks(a["t_s"], fps)], [folder / "video.mp4"]
    tick = np.concatenate(ticks)
    layout = video_layout(size[0], size[1], board.size_m)
    bx, by, bw, bh = layout.board
    background = board_background(field.velocity, board.size_m, demos_board, field.goal_board_m, (bw, bh))
    push_dir = push_directions(a["p_board_m"], a["phase"] == PUSH)
    colours = [tuple(int(round(255 * c)) for c in rgba[:3]) for rgba in start_colours(len(starts))]
    job = VideoJob(scene_config=replace(scene_config, gui=False), layout=layout,
                   robot_camera=review_camera(scene_config.board, layout.robot[2], layout.robot[3]),
                   board_size_m=tuple(board.size_m), q_rad=a["q_rad"][tick], tick=tick, start=a["start"][tick],
                   captions=video_captions(a, tick, starts, labels, field.goal_board_m, model_label),
                   pen_board_m=a["p_board_m"][tick], push_dir=push_dir[tick], ink_world_m=ink_w, ink_board_m=ink_b,
                   ink_tick=ink_t, ink_break=ink_brk, ink_start=a["start"][ink_t].astype(int), start_rgb=colours,
                   start_names=[f"{i + 1} {lab}" for i, lab in enumerate(labels)], background_rgb=background)
    bounds = np.cumsum([0] + [len(t) for t in ticks])
    outputs = [(pth, int(bounds[j]), int(bounds[j + 1])) for j, pth in enumerate(paths)]
    stats = render_videos(job, outputs, fps, workers=workers, progress=progress)
    stats.update({"files": [str(pth) for pth in paths], "fps": fps, "width": layout.width, "height": layout.height,
                  "wall_over_duration": stats["wall_s"] / stats["video_s"]})
    return stats


# ----- the mode -------------------------------------------------------------------------------
def run_execute(req: ExecuteRequest, model=None, print_fn=print) -> dict:
    """Execute a model from every start; returns the summary dict (also written to summary.json).

    `model` may be given as an object (``velocity``, ``goal``, ``units``, ``certificate``,
    ``provenance``) instead of being read from ``req.model_path`` (which then only names it).
    """
    check_outputs(req.runs_root, req.name, req.force)  # before the slow imports below
    if req.grid is None and (req.executor != "process" or req.address is not None):
        raise UserError("--executor and --address apply to --grid runs only")
    import torch

    from robot_app.robot.field import BoardField
    from robot_app.robot.kinematics import PandaKinematics
    from robot_app.sim.executor import ExecuteConfig, Executor, check_pushes, plan
    from robot_app.sim.scene import Scene
    from robot_app.sim.scene import load_calibration_for_sim

    if req.grid is not None:
        return run_grid(req, print_fn)
    torch.set_num_threads(1)
    model = load_board_model(req.model_path, req.allow_uncertified) if model is None else \
        check_model(model, req.model_path, req.allow_uncertified)
    cal, scene_config = load_calibration_for_sim(req.calibration_path)
    placement = default_placement(model, req.scale, req.goal)
    field = BoardField(model, placement, req.speed_scale, req.max_speed_m_s)
    config = ExecuteConfig(time_limit_s=req.time_limit_s, control_hz=req.control_hz)
    kin = PandaKinematics(pen_offset_m=cal.pen_offset_m)
    demos_board = [placement.to_board(d) for d in model_demos(model)]
    starts, labels = gather_starts(req, kin, cal.board, field, model, demos_board, config)
    for ps in req.pushes:
        if ps.start is not None and not 0 <= ps.start < len(starts):
            raise UserError(f"--push ...,{ps.start + 1}: there are starts 1..{len(starts)}")
    requested = starts
    kept, q_hover, rollouts, skipped = plan(kin, cal.board, field, starts, config, req.skip_infeasible)
    for i, why in skipped:
        print_fn(f"skipping start {i + 1} ({labels[i]}): {why}")
    if not kept:
        raise UserError("no feasible start points left (all skipped)")
    starts, labels = starts[kept], [labels[i] for i in kept]
    pushes = [replace(ps, start=kept.index(ps.start)) if ps.start is not None else ps
              for ps in req.pushes if ps.start is None or ps.start in kept]
    check_pushes(kin, cal.board, pushes, rollouts, config)

    with RunFolder(req.runs_root, req.name, Path(req.model_path).stem, req.force) as run:
        folder = run.path
        wall0 = time.perf_counter()
        with Scene(scene_config) as scene, progress_bar(len(starts), "execute", "start", disable=not req.progress) as bar:
            def start_done(t_s):
                bar.set_postfix_str(f"simulated {t_s:.1f} s")
                bar.update()

            ex = Executor(scene, kin, cal.board, field, config, on_start_done=start_done)
            outcomes = ex.run(starts, q_hover, pushes)
            sim_s = scene.time_s
        loop_wall = time.perf_counter() - wall0
        a = ex.log.arrays()
        per_start = start_summaries(a, starts, labels, outcomes, rollouts, field, kin, config, cal.board)
        skipped_list = [{"index_requested": i, "start_board_m": requested[i].tolist(), "reason": why}
                        for i, why in skipped]
        summary = run_summary(req, model, cal, scene_config, field, config, pushes, skipped_list, per_start, a,
                              sim_s, loop_wall)
        write_run_files(folder, a, starts, field.goal_board_m, rollouts, summary)
        if req.video:
            summary["video"] = build_video(folder, a, starts, labels, field, demos_board, cal.board, scene_config,
                                           Path(req.model_path).name, req.video_per_start, req.workers, req.progress,
                                           req.video_size, req.video_fps)
            summary["video"]["files"] = [str(run.final / Path(f).name) for f in summary["video"]["files"]]
            write_json_atomic(folder / "summary.json", summary)
        run.commit()  # in place; the lock is kept while the report is written
        summary["folder"] = str(run.final)
        print_fn(format_summary(summary))
        if req.report:
            write_reports(run.final, model, print_fn)
    return summary


def start_summaries(a, starts, labels, outcomes, rollouts, field, kin, config, board) -> list:
    """The ``starts`` entries of a run's summary: per-start figures, failures marked (`report_failures`)."""
    per_start = [{"index": i, "number": i + 1, "label": labels[i], "start_board_m": np.asarray(starts[i]).tolist(),
                  **start_metrics(a, i, outcomes[i], rollouts[i], field, kin, config)} for i in range(len(starts))]
    for i, st in enumerate(per_start):
        report_failures(st, a["p_board_m"][a["start"] == i], board)
    return per_start


def write_run_files(folder: Path, a: dict, starts, goal_board_m, rollouts, summary: dict) -> None:
    """A run's ``log.npz`` (the log's arrays, the starts, the goal, the field's own rollouts) and ``summary.json``."""
    write_npz_compressed_atomic(folder / "log.npz", **a, starts_board_m=starts, goal_board_m=goal_board_m,
                                **{f"rollout_{i:02d}_board_m": r for i, r in enumerate(rollouts)})
    write_json_atomic(folder / "summary.json", summary)


def write_reports(folder: Path, model, print_fn) -> None:
    """The run's ``report.html`` and the refreshed ``index.html`` of its runs folder."""
    from robot_app.report import write_index, write_report

    write_report(folder, model=model, print_fn=print_fn)
    try:
        write_index(folder.parent, print_fn=print_fn)
    except UserError as e:  # the run and its report are in place; only the list of runs is not refreshed
        print_fn(f"runs index not refreshed: {e}")


def grid_cell_label(i: int, n: int) -> str:
    """Label of grid cell `i` (row by row from the bottom left) of an n x n grid: "row r col c", 1-based."""
    return f"row {i // n + 1} col {i % n + 1}"


def run_grid(req: ExecuteRequest, print_fn=print) -> dict:
    """``execute --grid N``: an N x N grid of starts over the board, simulated in parallel processes."""
    from robot_app.modes.grid import (GridInputs, GridSettings, default_workers, grid_points, grid_run_parts, merge_logs,
                                model_file, run_grid_jobs)
    from robot_app.robot.field import BoardField
    from robot_app.robot.kinematics import PandaKinematics
    from robot_app.sim.executor import ExecuteConfig, check_point
    from robot_app.sim.scene import load_calibration_for_sim

    if req.starts or req.from_demos or req.random:
        raise UserError("--grid N replaces the start points: drop --start, --from-demos and --random")
    if any(ps.start is not None for ps in req.pushes):
        raise UserError("--grid N: a push applies to every grid start (--push T,DU,DV without a start index)")
    check_outputs(req.runs_root, req.name, req.force)
    model = load_board_model(model_file(req.model_path), req.allow_uncertified)
    cal, scene_config = load_calibration_for_sim(req.calibration_path)
    placement = default_placement(model, req.scale, req.goal)
    field = BoardField(model, placement, req.speed_scale, req.max_speed_m_s)
    config = ExecuteConfig(time_limit_s=req.time_limit_s, rest_s=0.0, control_hz=req.control_hz)
    starts = grid_points(req.grid, cal.board.size_m)
    check_point(PandaKinematics(pen_offset_m=cal.pen_offset_m), cal.board, field.goal_board_m, "the goal")
    settings = GridSettings(scale=placement.scale_m_per_unit, goal_board_m=tuple(placement.goal_board_m.tolist()),
                            speed_scale=req.speed_scale, max_speed_m_s=req.max_speed_m_s,
                            time_limit_s=req.time_limit_s, control_hz=req.control_hz, pushes=tuple(req.pushes))
    wall0, cpu0 = time.perf_counter(), time.process_time()
    workers = default_workers() if req.workers is None else req.workers
    inputs = GridInputs.from_files(req.model_path, req.calibration_path)
    results = run_grid_jobs(inputs, starts, settings, workers, req.progress, req.executor, req.address)
    wall_s = time.perf_counter() - wall0
    kept, metrics, logs, rollouts, skipped = grid_run_parts(starts, results)
    if not kept:
        raise UserError(f"--grid {req.grid}: every start failed the reach checks")
    a = merge_logs(logs)
    cell_labels = [grid_cell_label(i, req.grid) for i in kept]
    per_start = [{"index": j, "number": j + 1, "label": cell_labels[j], "start_board_m": starts[i].tolist(), **m}
                 for j, (i, m) in enumerate(zip(kept, metrics))]
    skipped_list = [{"index_requested": i, "start_board_m": starts[i].tolist(), "reason": why} for i, why in skipped]
    summary = run_summary(req, model, cal, scene_config, field, config, req.pushes, skipped_list, per_start, a,
                          sum(r.get("simulated_s", 0.0) for r in results), wall_s)
    summary["grid"] = {"n": req.grid, "requested": len(starts), "executed": len(kept), "skipped": len(skipped),
                       "converged": sum(m["converged"] for m in metrics), "workers": workers,
                       "executor": req.executor,
                       "wall_s": wall_s, "cpu_s_workers": sum(r["cpu_s"] for r in results),
                       "cpu_s_parent": time.process_time() - cpu0, "log_stride_ticks": settings.log_stride}
    summary["control_step_note"] = f"from every {settings.log_stride}th logged tick; per-start figures use every tick"
    kept_starts = starts[kept]
    with RunFolder(req.runs_root, req.name, Path(req.model_path).stem, req.force) as run:
        folder = run.path
        write_run_files(folder, a, kept_starts, field.goal_board_m, rollouts, summary)
        if req.video:
            demos_board = [placement.to_board(d) for d in model_demos(model)]
            summary["video"] = build_video(folder, a, kept_starts, cell_labels, field, demos_board,
                                           cal.board, scene_config, Path(req.model_path).name, req.video_per_start,
                                           req.workers, req.progress, req.video_size, req.video_fps)
            summary["video"]["files"] = [str(run.final / Path(f).name) for f in summary["video"]["files"]]
            write_json_atomic(folder / "summary.json", summary)
        run.commit()  # in place; the lock is kept while the report is written
        summary["folder"] = str(run.final)
        print_fn(format_summary(summary))
        g = summary["grid"]
        print_fn(f"grid {req.grid}x{req.grid}: {g['executed']} executed ({g['converged']} converged), {g['skipped']} "
                 f"skipped; {wall_s:.1f} s wall, {g['cpu_s_workers']:.1f} s CPU in the simulation processes")
        if req.report:
            write_reports(run.final, model, print_fn)
    return summary


CERTIFICATE_KEYS = ("passed", "det_min", "det_max", "converged_fraction", "starts", "tolerance", "units",
                    "convergence_time_bound_s")  # the model certificate's entries a run summary repeats


def model_info(model, path) -> dict:
    """The model's entry of a run summary: file, method, preset, units, goal, source, certificate."""
    prov = getattr(model, "provenance", {}) or {}
    cert = getattr(model, "certificate", None)
    return {"path": str(path), "method": getattr(model, "method", None), "preset": prov.get("preset"),
            "units": model.units, "goal_model": np.asarray(model.goal).tolist(), "provenance_source": prov.get("source"),
            "certificate_passed": (cert or {}).get("passed") is True,
            "certificate": {k: cert[k] for k in CERTIFICATE_KEYS if k in cert} if isinstance(cert, dict) else None}


REQUEST_DIGEST_EXCLUDES = ("model_path", "calibration_path", "runs_root", "name", "force", "workers", "progress",
                           "report", "executor", "address")  # where and how a run is made, not what it shows


def run_inputs(req: ExecuteRequest) -> dict:
    """Digests of what a run shows: the model file, the calibration file and the request (starts, pushes, settings).

    Two runs with equal digests show the same thing; `demo` reuses such a run instead of rendering it again.
    """
    import hashlib
    import json

    from robot_app.io.calibration import file_sha256

    request = {k: getattr(req, k) for k in req.__dataclass_fields__ if k not in REQUEST_DIGEST_EXCLUDES}
    request["pushes"] = [vars(ps) for ps in req.pushes]
    text = json.dumps(request, sort_keys=True, default=lambda x: np.asarray(x).tolist())
    return {"model_sha256": file_sha256(req.model_path), "calibration_sha256": file_sha256(req.calibration_path),
            "request_sha256": hashlib.sha256(text.encode()).hexdigest()}


def run_info() -> dict:
    """How and when the run was made: the command line, the UTC date, software versions."""
    import platform
    import shlex
    from importlib.metadata import PackageNotFoundError, version

    from robot_app import __version__

    versions = {"robot_app": __version__, "python": platform.python_version()}
    for dist in ("numpy", "torch", "pybullet", "pin", "matplotlib"):
        try:
            versions[dist] = version(dist)
        except PackageNotFoundError:
            pass
    return {"command": "python -m robot_app " + shlex.join(sys.argv[1:]) if sys.argv[0].endswith("__main__.py")
            else shlex.join(sys.argv), "date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
            "versions": versions}


def run_summary(req, model, cal, scene_config, field, config, pushes, skipped_list, per_start, a, sim_s,
                loop_wall) -> dict:
    """The ``summary.json`` of a run (see the README's execute section)."""
    from robot_app.io.calibration import file_sha256
    from robot_app.sim.executor import FIELD

    summary = {
        "schema": RUN_SCHEMA, "schema_version": RUN_SCHEMA_VERSION,
        "inputs": run_inputs(req) if Path(req.model_path).is_file() else None,
        "model": model_info(model, req.model_path),
        "placement": {"scale_m_per_unit": field.placement.scale_m_per_unit,
                      "goal_board_m": field.placement.goal_board_m.tolist()},
        "field_options": {"speed_scale": field.speed_scale, "max_speed_m_s": field.max_speed_m_s},
        "calibration": {"path": str(req.calibration_path), "sha256": file_sha256(req.calibration_path),
                        "T_base_board": cal.board.T_world_board.tolist(), "board_size_m": list(cal.board.size_m)},
        "config": {"time_limit_s": config.time_limit_s, "goal_tol_mm": config.goal_tol_m * 1e3,
                   "speed_tol_mm_s": config.speed_tol_m_s * 1e3, "control_hz": config.control_hz, "physics_hz": scene_config.sim_hz,
                   "control": {k: getattr(config.control, k) for k in config.control.__dataclass_fields__}},
        "pushes": [vars(ps) for ps in pushes],
        "skipped_starts": skipped_list,
        "all_converged": all(s["converged"] for s in per_start),
        "max_final_error_mm": max(s["final_error_mm"] for s in per_start),
        "max_deviation_from_rollout_mm": max((s["max_deviation_from_rollout_mm"] or 0.0) for s in per_start),
        "max_off_plane_mm": max((s["max_off_plane_mm"] or 0.0) for s in per_start),
        "control_step": control_step_timing(a, a["phase"] == FIELD),
        "simulated_s": sim_s, "control_loop_wall_s": loop_wall,
        "starts": per_start,
        "run": run_info(),
    }
    return summary


def format_summary(s: dict) -> str:
    """A few lines for the terminal."""
    lines = [f"{'start':>5} {'label':>8} {'u,v (m)':>16} {'conv':>5} {'final mm':>8} {'t conv s':>8} "
             f"{'dev mm':>7} {'off-plane mm':>12} {'joint spd':>9}"]
    for st in s["starts"]:
        t = st["time_to_converge_s"]
        dev = st["max_deviation_from_rollout_mm"]
        lines.append(f"{st['index'] + 1:>5} {st['label']:>8} {st['start_board_m'][0]:+.3f},{st['start_board_m'][1]:+.3f} "
                     f"{'yes' if st['converged'] else 'NO':>5} {st['final_error_mm']:8.3f} "
                     f"{(f'{t:.2f}' if t is not None else '-'):>8} {(f'{dev:.3f}' if dev is not None else '-'):>7} "
                     f"{(st['max_off_plane_mm'] or 0):12.4f} {(st['peak_joint_speed_ratio'] or 0):9.2f}")
        if st.get("failures"):
            lines.append(f"{'':>5} failed: {'; '.join(st['failures'])}")
    cs = s["control_step"]
    lines.append(f"control step median {cs.get('median_us', float('nan')):.0f} us (field "
                 f"{cs.get('field_median_us', float('nan')):.0f}, FK+J {cs.get('kinematics_median_us', float('nan')):.0f}, "
                 f"DLS {cs.get('dls_median_us', float('nan')):.0f}); simulated {s['simulated_s']:.1f} s in "
                 f"{s['control_loop_wall_s']:.1f} s wall")
    folder = Path(s["folder"])
    lines.append(f"wrote {folder / 'log.npz'}, {folder / 'summary.json'}")
    if "video" in s:
        v = s["video"]
        lines.append(f"wrote {', '.join(v['files'])} ({v['frames']} frames, {v['video_s']:.1f} s of video in "
                     f"{v['wall_s']:.1f} s wall, {v['workers']} render processes)")
    return "\n".join(lines)
