"""The offscreen camera's projection agrees with its own depth buffer."""

import numpy as np
from numpy.testing import assert_allclose

from robot_app.sim.camera import Camera, CameraConfig
from robot_app.sim.scene import Scene


def test_projected_board_points_match_the_rendered_depth():
    with Scene() as scene:
        board = scene.config.board
        # look at the board's upper half from above the robot, so the arm does not hide it
        eye = board.origin_world + 0.9 * board.normal_world + np.array([0.0, 0.0, 0.5])
        cam = Camera(scene.client, CameraConfig(width=320, height=240, eye_m=tuple(eye),
                                                target_m=tuple(board.board_to_world([0.0, 0.12]))))
        rgb, depth = cam.render()
        assert rgb.shape == (240, 320, 3) and rgb.dtype == np.uint8
        points = board.board_to_world([[u, 0.15] for u in (-0.2, -0.1, 0.0, 0.1, 0.2)])
        px, d = cam.project(points)
        assert np.all((px >= 0) & (px < [320, 240]))
        measured = depth[px[:, 1].astype(int), px[:, 0].astype(int)]
        assert_allclose(measured, d, atol=5e-3)
        # the board is the light-grey surface where it was projected
        assert np.all(rgb[px[:, 1].astype(int), px[:, 0].astype(int)].min(axis=1) > 200)
