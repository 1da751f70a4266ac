"""Board frame conventions, polyline distance, and Pinocchio FK/Jacobian against PyBullet."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_almost_equal
from sim_fixtures import kinematics

from robot_app.errors import UserError
from robot_app.geometry import (BoardFrame, point_to_polyline_distance, transform_from_origin_axes,
                                upright_board_transform)
from robot_app.robot.ik import solve_tip_ik

FK_TOL_M = 1e-6
JAC_TOL = 1e-6


def test_vertical_board_axes_face_the_robot():
    T = upright_board_transform([0.6, 0.0, 0.75], tilt_deg=0.0)
    u, v, n = T[:3, 0], T[:3, 1], T[:3, 2]
    # robot at the origin looks along +x: its right is -y, up is +z, the normal points back at it
    assert_array_almost_equal(u, [0, -1, 0])
    assert_array_almost_equal(v, [0, 0, 1])
    assert_array_almost_equal(n, [-1, 0, 0])
    assert_array_almost_equal(np.cross(u, v), n)


def test_tilt_leans_the_board_back():
    T = upright_board_transform([0.6, 0.0, 0.75], tilt_deg=90.0)
    assert_array_almost_equal(T[:3, 2], [0, 0, 1])  # lying flat, face up
    assert_array_almost_equal(T[:3, 1], [1, 0, 0])  # its top away from the robot


def test_points_and_velocities_round_trip():
    rng = np.random.default_rng(1)
    T = transform_from_origin_axes(rng.normal(size=3), rng.normal(size=3), rng.normal(size=3))
    board = BoardFrame(T, (0.5, 0.4))
    uv = rng.uniform(-0.2, 0.2, size=(20, 2))
    p_world = board.board_to_world(uv)
    assert_allclose(board.world_to_board_uvw(p_world)[:, 2], 0.0, atol=1e-12)
    assert_allclose(board.world_to_board(p_world), uv, atol=1e-12)
    v_uv = rng.normal(size=(20, 2))
    v_world = board.velocity_board_to_world(v_uv)
    assert_allclose(v_world @ board.normal_world, 0.0, atol=1e-12)
    assert_allclose(board.velocity_world_to_board(v_world), v_uv, atol=1e-12)
    # a point above the board: its height is the distance along the normal
    assert_allclose(board.world_to_board_uvw(p_world[0] + 0.01 * board.normal_world)[2], 0.01)


def test_board_rejects_non_rotation():
    T = np.eye(4)
    T[0, 0] = 2.0
    with pytest.raises(UserError, match="not a proper rotation"):
        BoardFrame(T, (0.5, 0.4))


def test_polyline_distance_against_brute_force():
    rng = np.random.default_rng(2)
    poly = np.cumsum(rng.normal(size=(15, 2)), axis=0)
    pts = rng.normal(size=(40, 2)) * 3
    s = np.linspace(0, 1, 20001)[:, None]
    dense = np.concatenate([a + s * (b - a) for a, b in zip(poly[:-1], poly[1:])])
    brute = np.min(np.linalg.norm(pts[:, None] - dense[None], axis=-1), axis=1)
    assert_allclose(point_to_polyline_distance(pts, poly), brute, atol=1e-3)
    assert point_to_polyline_distance(poly, poly).max() < 1e-12


def test_fk_and_jacobian_match_pybullet_on_random_configurations():
    from robot_app.sim.scene import Scene

    kin = kinematics()
    rng = np.random.default_rng(0)
    with Scene() as scene:
        for _ in range(25):
            q = rng.uniform(kin.q_lower_rad, kin.q_upper_rad)
            scene.set_joint_state(q)
            T_pb, J_pb = scene.tip_pose(), scene.tip_jacobian()
            T_pin, J_pin = kin.pose_and_jacobian(q)
            assert np.abs(T_pb[:3, 3] - T_pin[:3, 3]).max() <= FK_TOL_M
            assert np.abs(T_pb[:3, :3] - T_pin[:3, :3]).max() <= FK_TOL_M
            assert np.abs(J_pb - J_pin).max() <= JAC_TOL


def test_pen_tip_is_offset_along_the_hand_axis():
    kin = kinematics()
    q = np.array([0.1, -0.5, 0.2, -2.0, 0.1, 1.7, 0.6])
    import pinocchio as pin

    pin.framesForwardKinematics(kin.model, kin.data, q)
    hand = kin.data.oMf[kin.model.getFrameId("panda_hand")].homogeneous.copy()
    assert_allclose(kin.tip_position(q), hand[:3, 3] + kin.pen_offset_m * hand[:3, 2], atol=1e-12)


def test_jacobian_matches_finite_differences():
    kin = kinematics()
    q = np.array([0.3, -0.4, -0.2, -1.9, 0.2, 1.8, 0.9])
    J = kin.jacobian(q)
    h = 1e-7
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        fd = (kin.tip_position(q + dq) - kin.tip_position(q - dq)) / (2 * h)
        assert_allclose(J[:3, j], fd, atol=1e-6)


def test_ik_reaches_the_default_drawing_area_with_margin():
    from robot_app.sim.scene import default_board

    kin, board = kinematics(), default_board()
    for u in (-0.2, 0.0, 0.2):
        for v in (-0.15, 0.0, 0.15):
            r = solve_tip_ik(kin, board.board_to_world([u, v]), -board.normal_world)
            assert r.converged
            assert r.min_margin_rad >= 0.5, (u, v, r.min_margin_rad)
            assert_allclose(kin.tip_pose(r.q_rad)[:3, 2], -board.normal_world, atol=1e-5)
