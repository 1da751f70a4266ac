"""``calibration/board.json``: the board pose measured by touching it with the pen.

Schema (version 1), all lengths in metres, frame = robot base (``panda_link0``)::

    schema, schema_version, created_utc, method,
    board: {origin_m, u_axis, v_axis, normal, T_base_board, size_m},
    pen: {offset_m, tip_radius_m},
    fit: {rms_m, max_m, points_base_m},
    simulation: {T_world_board, size_m}   # the simulated cell's true board (not a measurement)

`record` and `execute` map between the base frame and board coordinates through ``board``;
``simulation`` only lets them rebuild the same simulated cell the calibration was measured in.
"""

import hashlib
import json
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from robot_app.errors import UserError, describe, file_error, reading
from robot_app.geometry import BoardFrame
from robot_app.io.atomic import write_bytes_exclusive, write_json_atomic

SCHEMA = "robot_app.calibration"
SCHEMA_VERSION = 1
DEFAULT_PATH = Path("calibration/board.json")
RUN_CALIBRATE = "run `python -m robot_app calibrate` first"
MAX_BOARD_SIDE_M = 5.0  # a board side beyond this is not a measurement of a whiteboard in the cell, m
MAX_PEN_OFFSET_M = 0.5  # the pen tip sits at most this far beyond panda_hand, m


@dataclass(frozen=True)
class Calibration:
    """A measured board.

    Attributes
    ----------
    board : BoardFrame
        Measured board pose and size, base frame.
    pen_offset_m, pen_tip_radius_m : float
        Pen tool used for the touches.
    fit_rms_m, fit_max_m : float
        Residuals of the touch points from the fitted plane.
    points_base_m : ndarray (N, 3)
        Touched board surface points, base frame.
    method : str
        How it was measured.
    created_utc : str
        ISO 8601 time of the measurement.
    sim_board : BoardFrame or None
        The simulator's true board (to rebuild the same cell), not used for mapping.
    """

    board: BoardFrame
    pen_offset_m: float
    pen_tip_radius_m: float
    fit_rms_m: float
    fit_max_m: float
    points_base_m: np.ndarray
    method: str
    created_utc: str
    sim_board: BoardFrame = None


def utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _board_dict(board: BoardFrame) -> dict:
    R = board.R_world_board
    return {
        "origin_m": board.origin_world.tolist(),
        "u_axis": R[:, 0].tolist(),
        "v_axis": R[:, 1].tolist(),
        "normal": R[:, 2].tolist(),
        "T_base_board": board.T_world_board.tolist(),
        "size_m": board.size_m.tolist(),
    }


def save_calibration(path, cal: Calibration, replace: bool = True) -> None:
    """Write `cal` to `path` atomically; without `replace`, only if `path` does not exist (never replaced)."""
    doc = {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "created_utc": cal.created_utc,
        "method": cal.method,
        "frame": "robot base panda_link0 (= simulation world); board axes: u right, v up, normal out of the board",
        "board": _board_dict(cal.board),
        "pen": {"offset_m": cal.pen_offset_m, "tip_radius_m": cal.pen_tip_radius_m},
        "fit": {"rms_m": cal.fit_rms_m, "max_m": cal.fit_max_m,
                "points_base_m": np.asarray(cal.points_base_m).tolist()},
    }
    if cal.sim_board is not None:
        doc["simulation"] = {"note": "true board of the simulated cell; not used for mapping",
                             "T_world_board": cal.sim_board.T_world_board.tolist(),
                             "size_m": cal.sim_board.size_m.tolist()}
    if replace:
        write_json_atomic(path, doc)
        return
    try:
        write_bytes_exclusive(path, (json.dumps(doc, indent=2) + "\n").encode())
    except FileExistsError:
        raise file_error(path, "appeared while calibrating (another calibrate?); kept it, pass --force to "
                               "replace it") from None


def _get(doc, path, keys):
    node = doc
    for k in keys:
        if not isinstance(node, dict) or k not in node:
            raise file_error(path, f"missing field {'.'.join(keys)}; {RUN_CALIBRATE}")
        node = node[k]
    return node


def _board_from(doc, path, section: str, pose_key: str) -> BoardFrame:
    T = _get(doc, path, [section, pose_key])
    size = _get(doc, path, [section, "size_m"])
    try:
        return BoardFrame(np.array(T, dtype=float), np.array(size, dtype=float))
    except (UserError, ValueError, TypeError) as e:
        raise file_error(path, f"invalid {section}.{pose_key} ({e}); {RUN_CALIBRATE}")


def load_calibration(path=DEFAULT_PATH) -> Calibration:
    """Read and validate a calibration file; every problem is a one-line `UserError`."""
    path = Path(path)
    if not path.is_file():
        raise file_error(path, f"no board calibration found; {RUN_CALIBRATE}")
    with reading(path, f"calibration file; {RUN_CALIBRATE}"):
        return _parse_calibration(path)


def _parse_calibration(path) -> Calibration:
    try:
        doc = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise file_error(path, f"not valid JSON ({describe(e)}); {RUN_CALIBRATE}")
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise file_error(path, f"not a robot_app calibration file; {RUN_CALIBRATE}")
    if doc.get("schema_version") != SCHEMA_VERSION:
        raise file_error(path, f"schema version {doc.get('schema_version')!r}, this robot_app reads {SCHEMA_VERSION}; "
                               f"{RUN_CALIBRATE}")
    board = _board_from(doc, path, "board", "T_base_board")
    sim_board = _board_from(doc, path, "simulation", "T_world_board") if "simulation" in doc else None
    try:
        offset = float(_get(doc, path, ["pen", "offset_m"]))
        radius = float(_get(doc, path, ["pen", "tip_radius_m"]))
        rms = float(_get(doc, path, ["fit", "rms_m"]))
        mx = float(_get(doc, path, ["fit", "max_m"]))
        pts = np.array(_get(doc, path, ["fit", "points_base_m"]), dtype=float)
    except (TypeError, ValueError) as e:
        raise file_error(path, f"non-numeric pen or fit field ({e}); {RUN_CALIBRATE}")
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3:
        raise file_error(path, f"fit.points_base_m has shape {pts.shape}, expected (N >= 3, 3)")
    if not (np.all(np.isfinite([offset, radius, rms, mx])) and np.all(np.isfinite(pts))):
        raise file_error(path, f"pen or fit fields contain NaN or infinite values; {RUN_CALIBRATE}")
    if not 0 < offset <= MAX_PEN_OFFSET_M or not 0 <= radius <= offset or rms < 0 or mx < 0:
        raise file_error(path, f"pen offset {offset:g} m / tip radius {radius:g} m / fit residuals out of range "
                               f"(offset in (0, {MAX_PEN_OFFSET_M:g}] m); {RUN_CALIBRATE}")
    for b, name in ((board, "board"), (sim_board, "simulation")):
        if b is not None and not (np.all(np.isfinite(b.size_m)) and np.all(b.size_m <= MAX_BOARD_SIDE_M)):
            raise file_error(path, f"{name}.size_m {b.size_m.tolist()} m: each side must be at most "
                                   f"{MAX_BOARD_SIDE_M:g} m; {RUN_CALIBRATE}")
    return Calibration(board, offset, radius, rms, mx, pts, str(doc.get("method", "")),
                       str(doc.get("created_utc", "")), sim_board)


def file_sha256(path) -> str:
    """SHA-256 of a file's bytes (provenance of the calibration used)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
