"""A learned field placed on the board: model units <-> board metres, speed scaling, a cap.

A model works in its own units (``"m"`` for skills recorded on the board, ``"mm"`` for LASA
shapes). `Placement` maps it onto the board by a uniform scale and a translation that puts
the model's goal at a chosen board point::

    p_board = goal_board + scale * (p_model - goal_model)
    v_board = scale * f(p_model)

Translating the goal (retargeting) moves the whole field with it, as ``model.with_goal``
does. `BoardField` adds the options of epfl-lasa's ds_motion_generator: a speed multiplier
(``scaling``) and a cap on the speed (``trimmit``); both change only how fast the pen moves
along the field's streamlines, never which path it takes.
"""

from dataclasses import dataclass

import numpy as np

from robot_app.ds.stability import METRES_PER_UNIT
from robot_app.errors import UserError

BOARD_DIM = 2
SPEED_FLOOR_M_S = 1e-12  # below this a speed is not capped (no division by zero)


@dataclass(frozen=True)
class Placement:
    """Where a model sits on the board.

    Attributes
    ----------
    scale_m_per_unit : float
        Board metres per model length unit (1 for board skills, e.g. 0.004 for LASA mm).
    goal_model : ndarray (2,)
        The model's attractor, model units.
    goal_board_m : ndarray (2,)
        Board point of the attractor, m.
    """

    scale_m_per_unit: float
    goal_model: np.ndarray
    goal_board_m: np.ndarray

    def __post_init__(self):
        if not (np.isfinite(self.scale_m_per_unit) and self.scale_m_per_unit > 0):
            raise UserError(f"--scale {self.scale_m_per_unit:g} must be a positive number of board metres per unit")
        object.__setattr__(self, "goal_model", np.asarray(self.goal_model, dtype=float).reshape(BOARD_DIM))
        object.__setattr__(self, "goal_board_m", np.asarray(self.goal_board_m, dtype=float).reshape(BOARD_DIM))

    def to_model(self, p_board_m) -> np.ndarray:
        """Board points (..., 2) m -> model points (..., 2), model units."""
        return self.goal_model + (np.asarray(p_board_m, dtype=float) - self.goal_board_m) / self.scale_m_per_unit

    def to_board(self, p_model) -> np.ndarray:
        """Model points (..., 2) -> board points (..., 2), m."""
        return self.goal_board_m + self.scale_m_per_unit * (np.asarray(p_model, dtype=float) - self.goal_model)


def check_board_model(model, path) -> None:
    """Refuse a model that cannot run on the board (wrong state dimension or unknown units)."""
    goal = np.asarray(model.goal, dtype=float)
    if goal.shape != (BOARD_DIM,):
        raise UserError(f"{path}: model has state dimension {goal.shape[0] if goal.ndim == 1 else goal.shape}; "
                        f"the board needs a 2-D model (u, v)")
    if model.units not in METRES_PER_UNIT:
        raise UserError(f"{path}: model units {model.units!r} unknown (expected one of {', '.join(METRES_PER_UNIT)})")


def cap_speed(v, max_speed) -> np.ndarray:
    """Scale rows of `v` (N, d) down to norm `max_speed` where they exceed it (None: no cap)."""
    if max_speed is None:
        return v
    speed = np.sqrt(np.sum(v * v, axis=-1, keepdims=True))
    return v * np.minimum(1.0, max_speed / np.maximum(speed, SPEED_FLOOR_M_S))


class BoardField:
    """The velocity a model commands at board points, in m/s.

    Parameters
    ----------
    model : object
        Anything with ``velocity((N, 2)) -> (N, 2)`` in model units/s.
    placement : Placement
    speed_scale : float
        Multiplier on the field's speed (ds_motion_generator's ``scaling``), > 0.
    max_speed_m_s : float, optional
        Cap on the commanded speed (ds_motion_generator's ``trimmit``), m/s.
    """

    def __init__(self, model, placement: Placement, speed_scale: float = 1.0, max_speed_m_s: float = None):
        if not (np.isfinite(speed_scale) and speed_scale > 0):
            raise UserError(f"--speed-scale {speed_scale:g} must be positive")
        if max_speed_m_s is not None and not (np.isfinite(max_speed_m_s) and max_speed_m_s > 0):
            raise UserError(f"--max-speed {max_speed_m_s:g} must be a positive speed in m/s")
        self.model = model
        self.placement = placement
        self.speed_scale = float(speed_scale)
        self.max_speed_m_s = None if max_speed_m_s is None else float(max_speed_m_s)
        self._gain = self.speed_scale * placement.scale_m_per_unit

    @property
    def goal_board_m(self) -> np.ndarray:
        return self.placement.goal_board_m

    def velocity(self, p_board_m) -> np.ndarray:
        """Commanded board velocities (N, 2) m/s at board points (N, 2) m (scaled and capped)."""
        v = self._gain * self.model.velocity(self.placement.to_model(p_board_m))
        return cap_speed(v, self.max_speed_m_s)
