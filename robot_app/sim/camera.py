"""Offscreen camera of the cell: TinyRenderer frames, metric depth, and projection of points.

`Camera.project` maps world points to pixels and depths with the same matrices the renderer
uses, so an overlay (e.g. the pen's ink) can be drawn and depth-tested against `render`'s
depth buffer.
"""

from dataclasses import dataclass

import numpy as np

from robot_app.sim.quiet import quiet_c_output

with quiet_c_output():
    import pybullet as p


@dataclass(frozen=True)
class CameraConfig:
    """A pinhole camera looking at the board."""

    width: int = 640  # image width, px
    height: int = 480  # image height, px
    fov_deg: float = 55.0  # vertical field of view, degrees
    near_m: float = 0.05  # near clipping plane, m
    far_m: float = 5.0  # far clipping plane, m
    eye_m: tuple = (-0.45, -0.55, 1.25)  # camera position, base frame, m (behind the robot, to its right)
    target_m: tuple = (0.6, 0.0, 0.72)  # point looked at (the default board centre), m
    up: tuple = (0.0, 0.0, 1.0)  # image up direction

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0 or not 0 < self.near_m < self.far_m:
            raise ValueError(f"bad camera size {self.width}x{self.height} or clip planes {self.near_m}, {self.far_m}")


class Camera:
    """Renders a scene's PyBullet client offscreen.

    Attributes
    ----------
    view, projection : tuple of 16 floats
        Column-major OpenGL matrices as PyBullet takes them.
    """

    def __init__(self, client, config: CameraConfig = None):
        self.client = client
        self.config = c = config or CameraConfig()
        self.view = p.computeViewMatrix(list(c.eye_m), list(c.target_m), list(c.up))
        self.projection = p.computeProjectionMatrixFOV(c.fov_deg, c.width / c.height, c.near_m, c.far_m)
        V = np.asarray(self.view, dtype=float).reshape(4, 4).T
        P = np.asarray(self.projection, dtype=float).reshape(4, 4).T
        self._PV = P @ V
        self._V = V

    def render(self):
        """One frame: ``rgb (H, W, 3) uint8`` and metric ``depth_m (H, W)`` along the view axis."""
        c = self.config
        _, _, rgba, zbuf, _ = self.client.getCameraImage(c.width, c.height, self.view, self.projection,
                                                          renderer=p.ER_TINY_RENDERER)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(c.height, c.width, 4)[..., :3]
        return rgb, self.linear_depth(np.asarray(zbuf, dtype=float).reshape(c.height, c.width))

    def linear_depth(self, zbuf) -> np.ndarray:
        """Depth buffer values in [0, 1] -> distance along the view axis, m."""
        n, f = self.config.near_m, self.config.far_m
        return f * n / (f - (f - n) * np.asarray(zbuf, dtype=float))

    def project(self, p_world):
        """World points (N, 3) -> pixel coordinates (N, 2) (x right, y down) and view depths (N,) m."""
        P = np.asarray(p_world, dtype=float).reshape(-1, 3)
        h = np.column_stack([P, np.ones(len(P))])
        clip = h @ self._PV.T
        ndc = clip[:, :3] / clip[:, 3:4]
        px = np.column_stack([(ndc[:, 0] + 1) / 2 * self.config.width, (1 - ndc[:, 1]) / 2 * self.config.height])
        depth = -(h @ self._V.T)[:, 2]
        return px, depth
