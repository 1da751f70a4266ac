"""The convergence map: ``execute MODEL --grid N`` runs an N x N grid of starts over the board.

Each start is one independent job, `run_grid_start(model_path, calibration_path, start, settings)`:
a plain module-level function of picklable arguments that plans the start (reach checks), runs it
on the simulated arm from rest above it and returns its metrics and its (decimated) log. Jobs
run in a process pool (`run_grid_jobs`); another executor only has to map the same function.
Each worker process keeps one scene and one model for all its jobs.

Starts that fail the reach checks are skipped (listed in ``summary.json`` with the reason),
never fatal: a grid over the whole board always has some.
"""

import atexit
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_app.errors import UserError

GRID_MAX = 40  # --grid N: at most N x N = 1600 starts
LOG_STRIDE = 10  # a grid run logs every 10th control tick (100 Hz); metrics use every tick


@dataclass(frozen=True)
class GridSettings:
    """What every grid job needs besides the model file, the calibration and its start."""

    scale: float  # board metres per model unit
    goal_board_m: tuple  # where the attractor sits on the board, m
    speed_scale: float = 1.0  # multiplier on the field's speed
    max_speed_m_s: float = None  # cap on the commanded speed, m/s
    time_limit_s: float = 60.0  # longest field phase, s
    control_hz: float = 500.0  # control loop rate, Hz
    pushes: tuple = ()  # Push objects (applied to every start)
    log_stride: int = LOG_STRIDE  # keep every this many log ticks (and each start's last)

    def __post_init__(self):
        if self.log_stride < 1:
            raise UserError(f"log stride must be >= 1, got {self.log_stride}")


def grid_points(n: int, board_size_m) -> np.ndarray:
    """Centres of an n x n grid of cells over the board (n*n, 2), board m, row by row from the bottom left."""
    if not 1 <= n <= GRID_MAX:
        raise UserError(f"--grid {n}: expected 1..{GRID_MAX}")
    w, h = board_size_m
    u = -w / 2 + (np.arange(n) + 0.5) * w / n
    v = -h / 2 + (np.arange(n) + 0.5) * h / n
    U, V = np.meshgrid(u, v)
    return np.column_stack([U.ravel(), V.ravel()])


# ----- the job (runs in a worker process) ---------------------------------------------------------
_CONTEXT = {}  # (model path, calibration path, settings) -> what a worker builds once


def _context(model_path, calibration_path, settings: GridSettings) -> dict:
    key = (str(model_path), str(calibration_path), settings)
    if key not in _CONTEXT:
        import torch

        from robot_app.execute import load_board_model
        from robot_app.robot.field import BoardField, Placement
        from robot_app.robot.kinematics import PandaKinematics
        from robot_app.sim.execute import ExecuteConfig
        from robot_app.sim.scene import Scene
        from robot_app.sim.session import load_calibration_for_sim

        torch.set_num_threads(1)
        close_contexts()  # one scene per process
        model = load_board_model(model_path, allow_uncertified=True)  # the parent checked the certificate
        cal, scene_config = load_calibration_for_sim(calibration_path)
        field = BoardField(model, Placement(settings.scale, model.goal, settings.goal_board_m), settings.speed_scale,
                           settings.max_speed_m_s)
        _CONTEXT[key] = {"cal": cal, "field": field, "kin": PandaKinematics(pen_offset_m=cal.pen_offset_m),
                         "config": ExecuteConfig(time_limit_s=settings.time_limit_s, rest_s=0.0,
                                                 control_hz=settings.control_hz),
                         "scene": Scene(scene_config)}
    return _CONTEXT[key]


def close_contexts() -> None:
    """Close the scenes this process built for grid jobs."""
    while _CONTEXT:
        _, ctx = _CONTEXT.popitem()
        ctx["scene"].close()


def decimate_log(a: dict, stride: int) -> dict:
    """Every `stride`-th tick of a log (and its last tick)."""
    n = len(a["t_s"])
    keep = np.unique(np.concatenate([np.arange(0, n, stride), [n - 1]])) if n else np.zeros(0, dtype=int)
    return {k: v[keep] for k, v in a.items()}


