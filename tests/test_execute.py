"""Execution on the board: an analytic converging field drives the simulated pen.

The field ``v = -A (p - g)`` (a spiral sink, A = rate [[1, -w], [w, 1]]) has the closed-form
solution ``p(t) = g + expm(-A t) (p0 - g)``, an independent reference for the executed path.
"""

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import expm
from sim_fixtures import write_default_calibration

from robot_app.modes.execute import ExecuteRequest, run_execute
from robot_app.geometry import BoardFrame, upright_board_transform
from robot_app.io.calibration import load_calibration, save_calibration
from robot_app.robot.paths import path_distance
from robot_app.sim.executor import FIELD, PUSH, ExecuteConfig, Push

RATE_1_S = 1.5
TURN = 0.5
TRANSIENT_S = ExecuteConfig().ramp_s + 0.05  # the field is ramped in from rest: compare in time after this


class SpiralField:
    """A converging analytic field in board metres with the model interface execute uses."""

    units = "m"
    certificate = {"passed": True, "note": "analytic: globally exponentially stable"}
    provenance = {"source": "analytic spiral sink"}

    def __init__(self, goal=(0.0, 0.0)):
        self.goal = np.asarray(goal, dtype=float)
        self.A = RATE_1_S * np.array([[1.0, -TURN], [TURN, 1.0]])

    def velocity(self, x):
        return -(np.asarray(x, dtype=float) - self.goal) @ self.A.T

    def solution(self, p0, t_s):
        """Closed form p(t) (len(t), 2) from p0 (2,) about this field's goal."""
        return np.array([self.goal + expm(-self.A * t) @ (np.asarray(p0) - self.goal) for t in t_s])


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    return write_default_calibration(tmp_path_factory.mktemp("cal") / "board.json")


def _run(tmp_path, cal, starts, model=None, **kw):
    req = ExecuteRequest(model_path=tmp_path / "spiral.pt", starts=tuple(starts), calibration_path=cal,
                         runs_root=tmp_path / "runs", name="run", video=kw.pop("video", False), progress=False,
                         time_limit_s=kw.pop("time_limit_s", 10.0), **kw)
    summary = run_execute(req, model=model or SpiralField(), print_fn=lambda *_: None)
    with np.load(tmp_path / "runs" / "run" / "log.npz", allow_pickle=False) as z:
        log = {k: z[k] for k in z.files}
    return summary, log


def _field_ticks(log, i):
    return np.flatnonzero((log["start"] == i) & (log["phase"] == FIELD))


def test_four_starts_converge_on_the_plane_along_the_closed_form_path(tmp_path, calibration):
    starts = [(0.12, 0.08), (-0.15, 0.10), (-0.10, -0.12), (0.16, -0.09)]
    summary, log = _run(tmp_path, calibration, starts)
    assert summary["all_converged"]
    assert (tmp_path / "runs" / "run" / "summary.json").is_file()
    for i, s in enumerate(summary["starts"]):
        assert s["converged"] and s["final_error_mm"] <= 1.0
        assert s["max_off_plane_mm"] < 0.1
        assert s["max_deviation_from_rollout_mm"] < 1.0
        assert s["peak_joint_speed_ratio"] <= 0.9 + 1e-6
        # the executed path against the closed-form solution of the ODE from the same point:
        # as a path, and in time once the ramp-in from rest is over
        idx = _field_ticks(log, i)
        p = log["p_board_m"][idx]
        t = log["t_s"][idx] - log["t_s"][idx[0]]
        exact = SpiralField().solution(p[0], np.linspace(0.0, t[-1], 4000))
        assert path_distance(p, exact).max() < 5e-4
        k = int(np.searchsorted(t, TRANSIENT_S))
        assert np.linalg.norm(p[k:] - SpiralField().solution(p[k], t[k:] - t[k]), axis=1).max() < 5e-4
    # what the log says about the plane agrees with FK of the logged joint angles
    from sim_fixtures import kinematics

    board = load_calibration(calibration).board
    k = _field_ticks(log, 0)[::500]
    uvw = board.world_to_board_uvw(kinematics().tip_positions(log["q_rad"][k]))
    assert_allclose(uvw[:, :2], log["p_board_m"][k], atol=1e-9)
    assert_allclose(uvw[:, 2], log["w_board_m"][k], atol=1e-9)


