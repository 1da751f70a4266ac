"""What input means: key polls, commands, drags and the episode rules, as pure functions."""

from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from robot_app.geometry import camera_yaw_pitch_deg, fit_distance_m, pixel_ray, ray_board_point
from robot_app.teleop.core import (KEY_IS_DOWN, KEY_WAS_RELEASED, KEY_WAS_TRIGGERED, Command, KeyEvent, PointerEvent,
                                   TeleopConfig, TeleopState, decode_keys, episode_problem, teleop_step)

BOARD = (0.5, 0.4)
DT = 0.01
SPEED = 0.08
DRAW = 0.3
CFG = TeleopConfig(BOARD, teleop_speed_m_s=SPEED, draw_speed_m_s=DRAW)


def _run(events_per_tick, state=None, config=CFG):
    state = state or TeleopState(hand_board_m=np.zeros(2))
    actions = []
    for evs in events_per_tick:
        state, acts = teleop_step(state, evs, DT, config)
        actions.extend(acts)
    return state, actions


# ----- one poll of key flags -> events ------------------------------------------------------
def test_a_tap_inside_one_poll_is_never_dropped():
    # PyBullet reports a key pressed and released between two polls as RELEASED alone, or
    # with TRIGGERED (both seen under Xvfb): either is a tap
    assert decode_keys({"space": KEY_WAS_RELEASED}, set()) == [KeyEvent("space", "tap")]
    assert decode_keys({"space": KEY_WAS_TRIGGERED | KEY_WAS_RELEASED}, set()) == [KeyEvent("space", "tap")]


def test_press_hold_release_over_polls():
    assert decode_keys({"right": KEY_IS_DOWN | KEY_WAS_TRIGGERED}, set()) == [KeyEvent("right", "down")]
    assert decode_keys({"right": KEY_IS_DOWN}, {"right"}) == []  # still held (or the display's auto-repeat)
    assert decode_keys({"right": KEY_IS_DOWN | KEY_WAS_TRIGGERED}, {"right"}) == []
    assert decode_keys({"right": KEY_WAS_RELEASED}, {"right"}) == [KeyEvent("right", "up")]
    assert decode_keys({}, {"right"}) == [KeyEvent("right", "up")]  # a held key missing from a poll is up


def test_quit_keys_come_last_in_a_poll():
    events = decode_keys({"q": KEY_WAS_RELEASED, "space": KEY_WAS_RELEASED}, set())
    assert [e.key for e in events] == ["space", "q"]


# ----- motion ---------------------------------------------------------------------------------
def test_held_arrow_moves_the_hand_at_the_set_speed():
    state, _ = _run([[KeyEvent("right", "down")]] + [[]] * 9)
    assert_allclose(state.hand_board_m, [10 * SPEED * DT, 0.0])
    state, _ = _run([[KeyEvent("right", "up"), KeyEvent("w", "down")]] + [[]] * 4, state)
    assert_allclose(state.hand_board_m, [10 * SPEED * DT, 5 * SPEED * DT])
    diagonal, _ = _run([[KeyEvent("left", "down"), KeyEvent("down", "down")]])
    assert_allclose(np.linalg.norm(diagonal.hand_board_m), SPEED * DT)  # not sqrt(2) times faster


def test_a_tapped_arrow_nudges_one_tick():
    state, _ = _run([[KeyEvent("up", "tap")], []])
    assert_allclose(state.hand_board_m, [0.0, SPEED * DT])
    assert state.held == frozenset()


def test_hand_stays_on_the_board():
    state, _ = _run([[KeyEvent("right", "down")]] + [[]] * 1000)
    assert_allclose(state.hand_board_m, [BOARD[0] / 2 - 0.02, 0.0])


@pytest.mark.parametrize("event", [PointerEvent("down", None), PointerEvent("down", (0.1, 0.1), gesture=True),
                                   PointerEvent("move", (0.1, 0.1))])