def run_grid_start(model_path, calibration_path, start_board_m, settings: GridSettings, rollout=None) -> dict:
    """Plan and execute one grid start in this process.

    `rollout` (K, 2) is the field's own RK4 path from the start (`rollouts` below), if the
    caller computed it; else it is computed here.

    Returns
    -------
    dict
        ``{"skipped": reason}`` if the start fails the reach checks; else ``metrics`` (as one
        entry of ``summary.json``'s starts), ``log`` (its decimated log arrays, time from 0),
        ``rollout (K, 2)``, ``simulated_s`` and ``cpu_s``.
    """
    from robot_app.execute import start_metrics
    from robot_app.sim.execute import Executor, plan

    cpu0 = time.process_time()
    ctx = _context(model_path, calibration_path, settings)
    kin, board, field, config = ctx["kin"], ctx["cal"].board, ctx["field"], ctx["config"]
    start = np.asarray(start_board_m, dtype=float).reshape(1, 2)
    kept, q_hover, rollouts, skipped = plan(kin, board, field, start, config, skip_infeasible=True,
                                            rollouts=None if rollout is None else [np.asarray(rollout, dtype=float)])
    if not kept:
        return {"skipped": skipped[0][1].replace("start 0", "the start"), "cpu_s": time.process_time() - cpu0}
    scene = ctx["scene"]
    ex = Executor(scene, kin, board, field, config)  # run() rebuilds the world: time from 0
    outcome = ex.run(start, q_hover, settings.pushes)[0]
    a = ex.log.arrays()
    metrics = start_metrics(a, 0, outcome, rollouts[0], field, kin, config)
    return {"metrics": metrics, "log": decimate_log(a, settings.log_stride), "rollout": rollouts[0],
            "simulated_s": scene.time_s,
            "cpu_s": time.process_time() - cpu0}


# ----- the pool (runs in the parent) --------------------------------------------------------------
def rollouts(field, starts, settings: GridSettings) -> list:
    """The field's RK4 paths from all starts (S, 2) at once: list of (K_s, 2), board m.

    One batched integration instead of one per job: for a 10 x 10 grid this is most of the
    planning time saved (a single-state field call costs about as much as a 100-state one).
    """
    from robot_app.robot.paths import rollout_to_goal
    from robot_app.sim.execute import ROLLOUT_DT_S, ExecuteConfig

    config = ExecuteConfig(time_limit_s=settings.time_limit_s)
    return rollout_to_goal(field.velocity, np.asarray(starts, dtype=float), field.goal_board_m, ROLLOUT_DT_S,
                           config.time_limit_s, config.goal_tol_m)


def _init_worker() -> None:
    atexit.register(close_contexts)  # close the scene before the interpreter tears PyBullet down


def default_workers() -> int:
    return max(1, min(os.cpu_count() or 1, 4))


def run_grid_jobs(model_path, calibration_path, starts, settings: GridSettings, workers: int = None,
                  progress: bool = True, paths=None) -> list:
    """`run_grid_start` for every start (S, 2), in `workers` processes (0: in this one); results in order.

    `paths` are the starts' rollouts (`rollouts`), passed on to the jobs.
    """
    from tqdm import tqdm

    workers = default_workers() if workers is None else int(workers)
    results = [None] * len(starts)
    bar = tqdm(total=len(starts), desc="grid", unit="start", disable=not progress, file=sys.stderr)
    try:
        if workers == 0:
            for i, s in enumerate(starts):
                results[i] = run_grid_start(model_path, calibration_path, tuple(s), settings,
                                            None if paths is None else paths[i])
                bar.update()
            close_contexts()
            return results
        with ProcessPoolExecutor(min(workers, len(starts)), mp_context=mp.get_context("spawn"),
                                 initializer=_init_worker) as pool:
            futures = {pool.submit(run_grid_start, str(model_path), str(calibration_path), tuple(map(float, s)),
                                   settings, None if paths is None else paths[i]): i for i, s in enumerate(starts)}
            try:
                for f in as_completed(futures):
                    results[futures[f]] = f.result()
                    bar.update()
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
        return results
    finally:
        bar.close()


def merge_logs(logs) -> dict:
    """One log from per-start logs: ``start`` renumbered 0..S-1, times made consecutive."""
    out, t_end = {k: [] for k in logs[0]}, 0.0
    for i, a in enumerate(logs):
        for k, v in a.items():
            out[k].append(v)
        out["start"][-1] = np.full(len(a["t_s"]), i, dtype=np.int32)
        out["t_s"][-1] = a["t_s"] + t_end
        t_end = out["t_s"][-1][-1] + 1e-3
    return {k: np.concatenate(v) for k, v in out.items()}


def grid_run_parts(starts, results):
    """Split job results into executed starts and skipped ones.

    Returns ``(kept_index, metrics, logs, rollouts, skipped)`` with ``skipped`` a list of
    (requested index, reason).
    """
    kept, metrics, logs, rollouts, skipped = [], [], [], [], []
    for i, r in enumerate(results):
        if "skipped" in r:
            skipped.append((i, r["skipped"]))
            continue
        kept.append(i)
        metrics.append(r["metrics"])
        logs.append(r["log"])
        rollouts.append(r["rollout"])
    return kept, metrics, logs, rollouts, skipped


def model_file(path) -> Path:
    """The model file a grid run's workers open (they need a file, not an object)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: --grid needs a model file (not found)")
    return path
