"""The convergence map: ``execute MODEL --grid N`` runs an N x N grid of starts over the board.

Each start is one independent job, `run_grid_start(inputs, start, settings, rollout)`: a plain
module-level function of picklable arguments (the model and calibration files travel as bytes,
`GridInputs`) that plans the start (reach checks), runs it on the simulated arm from rest above
it and returns its metrics and its (decimated) log. The field's rollouts come first, one batch
per worker (`grid_rollouts`). Jobs run in a local process pool or as Ray tasks
(`run_grid_jobs`); each worker keeps one scene and one model for all its jobs, and every job
rebuilds the simulated world, so a start's result does not depend on where or after what it ran.

Starts that fail the reach checks are skipped (listed in ``summary.json`` with the reason),
never fatal: a grid over the whole board always has some.
"""

import atexit
import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_app.progress import progress_bar
from robot_app.errors import UserError
from robot_app.signals import die_with_parent, leave_interrupts_to_parent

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
    control_hz: float = 250.0  # control loop rate, Hz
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


# ----- the jobs (run in a worker process) ---------------------------------------------------------
@dataclass(frozen=True)
class GridInputs:
    """The two files every grid job reads, carried as bytes: a job runs wherever it is sent
    (a local process or a Ray node without this machine's files), and each worker writes them
    once to its own temporary folder and opens them with the ordinary loaders."""

    model_name: str  # file name of the model (its suffix picks nothing; kept for messages)
    model_bytes: bytes
    calibration_name: str
    calibration_bytes: bytes

    @classmethod
    def from_files(cls, model_path, calibration_path) -> "GridInputs":
        from robot_app.errors import reading

        contents = []
        for path, what in ((Path(model_path), "model file"), (Path(calibration_path), "calibration file")):
            with reading(path, what):
                contents += [path.name, path.read_bytes()]
        return cls(*contents)

    @property
    def digest(self) -> str:
        import hashlib

        return hashlib.sha256(self.model_bytes + b"\0" + self.calibration_bytes).hexdigest()


_CONTEXT = {}  # (inputs digest, settings) -> what a worker builds once


def _materialise(inputs: GridInputs) -> tuple:
    """The inputs as files in this process's temporary folder (removed at exit): (model, calibration)."""
    import shutil
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="robot_app_grid_"))
    atexit.register(shutil.rmtree, folder, True)
    model, cal = folder / Path(inputs.model_name).name, folder / Path(inputs.calibration_name).name
    if model.name == cal.name:
        cal = folder / ("calibration_" + cal.name)
    model.write_bytes(inputs.model_bytes)
    cal.write_bytes(inputs.calibration_bytes)
    return model, cal


def _context(inputs: GridInputs, settings: GridSettings) -> dict:
    key = (inputs.digest, settings)
    if key not in _CONTEXT:
        import torch

        from robot_app.board_model import load_board_model
        from robot_app.robot.field import BoardField, Placement
        from robot_app.robot.kinematics import PandaKinematics
        from robot_app.sim.executor import ExecuteConfig
        from robot_app.sim.scene import Scene
        from robot_app.sim.scene import load_calibration_for_sim

        torch.set_num_threads(1)
        close_contexts()  # one scene per process
        model_path, calibration_path = _materialise(inputs)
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


def grid_rollouts(inputs: GridInputs, starts_board_m, settings: GridSettings) -> list:
    """The field's RK4 paths from starts (S, 2) at once: list of (K_s, 2), board m.

    One batched integration per job instead of one per start: a single-state field call costs
    about as much as a 100-state one.
    """
    from robot_app.sim.executor import field_rollouts

    ctx = _context(inputs, settings)
    return field_rollouts(ctx["field"], np.asarray(starts_board_m, dtype=float).reshape(-1, 2), ctx["config"])


def run_grid_start(inputs: GridInputs, start_board_m, settings: GridSettings, rollout=None) -> dict:
    """Plan and execute one grid start in this process.

    `rollout` (K, 2) is the field's own RK4 path from the start (`grid_rollouts`), if the
    caller computed it; else it is computed here.

    Returns
    -------
    dict
        ``{"skipped": reason}`` if the start fails the reach checks; else ``metrics`` (as one
        entry of ``summary.json``'s starts), ``log`` (its decimated log arrays, time from 0),
        ``rollout (K, 2)``, ``simulated_s`` and ``cpu_s``.
    """
    from robot_app.sim.run_metrics import start_metrics
    from robot_app.sim.executor import Executor, plan

    cpu0 = time.process_time()
    ctx = _context(inputs, settings)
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


