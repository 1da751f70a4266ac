"""Plane velocity controller: a board field drives the pen tip; joint velocities by DLS.

Each tick, from measured joint angles q:

1. Pinocchio FK and the pen tip's ``LOCAL_WORLD_ALIGNED`` Jacobian J (6, 7);
2. the tip in board coordinates ``(u, v, w)`` (w: height above the calibrated plane);
3. the field's velocity at ``(u, v)`` (`robot_app.robot.field.BoardField`);
4. the 6-D tip twist: that in-plane velocity, plus ``-k_n w`` along the normal (holds the tip
   on the plane), plus ``k_o e_R`` (holds the pen perpendicular to the board with a fixed roll);
5. joint velocities ``dq = J# twist + N dq_posture``: J# is the damped pseudo-inverse from the
   SVD of J, damped only where its smallest singular value falls below `sigma_damp`; N is the
   exact projector onto J's null space (``J N = 0``), carrying a pull towards a rest posture;
6. the joint-velocity limits: if any ``|dq_i|`` exceeds its share of the URDF limit, the whole
   vector is scaled down (the tip slows down along the same direction).

`field_step` takes a gain on the field velocity: the executor ramps it from 0 to 1 when a
field phase starts from rest, which changes the pen's speed but not its path.

Pure numpy + Pinocchio (through `PandaKinematics`); no simulator. Steps 4-6 are compiled with
Numba (`joint_command`): in NumPy their ~20 small calls cost ~200 us of a 1 ms tick.
"""

import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from robot_app.robot.ik import Q_REST_RAD, cross3

RANK_TOL = 1e-9  # singular values below this count as zero when building the null-space projector


