"""A run folder as plain arrays: its summary, its log split per start, V along each path.

Pure NumPy (no plotting, no simulator): what the figures and the page show is computed here,
so it can be tested on small synthetic logs.
"""

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_app.errors import file_error, reading

# phases of the log (robot_app.sim.executor; repeated here so the report never imports the simulator)
APPROACH, FIELD, PUSH, REST = 0, 1, 2, 3
V_RISE_REL_TOL = 1e-3  # a rise of V smaller than this fraction of V where it began is numerical noise
V_MIN_DIST_M = 1e-3  # inside this distance of the goal (the convergence tolerance) V is not checked, m
SPEED_WINDOW_S = 0.01  # pen speed: central difference over this time (per-tick positions are noisy), s


# What the report reads from summary.json: field -> kind (a dict: its own fields)
NUM, NUM_OR_NONE, VEC2 = "number", "number or null", "[u, v]"
SUMMARY_FIELDS = {
    "model": {"path": str}, "calibration": {"path": str},
    "placement": {"scale_m_per_unit": NUM, "goal_board_m": VEC2}, "config": {"goal_tol_mm": NUM},
    "all_converged": bool, "max_final_error_mm": NUM, "max_deviation_from_rollout_mm": NUM_OR_NONE,
    "max_off_plane_mm": NUM_OR_NONE, "simulated_s": NUM, "control_loop_wall_s": NUM,
}
START_FIELDS = {
    "index": int, "label": str, "start_board_m": VEC2, "converged": bool, "time_to_converge_s": NUM_OR_NONE,
    "final_error_mm": NUM, "max_deviation_from_rollout_mm": NUM_OR_NONE, "max_off_plane_mm": NUM_OR_NONE,
    "peak_joint_speed_ratio": NUM_OR_NONE, "min_joint_margin_rad": NUM,
}


def _is_kind(value, kind) -> bool:
    """Whether a JSON value is of `kind` (a type, NUM, NUM_OR_NONE or VEC2); bools are not numbers."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind == NUM:
        return number
    if kind == NUM_OR_NONE:
        return number or value is None
    if kind == VEC2:
        return isinstance(value, list) and len(value) == 2 and all(_is_kind(v, NUM) for v in value)
    return isinstance(value, kind) and not (kind is int and isinstance(value, bool))


def summary_problem(summary: dict, fields=SUMMARY_FIELDS, where: str = "") -> str | None:
    """The first field of `fields` that `summary` lacks or holds in another kind, as text; None if all fit."""
    for name, kind in fields.items():
        if name not in summary:
            return f"has no field '{where}{name}'"
        value = summary[name]
        if isinstance(kind, dict):
            problem = summary_problem(value, kind, f"{where}{name}.") if isinstance(value, dict) else \
                f"field '{where}{name}' is not an object"
        else:
            problem = None if _is_kind(value, kind) else \
                f"field '{where}{name}' is not a {getattr(kind, '__name__', kind)}"
        if problem:
            return problem
    return None


def check_summary(path, summary: dict) -> None:
    """Refuse a run summary that lacks a field the report reads (hand-edited, another version)."""
    problem = summary_problem(summary)
    starts = summary.get("starts")
    if problem is None and not isinstance(starts, list):
        problem = "field 'starts' is not a list"
    for i, st in enumerate(starts if problem is None else []):
        problem = summary_problem(st, START_FIELDS, f"starts[{i}].") if isinstance(st, dict) else \
            f"starts[{i}] is not an object"
        if problem:
            break
    if problem:
        raise file_error(path, f"{problem}; not a run summary this version of `report` can read")


@dataclass
class Run:
    """One run folder, read.

    Attributes
    ----------
    folder : Path
    summary : dict
        ``summary.json``.
    log : dict of ndarray
        ``log.npz`` (per tick: ``t_s (T,)``, ``start (T,)``, ``phase (T,)``, ``p_board_m (T, 2)``, ...).
    rollouts : list of ndarray (K_s, 2)
        Each executed start's field RK4 rollout, board m.
    """

    folder: Path
    summary: dict
    log: dict
    rollouts: list

    @property
    def starts(self) -> list:
        return self.summary["starts"]

    @property
    def goal_board_m(self) -> np.ndarray:
        return np.asarray(self.summary["placement"]["goal_board_m"], dtype=float)


def load_run(folder) -> Run:
    """Read ``summary.json`` and ``log.npz`` of a run folder (a clear error if either is missing or bad)."""
    folder = Path(folder)
    spath, lpath = folder / "summary.json", folder / "log.npz"
    for p in (spath, lpath):
        if not p.is_file():
            raise file_error(p, "not found; is this a run folder written by `execute`?")
    try:
        summary = json.loads(spath.read_text())
    except (OSError, ValueError) as e:
        raise file_error(spath, f"not readable JSON ({e})")
    if not isinstance(summary, dict) or summary.get("schema") != "robot_app.run" or "starts" not in summary:
        raise file_error(spath, "not a robot_app run summary")
    check_summary(spath, summary)
    with reading(lpath, "run log (.npz)"):  # a truncated file raises BadZipFile, EOFError, ...
        with np.load(lpath, allow_pickle=False) as z:
            log = {k: z[k] for k in z.files}
    for k in ("t_s", "start", "phase", "p_board_m", "w_board_m", "dq_rad_s"):
        if k not in log:
            raise file_error(lpath, f"has no array {k!r}")
    rollouts = [log[k] for k in sorted(k for k in log if k.startswith("rollout_"))]
    return Run(folder, summary, log, rollouts)


def start_ticks(log, i: int) -> np.ndarray:
    """Log indices of start `i` from its field phase on (field and push ticks, in order)."""
    mine = (log["start"] == i) & ((log["phase"] == FIELD) | (log["phase"] == PUSH))
    return np.flatnonzero(mine)


def per_start_video_name(i: int) -> str:
    """File name of start `i`'s video in a ``--video-per-start`` run."""
    return f"video_start{i:02d}.mp4"