def test_the_control_rate_sets_the_tick_and_a_1_khz_loop_also_follows_the_closed_form(tmp_path, calibration):
    start = (0.12, 0.08)
    summary, log = _run(tmp_path, calibration, [start], control_hz=1000.0)
    assert summary["config"]["control_hz"] == 1000.0 and summary["config"]["physics_hz"] == 1000.0
    idx = _field_ticks(log, 0)
    assert_allclose(np.diff(log["t_s"][idx]), 1 / 1000.0, atol=1e-9)  # one log row per control tick
    s = summary["starts"][0]
    assert s["converged"] and s["final_error_mm"] <= 1.0 and s["max_off_plane_mm"] < 0.1
    p = log["p_board_m"][idx]
    exact = SpiralField().solution(p[0], np.linspace(0.0, log["t_s"][idx[-1]] - log["t_s"][idx[0]], 4000))
    assert path_distance(p, exact).max() < 5e-4


def test_a_control_rate_must_divide_the_physics_rate():
    from robot_app.errors import UserError
    from robot_app.sim.executor import physics_steps_per_tick

    assert physics_steps_per_tick(1000.0, 1000.0) == 1 and physics_steps_per_tick(1000.0, 250.0) == 4
    with pytest.raises(UserError, match="must divide the physics rate"):
        physics_steps_per_tick(1000.0, 300.0)
    with pytest.raises(UserError, match="must divide the physics rate"):
        physics_steps_per_tick(1000.0, 2000.0)


def test_retargeted_goal_on_a_moved_tilted_board(tmp_path):
    moved = BoardFrame(upright_board_transform([0.55, 0.05, 0.70], 32.0, 6.0), (0.5, 0.4))
    cal = write_default_calibration(tmp_path / "default.json")
    c = load_calibration(cal)
    from dataclasses import replace

    save_calibration(tmp_path / "moved.json", replace(c, board=moved, sim_board=moved,
                                                      points_base_m=moved.board_to_world(c.points_base_m[:, :2] * 0)))
    goal = (0.06, -0.04)
    summary, log = _run(tmp_path, tmp_path / "moved.json", [(-0.12, 0.1), (0.15, 0.08)], goal=goal)
    assert summary["placement"]["goal_board_m"] == list(goal)
    for i, s in enumerate(summary["starts"]):
        assert s["converged"] and s["max_off_plane_mm"] < 0.1
        last = _field_ticks(log, i)[-1]
        # the pen ends at the retargeted goal on the moved board, in the world
        assert np.linalg.norm(log["tip_world_m"][last] - moved.board_to_world(goal)) < 1.5e-3
        assert abs(moved.world_to_board_uvw(log["tip_world_m"][last])[2]) < 1e-4


def test_push_recovery(tmp_path, calibration):
    summary, log = _run(tmp_path, calibration, [(0.12, 0.08)], pushes=(Push(0.4, 0.0, -0.05),))
    s = summary["starts"][0]
    assert s["converged"] and s["final_error_mm"] <= 1.0
    assert s["pushes"][0]["displacement_mm"] > 40.0  # the hand really moved the pen
    pushed = np.flatnonzero(log["phase"] == PUSH)
    assert len(pushed) > 0
    after = _field_ticks(log, 0)
    after = after[after > pushed[-1]]
    assert len(after) > 100 and np.linalg.norm(log["p_board_m"][after[-1]]) < 1.1e-3
    assert s["max_off_plane_mm"] < 0.1
    # after the push the field's own path from the release point is followed
    assert s["max_deviation_from_rollout_mm"] < 1.0