@dataclass(frozen=True)
class ControlConfig:
    """Gains and limits of the plane controller."""

    normal_gain_1_s: float = 50.0  # tip height feedback along the board normal, 1/s
    orientation_gain_1_s: float = 20.0  # pen orientation hold, 1/s
    tracking_gain_1_s: float = 20.0  # approach moves: feedback on the reference position, 1/s
    posture_gain_1_s: float = 1.0  # null-space pull towards the rest posture, 1/s
    sigma_damp: float = 0.04  # damping starts where J's smallest singular value drops below this
    damping_max: float = 0.04  # damping lambda at a singular J (m, rad scale)
    joint_speed_fraction: float = 0.9  # share of the URDF joint-velocity limits the controller uses
    q_rest_rad: tuple = tuple(Q_REST_RAD)  # posture pulled towards in the null space, rad

    def __post_init__(self):
        for name in ("normal_gain_1_s", "orientation_gain_1_s", "tracking_gain_1_s", "sigma_damp",
                     "damping_max", "joint_speed_fraction"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ControlConfig.{name} must be positive, got {getattr(self, name)}")
        if self.posture_gain_1_s < 0 or self.joint_speed_fraction > 1:
            raise ValueError("posture_gain_1_s must be >= 0 and joint_speed_fraction <= 1")
        if len(self.q_rest_rad) != 7:
            raise ValueError("q_rest_rad needs 7 joint angles")


@dataclass(frozen=True)
class ControlStep:
    """What one control tick computed.

    Attributes
    ----------
    dq_cmd_rad_s : ndarray (7,)
        Joint velocities to send, limits applied.
    tip_world_m : ndarray (3,)
        Measured tip position (FK of q).
    uvw_board_m : ndarray (3,)
        Measured tip in board coordinates: u, v and height w above the plane, m.
    v_cmd_board_m_s : ndarray (2,)
        Commanded in-plane tip velocity (field times the ramp, or approach reference), m/s.
    v_field_board_m_s : ndarray (2,)
        The field's velocity at the tip (zero when following a reference), m/s.
    speed_ratio : float
        Largest ``|dq_i| / dq_max_i`` before limiting (> joint_speed_fraction: scaled down).
    sigma_min : float
        Smallest singular value of J.
    field_s, kinematics_s, solve_s : float
        Wall time of the field evaluation, FK + Jacobian, and twist + DLS + limits, s.
    """

    dq_cmd_rad_s: np.ndarray
    tip_world_m: np.ndarray
    uvw_board_m: np.ndarray
    v_cmd_board_m_s: np.ndarray
    v_field_board_m_s: np.ndarray
    speed_ratio: float
    sigma_min: float
    field_s: float
    kinematics_s: float
    solve_s: float

    @property
    def total_s(self) -> float:
        return self.field_s + self.kinematics_s + self.solve_s


@njit(cache=True)
def orientation_error(R, R_des) -> np.ndarray:
    """Rotation error (3,) taking R (3, 3) to R_des, world frame: ``1/2 sum_i r_i x r_des_i``.

    That is ``vee(M - M^T) / 2`` with ``M = R_des R^T``: ``sin(angle) * axis`` of the error
    rotation, exact in direction and to first order in size.
    """
    M = R_des @ np.ascontiguousarray(R.T)
    return 0.5 * np.array([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])


@njit(cache=True)
def damping_sq(sigma_min: float, sigma_damp: float, damping_max: float) -> float:
    """lambda^2: zero for ``sigma_min >= sigma_damp``, rising smoothly to ``damping_max^2`` at 0."""
    if sigma_min >= sigma_damp:
        return 0.0
    return damping_max**2 * (1.0 - (sigma_min / sigma_damp) ** 2)


@njit(cache=True)
def dls_with_exact_nullspace(J, twist, dq_posture, sigma_damp: float, damping_max: float):
    """``J# twist + N dq_posture`` and the smallest singular value, from one SVD of J (6, 7).

    ``J# = V diag(s / (s^2 + lambda^2)) U^T`` (damped only near a singularity) and
    ``N = I - V_r V_r^T`` with V_r the right singular vectors of the nonzero singular values,
    so ``J N = 0`` exactly whatever the damping.
    """
    U, s, Vt = np.linalg.svd(J)
    lam_sq = damping_sq(s[-1], sigma_damp, damping_max)
    V_task, Ut = np.ascontiguousarray(Vt[: len(s)].T), np.ascontiguousarray(U.T)
    dq_task = V_task @ ((s / (s * s + lam_sq)) * (Ut @ twist))
    V_null = np.ascontiguousarray(Vt[len(s) if s[-1] > RANK_TOL else int(np.sum(s > RANK_TOL)):])
    return dq_task + V_null.T @ (V_null @ dq_posture), float(s[-1])


@njit(cache=True)
def limit_joint_speed(dq, dq_max):
    """Scale `dq` (7,) uniformly so that ``|dq_i| <= dq_max_i``; returns it and ``max |dq_i| / dq_max_i``."""
    ratio = float(np.max(np.abs(dq) / dq_max))
    return (dq / ratio if ratio > 1.0 else dq), ratio


@njit(cache=True)
def joint_command(J, R, R_hold, v_world, dq_posture, orientation_gain_1_s, sigma_damp, damping_max, dq_limit):
    """Steps 4-6 of a tick: joint velocities (7,), ``max |dq_i| / dq_limit_i`` before limiting, sigma_min of J.

    J (6, 7) the tip Jacobian, R (3, 3) the tip orientation, `R_hold` the one to hold,
    `v_world` (3,) the tip velocity wanted (m/s), `dq_posture` (7,) the null-space pull (rad/s).
    """
    twist = np.concatenate((v_world, orientation_gain_1_s * orientation_error(R, R_hold)))
    dq, sigma_min = dls_with_exact_nullspace(J, twist, dq_posture, sigma_damp, damping_max)
    dq, ratio = limit_joint_speed(dq, dq_limit)
    return dq, ratio, sigma_min


def pen_orientation(board, R_world_tip) -> np.ndarray:
    """The pen orientation to hold (3, 3): z into the board, roll taken from `R_world_tip`."""
    z = -board.normal_world
    x = R_world_tip[:, 0] - (R_world_tip[:, 0] @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, cross3(z, x), z])


