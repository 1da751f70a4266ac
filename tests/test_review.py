"""Review-video pieces: the layered render equals a full render; ink strokes; frame timing."""

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from robot_app.sim.camera import Camera, CameraConfig, RobotLayerCamera
from robot_app.io.video import frame_ticks
from robot_app.sim.review import INK_SPACING_M, drawable_segments, ink_strokes
from robot_app.sim.scene import Scene


def test_robot_layer_over_static_background_equals_a_full_render():
    config = CameraConfig(width=160, height=120)
    q = np.array([0.3, -0.2, 0.1, -2.1, 0.2, 1.9, 0.5])
    with Scene() as scene:
        scene.set_joint_state(q)
        full_rgb, full_depth = Camera(scene.client, config).render()
    with Scene() as scene:
        layers = RobotLayerCamera(scene, config)
        rgb, depth = layers.render(q)
        assert scene.client.getNumBodies() == 1  # only the robot is rendered per frame
    assert_array_equal(rgb, full_rgb)
    assert_array_equal(depth, full_depth)


def test_ink_strokes_break_where_the_pen_lifts_and_are_decimated():
    t = np.arange(100)
    p = np.column_stack([t * 1e-4, np.zeros(100)])  # 0.1 mm per tick
    tip = np.column_stack([p, np.zeros(100)])
    touching = np.ones(100, dtype=bool)
    touching[40:50] = False
    world, board, tick, start = ink_strokes(tip, p, touching)
    assert start.sum() == 2 and tick[start].tolist() == [0, 50]
    assert np.all(np.diff(board[~start][:5, 0]) >= INK_SPACING_M - 1e-12)
    runs = drawable_segments(np.ones(len(tick), dtype=bool), start)
    assert len(runs) == 2  # no segment across the lift


def test_frame_ticks_show_the_latest_sample_at_each_frame_time():
    t = np.arange(0, 2.0005, 0.001)  # 1 kHz for 2 s
    ticks = frame_ticks(t, 30)
    assert len(ticks) == 61 and ticks[0] == 0 and ticks[-1] == 2000
    assert np.all(t[ticks] <= np.arange(61) / 30 + 1e-12)
    assert np.all(np.arange(61) / 30 - t[ticks] < 1e-3)


# ----- the views' geometry ----------------------------------------------------------------------
# The pen's body (7 mm radius) overhangs its 2 mm ball, so seen obliquely the contact point is behind the
# pen's own end; a surface less than this far in front of it along the ray is the pen, not the arm, m.
PEN_SELF_OCCLUSION_M = 0.02
def test_board_view_shows_the_board_over_most_of_the_frame_height():
    from robot_app.sim.review import board_corners_m, board_to_frame_px, video_layout
    from robot_app.sim_defaults import BOARD_SIZE_M

    for w, h in [(1280, 720), (640, 360), (1920, 1080)]:
        L = video_layout(w, h, BOARD_SIZE_M)
        px = board_to_frame_px(board_corners_m(BOARD_SIZE_M), L, BOARD_SIZE_M)
        span_y = px[:, 1].max() - px[:, 1].min()
        assert span_y >= 0.6 * h, (w, h, span_y)
        # facing the board: a rectangle with the board's aspect, u to the right and v up
        span_x = px[:, 0].max() - px[:, 0].min()
        assert span_x / span_y == pytest.approx(BOARD_SIZE_M[0] / BOARD_SIZE_M[1], rel=0.01)
        assert px[1, 0] > px[0, 0] and px[3, 1] < px[0, 1]
        x, y, pw, ph = L.board_panel
        assert px[:, 0].min() >= x and px[:, 0].max() <= x + pw and px[:, 1].min() >= y and px[:, 1].max() <= y + ph
        # the caption strip is above the pictures, not on them
        assert L.caption[1] + L.caption[3] <= y and L.caption[1] + L.caption[3] <= L.robot[1]


def test_robot_view_sees_the_board_and_mostly_the_pen_tip():
    """From the robot view's camera matrices: the board is in the picture, and the arm hides the pen tip
    at few of the board's points (depth test against a real render)."""
    from robot_app.robot.kinematics import PandaKinematics
    from robot_app.sim.camera import visible
    from robot_app.sim.executor import check_point
    from robot_app.sim.review import board_corners_m, review_camera
    from robot_app.sim.scene import default_board

    board = default_board()
    config = review_camera(board, 240, 180)
    kin = PandaKinematics()
    seen = []
    with Scene() as scene:
        cam = Camera(scene.client, config)
        corners = board.board_to_world(np.column_stack([board_corners_m(board.size_m), np.zeros(4)]))
        px, depth = cam.project(corners)
        assert np.all((px >= 0) & (px <= [240, 180])) and np.all(depth > 0)
        assert px[:, 1].max() - px[:, 1].min() > 0.3 * 180
        for u in (-0.2, 0.0, 0.2):
            for v in (-0.15, 0.0, 0.15):
                q = check_point(kin, board, np.array([u, v]), "test point")
                scene.set_joint_state(q)
                _, zbuf = cam.render()
                tip_px, tip_d = cam.project(scene.tip_pose()[:3, 3])
                seen.append(bool(visible(tip_px, tip_d, zbuf, PEN_SELF_OCCLUSION_M)[0]))
    assert np.mean(seen) >= 0.75, seen