def test_video_decodes_with_one_ink_colour_per_start_where_each_tip_went(tmp_path, calibration):
    """The review video at 1280 x 720: each start's ink, in the board view, has that start's colour and lies on
    the path its logged tip drew on the board."""
    import cv2

    from robot_app.io.video import moov_before_mdat, probe, read_frames
    from robot_app.report.figures import start_colours
    from robot_app.sim.review import INK_CONTACT_M, board_to_frame_px, video_layout

    summary, log = _run(tmp_path, calibration, [(0.15, 0.12), (-0.15, -0.1)], video=True, workers=2,
                        time_limit_s=1.5)
    video = tmp_path / "runs" / "run" / "video.mp4"
    info = probe(video)
    expected = int(np.floor((log["t_s"][-1] - log["t_s"][0]) * 30 + 1e-9)) + 1
    assert info["codec"] == "h264" and info["pix_fmt"] == "yuv420p" and (info["width"], info["height"]) == (1280, 720)
    assert info["frames"] == expected == summary["video"]["frames"]
    assert moov_before_mdat(video)
    frame = read_frames(video, [expected - 1])[0].astype(int)
    board = load_calibration(calibration).board
    L = video_layout(1280, 720, board.size_m)
    bx, by, bw, bh = L.board
    touching = np.abs(log["w_board_m"]) <= INK_CONTACT_M
    colours = [np.array(c[:3]) * 255 for c in start_colours(2)]
    masks = []
    for i in range(2):
        k = np.flatnonzero(touching & (log["start"] == i))
        strokes = np.split(k, np.flatnonzero(np.diff(k) > 1) + 1)  # the pen lifts between strokes
        m = np.zeros((720, 1280), np.uint8)
        cv2.polylines(m, [np.round(board_to_frame_px(log["p_board_m"][r], L, board.size_m)).astype(np.int32)
                          for r in strokes], False, 1, 1)
        masks.append(m)
    for i in range(2):
        other = cv2.distanceTransform((1 - masks[1 - i]), cv2.DIST_L2, 3) > 12  # away from the other path
        pen = np.ones((720, 1280), bool)
        c = np.round(board_to_frame_px(log["p_board_m"][-1:], L, board.size_m)[0]).astype(int)
        pen[c[1] - 15:c[1] + 16, c[0] - 15:c[0] + 16] = False  # and from the pen marker
        ink = (np.abs(frame - colours[i]).max(axis=2) <= 40) & other & pen
        ink[:by] = ink[by + bh:] = False
        ink[:, :bx] = ink[:, bx + bw:] = False  # the board view only (not the legend's swatches)
        assert ink.sum() > 150, i
        dist = cv2.distanceTransform((1 - masks[i]), cv2.DIST_L2, 3)
        assert np.percentile(dist[ink], 99) <= 3.0  # start i's colour lies on start i's path
        on_path = (masks[i] > 0) & other & pen
        covered = cv2.dilate(ink.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        assert covered[on_path].mean() > 0.9  # and the whole path is inked
    assert np.abs(colours[0] - colours[1]).max() > 100  # two different inks
    assert json.loads((tmp_path / "runs" / "run" / "summary.json").read_text())["video"]["files"] == [str(video)]


def test_video_per_start_splits_the_run(tmp_path, calibration):
    from robot_app.io.video import probe

    summary, log = _run(tmp_path, calibration, [(0.12, 0.08), (-0.1, -0.1)], video=True, video_per_start=True,
                        workers=0, time_limit_s=0.6)
    files = summary["video"]["files"]
    assert [f.rsplit("/", 1)[1] for f in files] == ["video_start00.mp4", "video_start01.mp4"]
    for i, f in enumerate(files):
        t = log["t_s"][log["start"] == i]
        assert probe(f)["frames"] == int(np.floor((t[-1] - t[0]) * 30 + 1e-9)) + 1


def test_a_named_run_is_not_replaced_without_force(tmp_path, calibration):
    from robot_app.errors import UserError

    _run(tmp_path, calibration, [(0.1, 0.05)], time_limit_s=0.3)
    summary = tmp_path / "runs" / "run" / "summary.json"
    first = summary.read_bytes()
    with pytest.raises(UserError, match="runs/run: exists; pass --force"):
        _run(tmp_path, calibration, [(0.1, 0.05)], time_limit_s=0.3)
    assert summary.read_bytes() == first
    _run(tmp_path, calibration, [(-0.1, 0.05)], time_limit_s=0.3, force=True)
    assert json.loads(summary.read_text())["starts"][0]["start_board_m"] == [-0.1, 0.05]