class PlaneController:
    """Drives the pen tip on a board from a field (or along an approach reference).

    Parameters
    ----------
    kin : PandaKinematics
    board : BoardFrame
        The calibrated board (maps the tip to board coordinates and the field back).
    config : ControlConfig, optional

    The pen orientation to hold is set with `hold_orientation` before the first tick.
    """

    def __init__(self, kin, board, config: ControlConfig = None):
        self.kin = kin
        self.board = board
        self.config = config or ControlConfig()
        self.q_rest = np.asarray(self.config.q_rest_rad, dtype=float)
        self.dq_limit = self.config.joint_speed_fraction * kin.dq_max_rad_s
        self._R = board.R_world_board.copy()
        self._origin = board.origin_world.copy()
        self.R_hold = None

    def hold_orientation(self, R_world_tip) -> None:
        """Hold the pen perpendicular to the board with the roll of `R_world_tip` (3, 3)."""
        self.R_hold = pen_orientation(self.board, R_world_tip)

    def _solve(self, q, T, J, v_world, t0):
        cfg = self.config
        dq, ratio, sigma_min = joint_command(J, np.ascontiguousarray(T[:3, :3]), self.R_hold, v_world,
                                             cfg.posture_gain_1_s * (self.q_rest - q), cfg.orientation_gain_1_s,
                                             cfg.sigma_damp, cfg.damping_max, self.dq_limit)
        return dq, ratio * cfg.joint_speed_fraction, sigma_min, time.perf_counter() - t0

    def field_step(self, q_rad, field, gain: float = 1.0, ahead_board_m=None) -> ControlStep:
        """One tick driven by `field` (``velocity((1, 2) board m) -> (1, 2) m/s``) times `gain`.

        The field is evaluated ``ahead_board_m`` (2,) beyond the measured tip, if given: where
        the tip will be half-way through the tick, so that the held command integrates the
        field by the midpoint rule instead of forward Euler.
        """
        t0 = time.perf_counter()
        q = np.asarray(q_rad, dtype=float)
        T, J = self.kin.pose_and_jacobian(q)
        p = T[:3, 3]
        uvw = (p - self._origin) @ self._R
        t1 = time.perf_counter()
        p_eval = uvw[:2] if ahead_board_m is None else uvw[:2] + ahead_board_m
        v_field = field.velocity(p_eval[None])[0]
        t2 = time.perf_counter()
        v_board = gain * v_field
        v_world = self._R[:, :2] @ v_board - self.config.normal_gain_1_s * uvw[2] * self._R[:, 2]
        dq, ratio, sigma_min, solve_s = self._solve(q, T, J, v_world, t2)
        return ControlStep(dq, p.copy(), uvw, v_board, v_field, ratio, sigma_min, t2 - t1, t1 - t0, solve_s)

    def track_step(self, q_rad, p_ref_world, v_ref_world) -> ControlStep:
        """One tick following a tip reference (3,) m with feed-forward velocity (3,) m/s."""
        t0 = time.perf_counter()
        q = np.asarray(q_rad, dtype=float)
        T, J = self.kin.pose_and_jacobian(q)
        p = T[:3, 3]
        uvw = (p - self._origin) @ self._R
        t1 = time.perf_counter()
        v_world = np.asarray(v_ref_world, dtype=float) + self.config.tracking_gain_1_s * (np.asarray(p_ref_world) - p)
        dq, ratio, sigma_min, solve_s = self._solve(q, T, J, v_world, t1)
        return ControlStep(dq, p.copy(), uvw, v_world @ self._R[:, :2], np.zeros(2), ratio, sigma_min, 0.0, t1 - t0,
                           solve_s)
