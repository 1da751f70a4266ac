"""The board frame: world <-> board points and velocities (numpy only).

Board coordinates ``(u, v)`` are metres on the board plane, origin at the board's centre,
u to the right and v up as seen facing the board; the third axis ``w`` is the board normal,
pointing out of the board towards the viewer (so ``u x v = w``, a right-handed frame).
``T_world_board`` maps board coordinates ``(u, v, w, 1)`` to world coordinates.
In robot_app the world frame is the robot base frame (``panda_link0``).
"""

from dataclasses import dataclass

import numpy as np

from robot_app.errors import UserError

ORTHONORMAL_TOL = 1e-6  # max deviation of R^T R from identity accepted for a board rotation


def rotation_about_axis(axis, angle_rad: float) -> np.ndarray:
    """Rotation matrix (3, 3) about a unit `axis` (3,) by `angle_rad` (Rodrigues)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * K + (1.0 - np.cos(angle_rad)) * (K @ K)


def transform_from_origin_axes(origin_world, u_world, normal_world) -> np.ndarray:
    """Homogeneous ``T_world_board`` (4, 4) from the board origin and two axis directions.

    Parameters
    ----------
    origin_world : array (3,)
        Board centre in the world, m.
    u_world : array (3,)
        Direction of the board's u axis (right); made orthogonal to the normal.
    normal_world : array (3,)
        Board normal pointing out of the board.
    """
    n = np.asarray(normal_world, dtype=float)
    n = n / np.linalg.norm(n)
    u = np.asarray(u_world, dtype=float)
    u = u - (u @ n) * n
    if np.linalg.norm(u) < 1e-9:
        raise UserError("board u axis is parallel to its normal")
    u = u / np.linalg.norm(u)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([u, np.cross(n, u), n])
    T[:3, 3] = origin_world
    return T


def upright_board_transform(center_world, tilt_deg: float, yaw_deg: float = 0.0) -> np.ndarray:
    """``T_world_board`` of a board facing a robot at the world origin, as on a drafting desk.

    The board starts vertical, facing the -x direction (the robot, which stands at the origin
    looking along +x) with u along -y (the robot's right as seen facing the board) and v
    along +z; it is then tilted back by `tilt_deg` about its u axis (0: vertical wall,
    90: lying flat face up) and turned by `yaw_deg` about the world z axis.

    Parameters
    ----------
    center_world : array (3,)
        Board centre in the world, m.
    tilt_deg, yaw_deg : float
        Tilt back from vertical and yaw about world z, degrees.
    """
    u = np.array([0.0, -1.0, 0.0])
    n = np.array([-1.0, 0.0, 0.0])
    R_tilt = rotation_about_axis(u, -np.radians(tilt_deg))
    R_yaw = rotation_about_axis([0.0, 0.0, 1.0], np.radians(yaw_deg))
    R = R_yaw @ R_tilt
    return transform_from_origin_axes(center_world, R @ u, R @ n)


@dataclass(frozen=True)
class BoardFrame:
    """A rectangular board's pose and size.

    Attributes
    ----------
    T_world_board : ndarray (4, 4)
        Board pose in the world (robot base) frame; rotation columns are u, v, normal.
    size_m : ndarray (2,)
        Board width (along u) and height (along v), m.
    """

    T_world_board: np.ndarray
    size_m: np.ndarray

    def __post_init__(self):
        T = np.array(self.T_world_board, dtype=float)
        size = np.array(self.size_m, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise UserError(f"board pose has shape {T.shape} or non-finite values, expected a finite 4x4")
        R = T[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > ORTHONORMAL_TOL or np.linalg.det(R) < 0:
            raise UserError("board rotation is not a proper rotation (axes not orthonormal/right-handed)")
        if np.abs(T[3] - [0, 0, 0, 1]).max() > 0:
            raise UserError("board pose's last row is not [0, 0, 0, 1]")
        if size.shape != (2,) or not np.all(size > 0):
            raise UserError(f"board size {size.tolist()} must be two positive lengths in m")
        object.__setattr__(self, "T_world_board", T)
        object.__setattr__(self, "size_m", size)

    @property
    def R_world_board(self) -> np.ndarray:
        """Rotation (3, 3) whose columns are the u, v and normal axes in the world."""
        return self.T_world_board[:3, :3]

    @property
    def origin_world(self) -> np.ndarray:
        """Board centre in the world, (3,) m."""
        return self.T_world_board[:3, 3]

    @property
    def normal_world(self) -> np.ndarray:
        """Unit normal pointing out of the board, (3,)."""
        return self.T_world_board[:3, 2]

    def board_to_world(self, p_board) -> np.ndarray:
        """Board points (..., 2) as (u, v) or (..., 3) as (u, v, w), m -> world points (..., 3)."""
        p = np.asarray(p_board, dtype=float)
        if p.shape[-1] == 2:
            p = np.concatenate([p, np.zeros(p.shape[:-1] + (1,))], axis=-1)
        return p @ self.R_world_board.T + self.origin_world

    def world_to_board_uvw(self, p_world) -> np.ndarray:
        """World points (..., 3) -> board coordinates (..., 3): u, v and height w above the plane."""
        return (np.asarray(p_world, dtype=float) - self.origin_world) @ self.R_world_board

    def world_to_board(self, p_world) -> np.ndarray:
        """World points (..., 3) -> in-plane board coordinates (..., 2), m (orthogonal projection)."""
        return self.world_to_board_uvw(p_world)[..., :2]

    def velocity_board_to_world(self, v_board) -> np.ndarray:
        """In-plane velocities (..., 2) or (..., 3) in m/s -> world velocities (..., 3)."""
        v = np.asarray(v_board, dtype=float)
        return v @ self.R_world_board[:, : v.shape[-1]].T

    def velocity_world_to_board(self, v_world) -> np.ndarray:
        """World velocities (..., 3) in m/s -> in-plane board velocities (..., 2)."""
        return (np.asarray(v_world, dtype=float) @ self.R_world_board)[..., :2]

    def contains(self, p_board, margin_m: float = 0.0) -> np.ndarray:
        """Whether board points (..., 2) lie inside the board shrunk by `margin_m`, bool (...)."""
        half = self.size_m / 2.0 - margin_m
        return np.all(np.abs(np.asarray(p_board, dtype=float)[..., :2]) <= half, axis=-1)


def point_to_polyline_distance(points, polyline, chunk: int = 2048) -> np.ndarray:
    """Distance of each point (N, d) to the nearest segment of a polyline (M, d), (N,).

    Exact (segments, not vertices), computed in chunks of `chunk` points.
    """
    P = np.asarray(points, dtype=float)
    A, B = np.asarray(polyline, dtype=float)[:-1], np.asarray(polyline, dtype=float)[1:]
    if len(A) == 0:
        return np.linalg.norm(P - np.asarray(polyline, dtype=float)[0], axis=-1)
    AB = B - A
    L2 = np.maximum(np.einsum("md,md->m", AB, AB), 1e-300)
    out = np.empty(len(P))
    for s in range(0, len(P), chunk):
        AP = P[s : s + chunk, None, :] - A[None]  # (n, M, d)
        t = np.clip(np.einsum("nmd,md->nm", AP, AB) / L2, 0.0, 1.0)
        out[s : s + chunk] = np.sqrt(np.min(np.sum((AP - t[..., None] * AB) ** 2, axis=-1), axis=1))
    return out


# ----- camera rays --------------------------------------------------------------------------
def pixel_ray(width: int, height: int, view, projection, x: float, y: float):
    """World ray ``(near point (3,), far point (3,))`` through pixel (x, y) of an OpenGL camera.

    `view` and `projection` are PyBullet's column-major 16-float matrices (as returned by
    ``getDebugVisualizerCamera`` or ``computeViewMatrix``); pixel (0, 0) is the top left.
    """
    V = np.asarray(view, dtype=float).reshape(4, 4).T
    P = np.asarray(projection, dtype=float).reshape(4, 4).T
    inv = np.linalg.inv(P @ V)
    ndc_x, ndc_y = 2.0 * x / width - 1.0, 1.0 - 2.0 * y / height
    ends = []
    for z in (-1.0, 1.0):
        h = inv @ np.array([ndc_x, ndc_y, z, 1.0])
        ends.append(h[:3] / h[3])
    return ends[0], ends[1]


def ray_board_point(board, ray_from, ray_to):
    """Board point (u, v) where a world ray meets the board plane, or None (parallel/behind)."""
    o, d = np.asarray(ray_from, dtype=float), np.asarray(ray_to, dtype=float) - ray_from
    n = board.normal_world
    denom = d @ n
    if abs(denom) < 1e-12:
        return None
    s = ((board.origin_world - o) @ n) / denom
    if s < 0:
        return None
    return tuple(board.world_to_board(o + s * d))


def camera_yaw_pitch_deg(view_dir_world) -> tuple:
    """PyBullet debug-camera (yaw, pitch) in degrees whose eye lies along `view_dir_world` from the target.

    PyBullet puts the eye at ``target + d (sin y cos p, -cos y cos p, -sin p)`` for yaw y and
    pitch p (measured in its GUI); this inverts that for a unit direction (3,).
    """
    n = np.asarray(view_dir_world, dtype=float)
    n = n / np.linalg.norm(n)
    return float(np.degrees(np.arctan2(n[0], -n[1]))), float(-np.degrees(np.arcsin(np.clip(n[2], -1, 1))))


def fit_distance_m(size_m, projection, fill: float) -> float:
    """Camera distance at which a rectangle `size_m` (w, h) spans `fill` of the view in its tighter axis.

    `projection` is the camera's column-major OpenGL matrix (16 floats); its focal terms give
    the visible half-extent per metre of distance.
    """
    P = np.asarray(projection, dtype=float).reshape(4, 4).T
    w, h = np.asarray(size_m, dtype=float) / 2 / fill
    return float(max(w * P[0, 0], h * P[1, 1]))