def test_presses_off_the_board_gestures_and_hover_never_move_the_pen(event):
    state, actions = _run([[event]] + [[]] * 10)
    assert_allclose(state.hand_board_m, [0.0, 0.0])
    assert actions == []


# ----- episode commands -----------------------------------------------------------------------
def test_space_toggles_discard_drops_and_quit_keeps_a_partial():
    _, actions = _run([[KeyEvent("space", "tap")], [KeyEvent("space", "down")], [KeyEvent("space", "up")]])
    assert actions == ["start", "stop"]
    for key in ("x", "backspace"):
        _, actions = _run([[Command("start")], [KeyEvent(key, "tap")], [Command("discard")], [Command("stop")]])
        assert actions == ["start", "discard"]  # discard and stop do nothing when idle
    _, actions = _run([[Command("start")], [KeyEvent("r", "tap")], [Command("redo")]], config=replace(CFG, stroke_per_episode=False))
    assert actions == ["start", "discard", "redo", "start", "discard", "redo", "start"]  # Start/Stop framed takes
    state, actions = _run([[Command("redo")]])
    assert actions == ["redo"] and not state.recording  # the next stroke is the new take
    state, actions = _run([[Command("start")], [KeyEvent("q", "tap")], [Command("start")]])
    assert actions == ["start", "partial", "quit"] and state.done  # nothing after the quit
    state, actions = _run([[KeyEvent("escape", "tap")]])
    assert actions == ["quit"] and state.done


def test_stop_then_quit_in_one_poll_saves_the_episode():
    events = decode_keys({"q": KEY_WAS_RELEASED, "space": KEY_WAS_RELEASED}, set())
    _, actions = _run([[Command("start")], events])
    assert actions == ["start", "stop", "quit"]


def test_episode_rules():
    t = np.arange(50) * 0.01
    still = np.zeros((50, 2))
    assert "moved only 0.0 mm" in episode_problem(t[:20], still[:20])  # a click: nothing drawn, whatever its length
    short = np.column_stack([np.linspace(0, 0.02, 20), np.zeros(20)])
    assert "too short" in episode_problem(t[:20], short)
    assert "moved only 0.0 mm" in episode_problem(t, still)
    moving = np.column_stack([np.linspace(0, 0.006, 50), np.zeros(50)])
    assert episode_problem(t, moving) is None
    jitter = np.column_stack([0.004 * np.sin(np.arange(50)), np.zeros(50)])  # path long, never 5 mm away
    assert "moved only" in episode_problem(t, jitter)


# ----- the window's camera --------------------------------------------------------------------
def test_camera_yaw_pitch_inverts_pybullets_eye_direction():
    rng = np.random.default_rng(0)
    for _ in range(20):
        yaw, pitch = rng.uniform(-180, 180), rng.uniform(-80, 80)
        y, p = np.radians([yaw, pitch])
        eye_dir = [np.sin(y) * np.cos(p), -np.cos(y) * np.cos(p), -np.sin(p)]
        assert_allclose(camera_yaw_pitch_deg(eye_dir), (yaw, pitch), atol=1e-9)


def test_fit_distance_frames_the_board():
    from robot_app.sim.quiet import quiet_c_output

    with quiet_c_output():
        import pybullet as p
    proj = p.computeProjectionMatrixFOV(60, 4 / 3, 0.05, 5.0)
    d = fit_distance_m((0.5, 0.4), proj, fill=0.8)
    view = p.computeViewMatrix([0, 0, d], [0, 0, 0], [0, 1, 0])
    V, P = (np.asarray(m).reshape(4, 4).T for m in (view, proj))
    corners = np.array([[0.25, 0.2, 0, 1], [-0.25, -0.2, 0, 1]])
    clip = corners @ (P @ V).T
    ndc = clip[:, :2] / clip[:, 3:]
    assert max(np.abs(ndc).max(axis=0)) == pytest.approx(0.8)  # the tighter axis spans 80 %


def test_pixel_ray_hits_the_projected_point():
    from sim_fixtures import default_calibration

    from robot_app.sim.quiet import quiet_c_output

    with quiet_c_output():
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
