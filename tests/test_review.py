"""Review-video pieces: the layered render equals a full render; ink strokes; frame timing."""

import numpy as np
from numpy.testing import assert_array_equal

from robot_app.sim.camera import Camera, CameraConfig, RobotLayerCamera
from robot_app.sim.review import INK_SPACING_M, drawable_segments, frame_ticks, ink_strokes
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
