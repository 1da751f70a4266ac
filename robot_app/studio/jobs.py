"""The studio's slow work, in worker processes, so that the page and the physics never wait.

- `learn_job`: `robot_app.modes.learn.learn` (the default preset, the model and its sidecars
  written as ``learn`` writes them), then the field's image (`fieldview`). Training-log rows
  and printed lines stream to the studio through a queue as they are made.
- `save_run_job`: a live execution's ``log.npz``, ``summary.json`` and ``report.html`` in
  ``runs/studio_<skill>_NNN/``, computed as ``execute`` computes them.
- `video_job`: the review video of a saved run, on request.

Each `Worker` is one spawned process (a fresh interpreter, no physics client or threads
inherited) started with the studio and kept warm (torch and the simulator imported before the
first job), at a lower scheduling priority than the live loop: the loop's thread runs at
`LOOP_NICE` where that is allowed, the workers at 0 (as other programs); else the workers step
back to `WORKER_NICE_BEHIND`.
"""

import contextlib
import multiprocessing as mp
import os
import queue as queue_mod
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from robot_app.errors import UserError

LOOP_NICE = -5  # the live loop's thread asks for this priority (needs the privilege; else the workers step back)
WORKER_NICE_BEHIND = 5  # ... workers then run at this nice value instead of 0, behind the loop
_progress = None  # the worker's end of the progress queue (set by `_init_worker`)