# ----- executors (the parent) ---------------------------------------------------------------------
EXECUTORS = ("process", "ray")


def _init_worker(parent_pid: int) -> None:
    die_with_parent(parent_pid)  # a kill -9 of the parent takes its workers with it
    leave_interrupts_to_parent()
    atexit.register(close_contexts)  # close the scene before the interpreter tears PyBullet down


def default_workers() -> int:
    return max(1, min(os.cpu_count() or 1, 4))


class _InProcess:
    """Runs each call here, in order (``--workers 0`` of the API: tests, debugging)."""

    def map_unordered(self, fn, calls):
        for i, args in enumerate(calls):
            yield i, fn(*args)

    def close(self):
        close_contexts()


class _Processes:
    """A local pool of spawned processes; each keeps its scene for all the jobs it runs."""

    def __init__(self, workers: int):
        self.pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                        initargs=(os.getpid(),))

    def map_unordered(self, fn, calls):
        futures = {self.pool.submit(fn, *args): i for i, args in enumerate(calls)}
        try:
            for f in as_completed(futures):
                yield futures[f], f.result()
        except BaseException:
            for f in futures:
                f.cancel()
            raise

    def close(self):
        self.pool.shutdown(wait=True, cancel_futures=True)


class _Ray:
    """Every call a Ray task (one CPU each); the inputs travel once, through Ray's object store."""

    def __init__(self, address=None):
        from contextlib import ExitStack

        from robot_app.cluster import ray_session

        self._stack = ExitStack()
        self.ray = self._stack.enter_context(ray_session(address))
        self.refs = {}

    def _ref(self, value):
        if isinstance(value, GridInputs):
            if value.digest not in self.refs:
                self.refs[value.digest] = self.ray.put(value)
            return self.refs[value.digest]
        return value

    def map_unordered(self, fn, calls):
        task = self.ray.remote(num_cpus=1)(fn)
        pending = {task.remote(*map(self._ref, args)): i for i, args in enumerate(calls)}
        while pending:
            done, _ = self.ray.wait(list(pending), num_returns=1)
            yield pending.pop(done[0]), self.ray.get(done[0])

    def close(self):
        self._stack.close()


def make_executor(executor: str = "process", workers: int = None, address=None):
    """Where grid jobs run: ``process`` (`workers` local processes; 0: this process) or ``ray``."""
    if executor == "ray":
        return _Ray(address)
    if executor != "process":
        raise UserError(f"--executor {executor!r}: expected one of {', '.join(EXECUTORS)}")
    workers = default_workers() if workers is None else int(workers)
    return _InProcess() if workers == 0 else _Processes(workers)


def run_grid_jobs(inputs: GridInputs, starts, settings: GridSettings, workers: int = None, progress: bool = True,
                  executor: str = "process", address=None) -> list:
    """Rollouts, then `run_grid_start` for every start (S, 2); results in the order of `starts`.

    The rollouts are split into one batch per worker; the starts then run longest rollout
    first, so that no long start is left running alone at the end.
    """
    starts = np.asarray(starts, dtype=float).reshape(-1, 2)
    workers = default_workers() if workers is None else int(workers)
    runner = make_executor(executor, workers, address)
    bar = progress_bar(len(starts), "grid", "start", disable=not progress)
    try:
        parts = np.array_split(np.arange(len(starts)), max(1, min(len(starts), workers)))
        paths = [None] * len(starts)
        for j, batch in runner.map_unordered(grid_rollouts, [(inputs, starts[idx], settings) for idx in parts]):
            for i, path in zip(parts[j], batch):
                paths[i] = path
        order = sorted(range(len(starts)), key=lambda i: -len(paths[i]))
        results = [None] * len(starts)
        calls = [(inputs, tuple(map(float, starts[i])), settings, paths[i]) for i in order]
        for j, r in runner.map_unordered(run_grid_start, calls):
            results[order[j]] = r
            bar.update()
        return results
    finally:
        bar.close()
        runner.close()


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