def video_seek_s(log, fps: float) -> np.ndarray:
    """Video time (s) of each start's chapter: the middle of the first frame that shows it.

    The video's frame ``f`` shows the last log tick at or before ``t_s[0] + f / fps``
    (`robot_app.io.video.frame_ticks`); a player asked for the middle of a frame's display
    interval shows that frame, with no rounding to the frame before.
    """
    from robot_app.io.video import first_frames, frame_ticks, seek_time_s

    frames = first_frames(log["start"], frame_ticks(log["t_s"], fps))
    return np.array([seek_time_s(f, fps) for f in frames])


TRAIN_LOG_COLUMNS = ("phase", "iteration", "train_loss", "val_loss")  # of `learn`'s <model>.train.csv


def read_train_log(path) -> dict:
    """A model's training log (``<model>.train.csv``): per phase, ``iteration``, ``train_loss``, ``val_loss`` arrays.

    Raises a one-line `UserError` naming the file if it is missing or not such a log.
    """
    import csv

    path = Path(path)
    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise file_error(path, f"not readable ({e})")
    if not rows or any(c not in rows[0] for c in TRAIN_LOG_COLUMNS):
        raise file_error(path, f"not a training log (expected columns {', '.join(TRAIN_LOG_COLUMNS)})")
    out = {}
    try:
        for r in rows:
            d = out.setdefault(r["phase"], {"iteration": [], "train_loss": [], "val_loss": []})
            for k in d:
                d[k].append(float(r[k]) if r[k] not in ("", None) else np.nan)
    except ValueError as e:
        raise file_error(path, f"not a training log ({e})")
    return {ph: {k: np.asarray(v, dtype=float) for k, v in d.items()} for ph, d in out.items()}


