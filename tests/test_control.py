"""The plane controller's math against independent computations, on random Panda postures."""

import numpy as np
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation
from sim_fixtures import kinematics

from robot_app.robot.control import (ControlConfig, PlaneController, damping_sq, dls_with_exact_nullspace,
                                     limit_joint_speed, orientation_error)
from robot_app.robot.field import BoardField, Placement, cap_speed
from robot_app.sim.scene import default_board


def _random_q(rng, kin, n):
    mid = (kin.q_lower_rad + kin.q_upper_rad) / 2
    half = (kin.q_upper_rad - kin.q_lower_rad) / 2
    return mid + 0.6 * half * rng.uniform(-1, 1, size=(n, 7))


def test_dls_is_the_pseudo_inverse_away_from_singularities_and_the_projector_is_exact():
    rng = np.random.default_rng(0)
    kin = kinematics()
    for q in _random_q(rng, kin, 10):
        J = kin.jacobian(q)
        twist, z = rng.normal(size=6), rng.normal(size=7)
        dq, sigma_min = dls_with_exact_nullspace(J, twist, z, sigma_damp=1e-6, damping_max=1e-2)
        assert sigma_min > 1e-6
        N = np.eye(7) - np.linalg.pinv(J) @ J
        assert_allclose(dq, np.linalg.pinv(J) @ twist + N @ z, atol=1e-10)
        assert_allclose(J @ dq, twist, atol=1e-10)  # the posture term does not disturb the task


def test_damping_only_near_singularities_and_null_space_still_exact():
    assert damping_sq(0.05, 0.04, 0.04) == 0.0
    assert damping_sq(0.0, 0.04, 0.04) == 0.04**2
    # a Panda Jacobian with its smallest singular value pushed to 0.01: damped, and the posture
    # term stays in J's null space
    kin = kinematics()
    U, sv, Vt = np.linalg.svd(kin.jacobian(np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.9, 0.785])))
    sv[-1] = 0.01
    J = U @ np.diag(sv) @ Vt[:6]
    z = np.arange(7.0)
    dq_task, s_min = dls_with_exact_nullspace(J, np.ones(6), np.zeros(7), 0.04, 0.04)
    dq_all, _ = dls_with_exact_nullspace(J, np.ones(6), z, 0.04, 0.04)
    assert s_min < 0.04
    assert_allclose(J @ (dq_all - dq_task), 0.0, atol=1e-12)
    assert np.linalg.norm(dq_task) < np.linalg.norm(np.linalg.pinv(J) @ np.ones(6))  # damping bounds it


def test_joint_speed_limit_scales_the_whole_vector():
    dq_max = np.array([2.0, 2.0, 2.0, 2.0, 2.5, 2.5, 2.5])
    dq = np.array([1.0, -4.0, 0.5, 0.0, 0.0, 1.0, 0.0])
    out, ratio = limit_joint_speed(dq, dq_max)
    assert ratio == 2.0
    assert_allclose(out, dq / 2.0)
    assert np.all(np.abs(out) <= dq_max + 1e-12)
    same, _ = limit_joint_speed(dq / 4, dq_max)
    assert_allclose(same, dq / 4)


def test_orientation_error_is_the_rotation_vector_for_small_errors():
    rng = np.random.default_rng(1)
    R_des = Rotation.random(random_state=2).as_matrix()
    for _ in range(5):
        rotvec = rng.normal(size=3) * 1e-3
        R = Rotation.from_rotvec(-rotvec).as_matrix() @ R_des  # R_des = exp(rotvec) R
        assert_allclose(orientation_error(R, R_des), rotvec, atol=1e-8)


def test_speed_scale_and_cap_keep_the_direction():
    class Uniform:
        def velocity(self, x):
            return np.tile([3.0, 4.0], (len(x), 1))

    f = BoardField(Uniform(), Placement(0.01, [0.0, 0.0], [0.0, 0.0]), speed_scale=2.0, max_speed_m_s=0.05)
    v = f.velocity(np.zeros((2, 2)))
    assert_allclose(v, [[0.03, 0.04]] * 2)  # 2 * 0.01 * (3, 4) = (0.06, 0.08): capped to 0.05 m/s
    assert_allclose(cap_speed(np.array([[0.0, 0.0]]), 0.05), [[0.0, 0.0]])


def test_field_step_twist_holds_plane_and_pen():
    """The commanded joint velocity produces the intended tip twist: field in plane, -k w normal."""
    kin = kinematics()
    board = default_board()
    from robot_app.robot.ik import solve_tip_ik

    q = solve_tip_ik(kin, board.board_to_world([0.05, 0.02, 0.001]), -board.normal_world).q_rad

    class Const:
        goal_board_m = np.zeros(2)

        def velocity(self, p):
            return np.array([[0.02, -0.01]])

    ctrl = PlaneController(kin, board, ControlConfig(posture_gain_1_s=0.0))
    ctrl.hold_orientation(kin.tip_pose(q)[:3, :3])
    step = ctrl.field_step(q, Const())
    twist = kin.jacobian(q) @ step.dq_cmd_rad_s
    v_expected = board.velocity_board_to_world([0.02, -0.01]) - 50.0 * step.uvw_board_m[2] * board.normal_world
    assert_allclose(step.uvw_board_m[2], 0.001, atol=1e-6)
    assert_allclose(twist[:3], v_expected, atol=1e-9)
    R = kin.tip_pose(q)[:3, :3]
    assert_allclose(twist[3:], 20.0 * orientation_error(R, ctrl.R_hold), atol=1e-9)
    assert_allclose(ctrl.R_hold[:, 2], -board.normal_world, atol=1e-12)  # the held pen points into the board
    assert np.linalg.norm(twist[3:]) < 1e-4  # IK left the pen perpendicular to ~1e-6 rad
