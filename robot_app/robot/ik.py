"""Inverse kinematics and pose tracking of the pen tip by damped least squares (Pinocchio + numpy).

The task is the tip position plus the pen's pointing direction (its z axis); the rotation
about the pen axis is left to a null-space pull towards a rest posture, which keeps the
wrist away from its limits.
"""

from dataclasses import dataclass

import numpy as np

IK_POS_TOL_M = 1e-6  # converged when the tip is this close to the target, m
IK_AXIS_TOL_RAD = 1e-6  # ... and the pen axis this close to the target direction, rad
IK_DAMPING = 1e-3  # damped least squares lambda (m, rad scale)
IK_POSTURE_GAIN = 0.2  # null-space pull towards the rest posture per iteration
IK_STEP_MAX_RAD = 0.3  # largest joint change per iteration, rad
IK_MAX_ITERS = 300
TRACK_GAIN_POS_1_S = 20.0  # pose tracking: position error feedback gain, 1/s
TRACK_GAIN_AXIS_1_S = 20.0  # pose tracking: pen axis error feedback gain, 1/s
TRACK_POSTURE_GAIN_1_S = 1.0  # pose tracking: null-space pull towards the rest posture, 1/s

# The ready posture of the Panda (rad); the null-space pull keeps the arm near it.
Q_REST_RAD = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


@dataclass(frozen=True)
class IKResult:
    """Outcome of `solve_tip_ik`.

    Attributes
    ----------
    q_rad : ndarray (7,)
        Joint angles found (inside the URDF limits).
    pos_err_m, axis_err_rad : float
        Remaining tip position and pen axis errors.
    min_margin_rad : float
        Smallest distance of any joint to its limit.
    """

    q_rad: np.ndarray
    pos_err_m: float
    axis_err_rad: float
    min_margin_rad: float

    @property
    def converged(self) -> bool:
        return self.pos_err_m <= 10 * IK_POS_TOL_M and self.axis_err_rad <= 10 * IK_AXIS_TOL_RAD


def dls_with_posture(J: np.ndarray, e: np.ndarray, damping: float, dq_posture: np.ndarray) -> np.ndarray:
    """``J# e + (I - J# J) dq_posture`` with the damped inverse ``J# = J^T (J J^T + damping^2 I)^-1``.

    One linear solve; with small damping the projector is the null-space projector of `J`
    up to ``(damping / sigma_min)^2``.
    """
    X = np.linalg.solve(J @ J.T + damping**2 * np.eye(J.shape[0]), np.column_stack([e, J @ dq_posture]))
    return J.T @ (X[:, 0] - X[:, 1]) + dq_posture


def cross3(a, b) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs ~30x more for single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _task_error(T: np.ndarray, p_star: np.ndarray, z_star: np.ndarray) -> np.ndarray:
    """Tip position error (3,) and pen axis error as a rotation vector (3,), stacked (6,)."""
    return np.concatenate([p_star - T[:3, 3], cross3(T[:3, 2], z_star)])


def solve_tip_ik(kin, p_world, axis_world, q_init=None, q_rest=Q_REST_RAD) -> IKResult:
    """Joint angles that put the pen tip at `p_world` (3,) pointing along `axis_world` (3,).

    Parameters
    ----------
    kin : PandaKinematics
    p_world : array (3,)
        Target tip position, m.
    axis_world : array (3,)
        Target direction of the pen's z axis (out of the tip; into the board when drawing).
    q_init : array (7,), optional
        Start of the iteration (default: `q_rest`).
    q_rest : array (7,)
        Posture pulled towards in the null space of the task.
    """
    z_star = np.asarray(axis_world, dtype=float) / np.linalg.norm(axis_world)
    p_star = np.asarray(p_world, dtype=float)
    q = np.array(q_rest if q_init is None else q_init, dtype=float)
    for _ in range(IK_MAX_ITERS):
        T, J = kin.pose_and_jacobian(q)
        e = _task_error(T, p_star, z_star)
        if np.linalg.norm(e[:3]) < IK_POS_TOL_M and np.linalg.norm(e[3:]) < IK_AXIS_TOL_RAD:
            break
        dq = dls_with_posture(J, e, IK_DAMPING, IK_POSTURE_GAIN * (q_rest - q))
        dq *= min(1.0, IK_STEP_MAX_RAD / max(np.abs(dq).max(), 1e-12))
        q = np.clip(q + dq, kin.q_lower_rad, kin.q_upper_rad)
    T = kin.tip_pose(q)
    axis_err = float(np.arccos(np.clip(T[:3, 2] @ z_star, -1.0, 1.0)))
    return IKResult(q, float(np.linalg.norm(p_star - T[:3, 3])), axis_err, float(kin.joint_margin_rad(q).min()))


def pose_tracking_velocity(kin, q_rad, p_des, v_des, axis_des, q_rest=Q_REST_RAD) -> np.ndarray:
    """Joint velocities (7,) rad/s that move the tip along a reference with feedback.

    The tip twist is ``(v_des + k_p (p_des - p), k_a (z x z_des))``, solved by damped least
    squares, plus a null-space pull towards `q_rest`.
    """
    q = np.asarray(q_rad, dtype=float)
    T, J = kin.pose_and_jacobian(q)
    e = _task_error(T, np.asarray(p_des, dtype=float), np.asarray(axis_des, dtype=float))
    twist = np.concatenate([np.asarray(v_des, dtype=float) + TRACK_GAIN_POS_1_S * e[:3], TRACK_GAIN_AXIS_1_S * e[3:]])
    return dls_with_posture(J, twist, IK_DAMPING, TRACK_POSTURE_GAIN_1_S * (q_rest - q))