def _frame_job(pen_board, push_dir, ink_board, size=(640, 360)):
    """A one-frame VideoJob: start 0's ink ends where start 1's pen sits."""
    from robot_app.sim.review import VideoJob, board_background, review_camera, video_layout
    from robot_app.sim.scene import SceneConfig, default_board

    board = default_board()
    L = video_layout(*size, board.size_m)
    P = len(ink_board)
    return VideoJob(scene_config=SceneConfig(), layout=L, robot_camera=review_camera(board, L.robot[2], L.robot[3]),
                    board_size_m=board.size_m, q_rad=np.array([[0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8]]),
                    tick=np.array([P]), start=np.array([1]), captions=["test"], pen_board_m=np.array([pen_board]),
                    push_dir=np.array([push_dir]),
                    ink_world_m=board.board_to_world(np.column_stack([ink_board, np.zeros(P)])), ink_board_m=ink_board,
                    ink_tick=np.arange(P), ink_break=np.eye(1, P, dtype=bool)[0], ink_start=np.zeros(P, dtype=int),
                    start_rgb=[(31, 119, 180), (255, 127, 14)], start_names=["1 a", "2 b"],
                    background_rgb=board_background(None, board.size_m, [], np.zeros(2), L.board[2:]))


def test_pen_tip_is_drawn_over_ink_and_push_arrow_in_the_board_view():
    from robot_app.sim.review import PEN_PX, FrameRenderer, board_to_frame_px

    pen = np.array([0.05, 0.02])
    ink = np.column_stack([np.linspace(-0.1, 0.05, 200), np.full(200, 0.02)])  # start 0's ink runs under the pen
    job = _frame_job(pen, (1.0, 0.0), ink)
    img = FrameRenderer(job).frame(0).astype(int)
    c = np.round(board_to_frame_px([pen], job.layout, job.board_size_m)[0]).astype(int)
    centre = img[c[1] - 1:c[1] + 2, c[0] - 1:c[0] + 2].reshape(-1, 3)
    assert np.all(np.abs(centre - job.start_rgb[1]) <= 8)  # the pen, in its start's colour, on top
    r = max(3, int(round(PEN_PX * job.layout.unit)))  # the black ring around it
    assert img[c[1], c[0] + r - 1:c[0] + r + 2].max(axis=1).min() < 60
    left = img[c[1], c[0] - int(40 * job.layout.unit)]  # the push arrow's shaft, left of the pen (push to +u)
    assert left.max() < 80
    ink_px = np.round(board_to_frame_px([[-0.05, 0.02]], job.layout, job.board_size_m)[0]).astype(int)
    assert np.all(np.abs(img[ink_px[1], ink_px[0]] - job.start_rgb[0]) <= 40)  # start 0's ink in its colour


# ----- the render workers' lifetime -------------------------------------------------------------
def test_kill9_of_execute_during_rendering_takes_the_render_workers(tmp_path):
    """A kill -9 of `execute` while its video renders leaves no render worker running (they once lived on
    under PID 1, ~270 MB each)."""
    import signal

    from procs import Watch, cli, descendants, wait_gone
    from sim_fixtures import write_default_calibration
    from test_execute_errors import _model_file

    cal = write_default_calibration(tmp_path / "board.json")
    model = _model_file(tmp_path / "m.pt")
    runs = tmp_path / "runs"
    watch = Watch(cli(tmp_path, "execute", model, "--allow-uncertified", "--start", "0.03,0.02", "--time-limit", "2",
                      "--calibration", cal, "--runs-dir", runs, "--name", "r", "--workers", "2", "--progress"))
    try:
        watch.wait_for(lambda w: any(runs.rglob(".video.mp4.*.mp4")) and w.progress() >= 1, 300,
                       "video frames being encoded")
        workers = descendants(watch.proc.pid)
        assert len(workers) >= 2  # the render processes (and multiprocessing's resource tracker)
        watch.proc.send_signal(signal.SIGKILL)
        watch.proc.wait(timeout=30)
        assert wait_gone(workers, timeout_s=20) == set(), "render workers outlived the killed execute"
    finally:
        watch.proc.kill()
        watch.proc.wait()


def test_reach_check_takes_a_tip_residual_the_controller_closes_and_reports_the_real_one():
    """A 0.011 mm IK residual (a corner grid start once refused against 0.010 mm) is reachable; a refusal
    prints the residual in mm as it is, next to the tolerance."""
    from robot_app.robot.ik import IKResult
    from robot_app.sim.executor import REACH_TIP_TOL_M, _reach_error, reachable

    q = np.zeros(7)
    assert reachable(IKResult(q, 1.1e-5, 1e-7, 0.5))
    far = IKResult(q, 4.37e-4, 1e-7, 0.5)
    assert not reachable(far)
    text = str(_reach_error("start", np.array([0.2, 0.15]), far))
    assert "IK tip error 0.437 mm" in text and f"need <= {REACH_TIP_TOL_M * 1e3:g} mm" in text
    assert not reachable(IKResult(q, 1e-6, 1e-7, 0.05))  # joint margin still required


def test_video_size_option_takes_even_sizes_in_range():
    import argparse

    from robot_app.cli import _push, _video_size

    assert _video_size("640x360") == (640, 360) and _video_size("1920X1080") == (1920, 1080)
    for bad in ("641x360", "100x100", "1280", "axb", "8000x4000"):
        with pytest.raises(argparse.ArgumentTypeError):
            _video_size(bad)
    assert _push("1,0.02,0,3") == (1.0, 0.02, 0.0, 2)  # --push ...,I counts starts from 1
    with pytest.raises(argparse.ArgumentTypeError):
        _push("1,0.02,0,0")
