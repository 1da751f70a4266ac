"""Keyboard and mouse teleop driven headless by synthetic events."""

import numpy as np
from numpy.testing import assert_allclose
from sim_fixtures import default_calibration, kinematics

from robot_app.sim.recorder import RecordConfig
from robot_app.sim.teleop import (KeyEvent, MouseEvent, TeleopState, pixel_ray, ray_board_point, teleop_loop,
                                  teleop_step)

BOARD = (0.5, 0.4)
DT = 0.01
SPEED = 0.08


def _run(events_per_tick, state=None):
    state = state or TeleopState(hand_board_m=np.zeros(2))
    actions = []
    for evs in events_per_tick:
        state = teleop_step(state, evs, DT, BOARD, SPEED)
        actions.extend(state.actions)
    return state, actions


def test_held_arrow_moves_the_hand_at_the_set_speed():
    state, _ = _run([[KeyEvent("right", "down")]] + [[]] * 9)
    assert_allclose(state.hand_board_m, [10 * SPEED * DT, 0.0])
    state, _ = _run([[KeyEvent("right", "up"), KeyEvent("w", "down")]] + [[]] * 4, state)
    assert_allclose(state.hand_board_m, [10 * SPEED * DT, 5 * SPEED * DT])
    # diagonal keys keep the speed, not sqrt(2) of it
    s2, _ = _run([[KeyEvent("left", "down"), KeyEvent("down", "down")]])
    assert_allclose(np.linalg.norm(s2.hand_board_m), SPEED * DT)


def test_hand_stays_on_the_board():
    state, _ = _run([[KeyEvent("right", "down")]] + [[]] * 1000)
    assert_allclose(state.hand_board_m, [BOARD[0] / 2 - 0.02, 0.0])


def test_space_starts_and_stops_and_q_quits_saving():
    state, actions = _run([[KeyEvent("space", "down")], [], [KeyEvent("space", "up")], [KeyEvent("space", "down")]])
    assert actions == ["start", "stop"] and not state.recording
    state, actions = _run([[KeyEvent("space", "down")], [KeyEvent("q", "down")]])
    assert actions == ["start", "stop", "quit"] and state.done


def test_mouse_drag_pulls_the_hand_with_capped_speed():
    target = (0.1, -0.05)
    state, _ = _run([[MouseEvent("down", target)]])
    assert_allclose(np.linalg.norm(state.hand_board_m), SPEED * DT)  # capped
    state, _ = _run([[]] * 200, state)
    assert_allclose(state.hand_board_m, target, atol=1e-12)
    state, _ = _run([[MouseEvent("move", (0.0, 0.0))], [MouseEvent("up", None)], [MouseEvent("move", (0.2, 0.1))]] + [[]] * 5, state)
    # after the button went up, moves do not drag
    assert np.linalg.norm(state.hand_board_m - np.array(target)) <= 2 * SPEED * DT + 1e-12


def test_pixel_ray_hits_the_projected_point():
    import pybullet as p

    view = p.computeViewMatrix([0.0, 0.0, 1.2], [0.6, 0.0, 0.75], [0, 0, 1])
    proj = p.computeProjectionMatrixFOV(60, 640 / 480, 0.05, 5.0)
    board = default_calibration().board
    target = board.board_to_world([0.07, -0.04])
    V, P = (np.asarray(m).reshape(4, 4).T for m in (view, proj))
    clip = P @ V @ np.append(target, 1.0)
    ndc = clip[:3] / clip[3]
    x, y = (ndc[0] + 1) / 2 * 640, (1 - ndc[1]) / 2 * 480
    assert_allclose(ray_board_point(board, *pixel_ray(640, 480, view, proj, x, y)), [0.07, -0.04], atol=1e-6)


def test_scripted_keyboard_session_records_an_episode_that_moves_the_pen():
    from robot_app.robot.ik import solve_tip_ik
    from robot_app.sim.scene import Scene

    kin, board = kinematics(), default_calibration().board
    q0 = solve_tip_ik(kin, board.board_to_world([0.0, 0.0]), -board.normal_world).q_rad
    script = [[KeyEvent("space", "down"), KeyEvent("d", "down")]] + [[]] * 49 + \
             [[KeyEvent("d", "up")]] + [[]] * 30 + [[KeyEvent("space", "down")], [KeyEvent("q", "down")]]
    ticks = iter(script)
    episodes = []
    with Scene() as scene:
        teleop_loop(scene, kin, board, RecordConfig(), lambda: next(ticks, []), on_start=lambda: None,
                    on_stop=lambda buf, partial=False: episodes.append(buf.arrays()), q_start=q0)
    assert len(episodes) == 1
    a = episodes[0]
    assert len(a["t_s"]) == 81  # one sample per tick from the first SPACE up to the second
    # 50 ticks of 10 ms with the key held at the default speed 0.08 m/s -> u = 0.04 m
    assert_allclose(a["p_board_m"][-1], [0.04, 0.0], atol=0.3e-3)
    assert np.abs(a["w_board_m"]).max() < 0.5e-3
    assert_allclose(kin.tip_positions(a["q_rad"]), a["tip_world_m"], atol=1e-9)