def series(log, i: int, dq_max_rad_s) -> dict:
    """Start `i` against time since its field phase began.

    Returns
    -------
    dict
        ``t_s (K,)``, ``p_board_m (K, 2)``, ``push (K,)`` bool, ``distance_m (K,)`` to the goal,
        ``speed_m_s (K,)`` of the pen on the board, ``height_m (K,)`` above the plane and
        ``joint_ratio (K,)``: the largest ``|dq_j| / dq_max_j``.
    """
    k = start_ticks(log, i)
    t = log["t_s"][k] - log["t_s"][k[0]] if len(k) else np.zeros(0)
    p = log["p_board_m"][k]
    goal = np.asarray(log["goal_board_m"], dtype=float) if "goal_board_m" in log else np.zeros(2)
    speed = windowed_speed(t, p, SPEED_WINDOW_S)
    return {"t_s": t, "p_board_m": p, "push": log["phase"][k] == PUSH,
            "distance_m": np.linalg.norm(p - goal, axis=1), "speed_m_s": speed, "height_m": log["w_board_m"][k],
            "joint_ratio": np.max(np.abs(log["dq_rad_s"][k]) / np.asarray(dq_max_rad_s), axis=1)}


def windowed_speed(t_s, p, window_s: float) -> np.ndarray:
    """Speed (K,) of a path p (K, d) sampled at t_s (K,): ``|p(t + w/2) - p(t - w/2)| / w`` (one-sided at the ends)."""
    t_s = np.asarray(t_s, dtype=float)
    if len(t_s) < 2:
        return np.zeros(len(t_s))
    lo = np.clip(np.searchsorted(t_s, t_s - window_s / 2), 0, len(t_s) - 1)
    hi = np.clip(np.searchsorted(t_s, t_s + window_s / 2, side="right") - 1, 0, len(t_s) - 1)
    same = hi == lo
    hi[same] = np.minimum(lo[same] + 1, len(t_s) - 1)
    lo[same] = hi[same] - 1
    return np.linalg.norm(p[hi] - p[lo], axis=1) / (t_s[hi] - t_s[lo])


def push_segments(log, i: int) -> list:
    """Each push of start `i` as (from (2,), to (2,)) board points: where the hand took and left the pen."""
    k = np.flatnonzero((log["start"] == i) & (log["phase"] == PUSH))
    if not len(k):
        return []
    runs = np.split(k, np.flatnonzero(np.diff(k) > 1) + 1)
    p = log["p_board_m"]
    return [(p[r[0]], p[r[-1]]) for r in runs]


def v_rises(t_s, V, push, distance_m, rel_tol: float = V_RISE_REL_TOL, min_dist_m: float = V_MIN_DIST_M) -> list:
    """Where V rose along a path outside pushes.

    A rise is a run of consecutive field-phase samples (not broken by a push) over which V
    increases, farther than `min_dist_m` from the goal, by more than `rel_tol` of V where it
    began.

    Parameters
    ----------
    t_s, V, distance_m : ndarray (K,)
        Time, V and distance to the goal at each sample.
    push : ndarray (K,) bool
        Samples during a push (V may rise there: the hand moves the pen).

    Returns
    -------
    list of dict
        ``t_from_s``, ``t_to_s``, ``rise_rel`` (``V_to / V_from - 1``) per rise, in time order.
    """
    V = np.asarray(V, dtype=float)
    ok = ~np.asarray(push, dtype=bool) & (np.asarray(distance_m) > min_dist_m)
    up = ok[1:] & ok[:-1] & (np.diff(V) > 0)  # step k -> k+1 rises
    out = []
    if not up.any():
        return out
    edges = np.diff(np.concatenate([[0], up.astype(np.int8), [0]]))
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        rel = V[b] / V[a] - 1.0 if V[a] > 0 else np.inf
        if rel > rel_tol:
            out.append({"t_from_s": float(t_s[a]), "t_to_s": float(t_s[b]), "rise_rel": float(rel)})
    return out


def energy_along(run: Run, model, placement, dq_max_rad_s) -> list:
    """V (model's energy at the executed pen positions) and its rises, per start: list of dict."""
    out = []
    for i in range(len(run.starts)):
        s = series(run.log, i, dq_max_rad_s)
        V = model.energy(placement.to_model(s["p_board_m"])) if len(s["t_s"]) else np.zeros(0)
        out.append({"t_s": s["t_s"], "V": V, "push": s["push"],
                    "rises": v_rises(s["t_s"], V, s["push"], s["distance_m"])})
    return out
