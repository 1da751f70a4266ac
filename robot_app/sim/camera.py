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


def visible(px, depth_m, depth_buffer_m, tol_m: float) -> np.ndarray:
    """Which projected points (N,) are in the image and not behind the depth buffer (H, W).

    A point counts as visible if its view depth is at most the buffer's depth at its pixel
    plus `tol_m` (points on a rendered surface, like ink on the board, have equal depths).
    """
    H, W = depth_buffer_m.shape
    px = np.asarray(px, dtype=float)
    ix, iy = np.floor(px[:, 0]).astype(int), np.floor(px[:, 1]).astype(int)
    inside = (ix >= 0) & (ix < W) & (iy >= 0) & (iy < H) & (np.asarray(depth_m) > 0)
    out = np.zeros(len(px), dtype=bool)
    out[inside] = depth_m[inside] <= depth_buffer_m[iy[inside], ix[inside]] + tol_m
    return out


class RobotLayerCamera:
    """Renders only the robot each frame over a background rendered once: ~3x faster frames.

    The static bodies (floor, board, stand) are rendered once with the robot moved out of
    view, then removed from the client; each frame renders the robot alone and composites it
    over the background by depth, as a z-buffer does, so the result equals a full render
    (checked in the tests). The scene must not be used for physics afterwards.

    Parameters
    ----------
    scene : Scene
        A scene owned by the renderer (its static bodies are removed).
    config : CameraConfig, optional
    """

    def __init__(self, scene, config: CameraConfig = None):
        self.scene = scene
        self.camera = Camera(scene.client, config)
        c = scene.client
        static = [c.getBodyUniqueId(i) for i in range(c.getNumBodies()) if c.getBodyUniqueId(i) != scene.robot]
        pose = c.getBasePositionAndOrientation(scene.robot)
        c.resetBasePositionAndOrientation(scene.robot, [0.0, 0.0, -1e3], [0.0, 0.0, 0.0, 1.0])
        self.background_rgb, self.background_depth_m = self.camera.render()
        c.resetBasePositionAndOrientation(scene.robot, *pose)
        for body in static:
            c.removeBody(body)

    def render(self, q_rad):
        """The full scene with the arm at `q_rad` (7,): ``rgb (H, W, 3) uint8, depth_m (H, W)``."""
        self.scene.set_joint_state(q_rad)
        rgb, depth = self.camera.render()
        robot = depth < self.background_depth_m
        out_rgb, out_depth = self.background_rgb.copy(), self.background_depth_m.copy()
        out_rgb[robot] = rgb[robot]
        out_depth[robot] = depth[robot]
        return out_rgb, out_depth
