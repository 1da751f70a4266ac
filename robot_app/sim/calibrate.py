"""Board calibration by touching: the robot probes the board with its pen, as on a real cell.

The robot knows only a nominal board pose (where the board is supposed to be). For each touch
point it moves the pen `APPROACH_M` in front of the nominal plane, pointing along the nominal
normal, then advances slowly along it under velocity control until the simulated contact
force on the pen's ball tip exceeds `CONTACT_FORCE_N`. The ball centres at contact are fitted
by a least-squares plane, shifted by the ball radius onto the board surface. The measured
board frame is the nominal one moved onto the measured plane: the origin is the nominal
centre projected along the measured normal, u the nominal u axis projected onto the plane
(touching measures the plane; the in-plane placement follows the nominal board).
"""

import numpy as np

from robot_app.errors import UserError
from robot_app.geometry import BoardFrame, transform_from_origin_axes
from robot_app.io.calibration import Calibration, utc_now
from robot_app.robot.ik import pose_tracking_velocity, solve_tip_ik
from robot_app.robot.paths import min_jerk, min_jerk_duration
from robot_app.sim.scene import PEN_TIP_RADIUS_M
from robot_app.sim_defaults import TOUCH_POINTS_MAX, TOUCH_POINTS_MIN

APPROACH_M = 0.03  # start of each touch, in front of the nominal plane, m
SEARCH_M = 0.05  # how far behind the nominal plane the search goes before giving up, m
TOUCH_SPEED_M_S = 0.02  # constant advance speed while probing (0.02 mm per 1 kHz step), m/s
TRANSIT_SPEED_M_S = 0.3  # peak speed between touch points, m/s
SETTLE_S = 0.05  # hold at the end of each transit, s
CONTACT_FORCE_N = 1.0  # contact detection threshold on the pen tip, N
TOUCH_SPREAD = 0.35  # touch points at +-35 % of the board size from its centre


def touch_points_board(size_m, n_points: int) -> np.ndarray:
    """Touch points (n, 2) in nominal board coordinates, spread over the board.

    5 points: the centre and four near the corners; other counts: the centre (for n >= 4)
    and the rest evenly on an ellipse at `TOUCH_SPREAD` of the board size.
    """
    if not TOUCH_POINTS_MIN <= n_points <= TOUCH_POINTS_MAX:
        raise UserError(f"--points {n_points}: between {TOUCH_POINTS_MIN} (a plane) and {TOUCH_POINTS_MAX} touch points")
    half = np.asarray(size_m, dtype=float) * TOUCH_SPREAD
    if n_points == 5:
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float) * half
        return np.vstack([[0.0, 0.0], corners])
    ring = n_points - 1 if n_points >= 4 else n_points
    ang = np.pi / 4 + 2 * np.pi * np.arange(ring) / ring
    pts = np.column_stack([np.cos(ang), np.sin(ang)]) * half * np.sqrt(2)
    pts = np.clip(pts, -half * 1.2, half * 1.2)
    return np.vstack([[0.0, 0.0], pts]) if n_points >= 4 else pts


def fit_plane(points) -> tuple:
    """Least-squares plane through points (N, 3): ``(centroid (3,), unit normal (3,), residuals (N,))``."""
    P = np.asarray(points, dtype=float)
    c = P.mean(axis=0)
    n = np.linalg.svd(P - c)[2][-1]
    return c, n, (P - c) @ n


def _drive(scene, kin, path, axis, stop=None) -> bool:
    """Track tip positions ``path(t) -> (p_ref (3,), v_ref (3,))`` for t = dt, 2 dt, ... until None.

    Returns True if `stop()` became true (the arm is then halted), False at the path's end.
    """
    i = 1
    while (ref := path(i * scene.dt_s)) is not None:
        q, _ = scene.joint_state()
        scene.set_joint_velocities(pose_tracking_velocity(kin, q, ref[0], ref[1], axis))
        scene.step()
        if stop is not None and stop():
            scene.set_joint_velocities(np.zeros(7))
            return True
        i += 1
    return False


