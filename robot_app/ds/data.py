"""Demonstrations as plain arrays: the one in-memory form every method learns from."""

from dataclasses import dataclass

import numpy as np

from robot_app.errors import UserError


@dataclass(frozen=True)
class Trajectory:
    """One demonstration in physical units.

    Attributes
    ----------
    t_s : ndarray, shape (K,)
        Sample times in seconds, strictly increasing.
    x : ndarray, shape (K, d)
        Positions (units given by the owning data set, e.g. mm for LASA, m on the board).
    x_dot : ndarray, shape (K, d)
        Velocities in units per second.
    """

    t_s: np.ndarray
    x: np.ndarray
    x_dot: np.ndarray

    def __post_init__(self):
        t, x, v = (np.asarray(a, dtype=float) for a in (self.t_s, self.x, self.x_dot))
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "x_dot", v)
        if x.ndim != 2 or x.shape[1] < 2:
            raise UserError(f"trajectory positions have shape {x.shape}, expected (K, d) with d >= 2")
        if v.shape != x.shape or t.shape != (x.shape[0],):
            raise UserError(
                f"trajectory arrays disagree: t_s {t.shape}, x {x.shape}, x_dot {v.shape}"
            )
        if x.shape[0] < 2:
            raise UserError(f"trajectory has {x.shape[0]} samples, need at least 2")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
            raise UserError("trajectory contains NaN or infinite values")
        if np.any(np.diff(t) <= 0):
            raise UserError("trajectory times are not strictly increasing")

    @property
    def dim(self) -> int:
        return self.x.shape[1]

    @property
    def dt_s(self) -> float:
        """Mean sample period in seconds."""
        return float((self.t_s[-1] - self.t_s[0]) / (len(self.t_s) - 1))


def common_goal(trajectories) -> np.ndarray:
    """The shared attractor of a set of demonstrations: the mean of their last points, (d,)."""
    return np.mean([tr.x[-1] for tr in trajectories], axis=0)


def check_same_dim(trajectories) -> int:
    """Return the common state dimension, or raise `UserError` if the set is empty or mixed."""
    if len(trajectories) == 0:
        raise UserError("no demonstrations given")
    dims = {tr.dim for tr in trajectories}
    if len(dims) != 1:
        raise UserError(f"demonstrations have different dimensions {sorted(dims)}")
    return dims.pop()