def raise_loop_priority() -> bool:
    """Give the calling thread (the live loop; Linux nice values are per thread) `LOOP_NICE`; False if not allowed."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, LOOP_NICE)
    except (OSError, AttributeError):
        return False
    return True


def _init_worker(progress_queue, warm: str, nice: int) -> None:
    from robot_app.signals import leave_interrupts_to_parent

    global _progress
    _progress = progress_queue
    leave_interrupts_to_parent()
    try:  # a raised (negative) nice inherited from the loop's thread goes back; raising a nice value is always allowed
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError:
        pass
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401  (the field's image and the reports draw with it)
    import torch

    torch.set_num_threads(1)
    if warm == "learn":
        import robot_app.modes.learn  # noqa: F401
        import robot_app.ds.train  # noqa: F401
    if warm == "sim":
        import robot_app.sim.scene  # noqa: F401  (pybullet, pinocchio)
        import robot_app.modes.execute  # noqa: F401


def _post(message: dict) -> None:
    if _progress is not None:
        _progress.put(message)


def _ready() -> bool:
    return True


class Worker:
    """One warm worker process; `submit` a job function, read its streamed messages with `messages`."""

    def __init__(self, name: str, warm: str, nice: int = 0):
        ctx = mp.get_context("spawn")
        self.name = name
        self.queue = ctx.Queue()
        self.pool = ProcessPoolExecutor(max_workers=1, mp_context=ctx, initializer=_init_worker,
                                        initargs=(self.queue, warm, nice))
        self.warm = self.pool.submit(_ready)

    def submit(self, fn, *args, **kwargs):
        return self.pool.submit(fn, *args, **kwargs)

    def messages(self, timeout_s: float):
        """The next streamed message, or None after `timeout_s`."""
        try:
            return self.queue.get(timeout=timeout_s)
        except queue_mod.Empty:
            return None

    def close(self, abandon: bool) -> None:
        """Stop the process: at once (`abandon`: a training is dropped, its files staged aside
        are never moved in) or after the jobs submitted (a run being written is finished)."""
        if abandon:
            for process in list((getattr(self.pool, "_processes", None) or {}).values()):
                process.terminate()
        self.pool.shutdown(wait=True, cancel_futures=abandon)
        self.queue.close()


# ----- learning ---------------------------------------------------------------------------------
def learn_job(model_path, folder, preset: str, seed: int, force: bool, board_size_m) -> dict:
    """Train, certify and save a skill's model.

    As soon as training ends, before the certificate, the field's image
    (`fieldview.field_overlay_png`) is streamed as a ``field`` message (``png``, ``extent``,
    ``goal_board_m``), so the page shows the field while it is being certified. Returns a dict
    with ``error`` (a one-line problem) or ``passed``, ``failed_checks``, ``text`` (the
    certificate's lines) and ``train_s``.
    """
    from robot_app.board_model import default_placement
    from robot_app.ds.stability import format_certificate
    from robot_app.modes.learn import learn
    from robot_app.robot.field import BoardField
    from robot_app.studio.fieldview import field_overlay_png

    def row(r):
        phase, it, loss, val = r[:4]
        _post({"type": "progress", "phase": phase, "iteration": int(it), "loss": float(loss), "val": float(val)})

    def trained(model):
        _post({"type": "line", "text": "drawing the field; certifying it"})
        field = BoardField(model, default_placement(model))
        png, extent = field_overlay_png(field, board_size_m)
        _post({"type": "field", "png": png, "extent": list(extent), "goal_board_m": field.goal_board_m.tolist()})

    try:
        # One fit, not the preset's side-by-side candidates: the live loop, the camera view and the
        # browser already keep about one core busy, and the field should appear as soon as it can.
        model = learn(model_path, source_folder=folder, preset_name=preset, seed=seed, force=force, progress=False,
                      overrides=("train.candidates=1",),
                      print_fn=lambda text: _post({"type": "line", "text": str(text)}), on_progress=row,
                      on_trained=trained)
    except UserError as e:
        return {"error": " ".join(str(e).split())}
    cert = model.certificate
    return {"passed": bool(cert["passed"]), "failed_checks": list(cert.get("failed_checks", [])),
            "text": format_certificate(cert), "train_s": model.training.get("seconds")}


# ----- runs -------------------------------------------------------------------------------------
def numbered_run_name(root, stem: str) -> str:
    """The first ``stem_NNN`` (001, 002, ...) that names no folder in `root` yet."""
    k = 1
    while (Path(root) / f"{stem}_{k:03d}").exists():
        k += 1
    return f"{stem}_{k:03d}"


@contextlib.contextmanager
def numbered_run_folder(root, stem: str):
    """A claimed `RunFolder` ``root/stem_NNN`` (the first free number; a number another process
    claims first is skipped)."""
    from robot_app.io.runs import RunFolder

    while True:
        name = numbered_run_name(root, stem)
        run = RunFolder(root, name, stem)
        try:
            run.__enter__()
            break
        except UserError:
            if not (Path(root) / name).exists():
                raise
    try:
        yield run
    except BaseException as e:
        run.__exit__(type(e), e, e.__traceback__)
        raise
    run.__exit__(None, None, None)


def save_run_job(req, arrays: dict, outcome: dict, rollout, timing: dict) -> dict:
    """Write a live execution as ``execute`` writes a run; returns ``folder`` and its start's summary.

    Parameters
    ----------
    req : ExecuteRequest
        The model, calibration, goal, runs folder and stem of the run (one start: the click).
    arrays : dict
        The executor's log (`RunLog.arrays`).
    outcome : dict
        The field phase's outcome (`Executor.run_field`).
    rollout : ndarray (K, 2)
        The field's own path from the start, board m.
    timing : dict
        Simulated and wall seconds of the live loop and its pacing figures.
    """
    from robot_app.board_model import default_placement, load_board_model
    from robot_app.modes.execute import run_summary, start_summaries, write_reports, write_run_files
    from robot_app.robot.field import BoardField
    from robot_app.robot.kinematics import PandaKinematics
    from robot_app.sim.executor import ExecuteConfig
    from robot_app.sim.scene import load_calibration_for_sim

    model = load_board_model(req.model_path, allow_uncertified=False)
    cal, scene_config = load_calibration_for_sim(req.calibration_path)
    field = BoardField(model, default_placement(model, req.scale, req.goal))
    config = ExecuteConfig(time_limit_s=req.time_limit_s, control_hz=req.control_hz)
    kin = PandaKinematics(pen_offset_m=cal.pen_offset_m)
    starts = np.asarray(req.starts, dtype=float).reshape(-1, 2)
    per_start = start_summaries(arrays, starts, list(req.start_labels), [outcome], [rollout], field, kin, config,
                                cal.board)
    pushes = [ps for _, ps in outcome["pushes"]]
    summary = run_summary(req, model, cal, scene_config, field, config, pushes, [], per_start, arrays,
                          timing["simulated_s"], timing["wall_s"])
    summary["live"] = timing
    with numbered_run_folder(req.runs_root, req.name) as run:
        write_run_files(run.path, arrays, starts, field.goal_board_m, [rollout], summary)
        run.commit()
        write_reports(run.final, model, print_fn=lambda text: None)
        return {"folder": str(run.final), "start": per_start[0]}


def video_job(folder, size, fps: int) -> dict:
    """Render a saved run's review video (``video.mp4``, `size` (w, h) px at `fps`) into its summary and report."""
    import json

    from robot_app.board_model import default_placement, load_board_model, model_demos
    from robot_app.io.atomic import write_json_atomic
    from robot_app.io.runs import run_folder_lock
    from robot_app.modes.execute import build_video, write_reports
    from robot_app.robot.field import BoardField
    from robot_app.sim.scene import load_calibration_for_sim

    folder = Path(folder)
    with run_folder_lock(folder):
        summary = json.loads((folder / "summary.json").read_text())
        with np.load(folder / "log.npz", allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
        model = load_board_model(summary["model"]["path"], allow_uncertified=False)
        cal, scene_config = load_calibration_for_sim(summary["calibration"]["path"])
        placement = default_placement(model, summary["placement"]["scale_m_per_unit"],
                                      summary["placement"]["goal_board_m"])
        field = BoardField(model, placement)
        starts = a["starts_board_m"]
        demos_board = [placement.to_board(d) for d in model_demos(model)]
        summary["video"] = build_video(folder, a, starts, [s["label"] for s in summary["starts"]], field, demos_board,
                                       cal.board, scene_config, Path(summary["model"]["path"]).name, False, 1, False,
                                       size=tuple(size), fps=int(fps))
        write_json_atomic(folder / "summary.json", summary)
        write_reports(folder, model, print_fn=lambda text: None)
    return {"folder": str(folder), "video": summary["video"]["files"][0]}