def _move_tip(scene, kin, p_to, axis, peak_speed_m_s) -> None:
    """Move the tip on a straight minimum-jerk line to `p_to` with the pen along `axis`, then settle."""
    q, _ = scene.joint_state()
    p_from = kin.tip_position(q)
    T = min_jerk_duration(float(np.linalg.norm(np.asarray(p_to) - p_from)), peak_speed_m_s, 0.05)

    def path(t):
        return None if t > T + SETTLE_S else min_jerk(p_from, p_to, T, t)

    _drive(scene, kin, path, axis)


def _touch(scene, kin, p_start, normal, index) -> np.ndarray:
    """Guarded move along -normal from `p_start` at constant speed; the ball centre (3,) at contact."""
    axis = -normal
    travel = APPROACH_M + SEARCH_M
    v = -TOUCH_SPEED_M_S * normal
    hit = _drive(scene, kin, lambda t: (p_start + t * v, v) if t * TOUCH_SPEED_M_S <= travel else None, axis,
                 stop=lambda: scene.pen_board_contact_force_n() > CONTACT_FORCE_N)
    if not hit:
        raise UserError(f"calibration touch {index + 1}: no contact within {SEARCH_M * 1e3:.0f} mm behind the nominal "
                        f"board plane; is the board where --board-center/--board-tilt-deg say?")
    q, _ = scene.joint_state()
    T = kin.tip_pose(q)
    centre = T[:3, 3] - PEN_TIP_RADIUS_M * T[:3, 2]
    _move_tip(scene, kin, p_start, axis, TRANSIT_SPEED_M_S)  # back off
    return centre


def calibrate_board(scene, kin, nominal: BoardFrame, n_points: int = 5, on_point=None) -> Calibration:
    """Touch the board of `scene` at `n_points` points and fit its pose.

    Parameters
    ----------
    scene : Scene
        The cell (its true board is unknown to this procedure); reset here.
    kin : PandaKinematics
    nominal : BoardFrame
        Where the board is supposed to be: start of the search and in-plane axes.
    n_points : int
        Number of touches (>= 3).
    on_point : callable, optional
        Called after each touch (progress).
    """
    targets = nominal.board_to_world(touch_points_board(nominal.size_m, n_points))
    n_nom = nominal.normal_world
    starts = targets + APPROACH_M * n_nom
    first = solve_tip_ik(kin, starts[0], -n_nom)
    if not first.converged:
        raise UserError("calibration: the first touch point is not reachable; check --board-center/--board-tilt-deg")
    scene.reset(first.q_rad)
    scene.set_pen_board_collision(True)
    centres = []
    for i, start in enumerate(starts):
        _move_tip(scene, kin, start, -n_nom, TRANSIT_SPEED_M_S)
        centres.append(_touch(scene, kin, start, n_nom, i))
        if on_point is not None:
            on_point()
    scene.set_pen_board_collision(False)
    centres = np.array(centres)
    c, n, residuals = fit_plane(centres)
    n = n if n @ n_nom > 0 else -n
    surface = centres - PEN_TIP_RADIUS_M * n
    plane_point = c - PEN_TIP_RADIUS_M * n
    o = nominal.origin_world
    origin = o - ((o - plane_point) @ n) * n
    board = BoardFrame(transform_from_origin_axes(origin, nominal.R_world_board[:, 0], n), nominal.size_m)
    return Calibration(
        board=board, pen_offset_m=kin.pen_offset_m, pen_tip_radius_m=PEN_TIP_RADIUS_M,
        fit_rms_m=float(np.sqrt(np.mean(residuals**2))), fit_max_m=float(np.abs(residuals).max()),
        points_base_m=surface,
        method=(f"touch probing in simulation: {n_points} points, {TOUCH_SPEED_M_S * 1e3:.0f} mm/s, contact at "
                f"{CONTACT_FORCE_N:g} N on a {PEN_TIP_RADIUS_M * 1e3:.0f} mm ball tip; least-squares plane; "
                f"in-plane axes from the nominal board"),
        created_utc=utc_now(), sim_board=scene.config.board)
