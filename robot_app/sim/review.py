"""The review video of a run, rendered after the control loop from its log, in parallel processes.

Each frame: the cell rendered offscreen (`RobotLayerCamera`), the demonstrations faintly and
the ink the pen left (tip positions while touching the board) projected with the camera
matrices and depth-tested against the frame's depth buffer so the arm hides them, a caption
(model, start, time, distance to goal, phase) and an inset of the field in board coordinates
with the pen's path and current position. Frames are rendered by worker processes (each with
its own PyBullet client) and encoded in order by the parent (H.264, `robot_app.io.video`).
"""

import multiprocessing as mp
import os
import time
from collections import deque
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from itertools import islice

import numpy as np

from robot_app.progress import progress_bar
from robot_app.signals import leave_interrupts_to_parent

INK_RGB = (170, 20, 30)  # ink on the board (dark red)
DEMO_RGB = (30, 110, 220)  # the demonstrations, drawn faintly
DEMO_ALPHA = 0.35
PEN_RGB = (255, 140, 0)  # current pen position in the inset
INK_CONTACT_M = 5e-4  # the pen leaves ink while its tip is this close to the plane, m
INK_SPACING_M = 3e-4  # ink polyline vertices at least this far apart, m
DEMO_SPACING_M = 1e-3  # demonstration polyline vertices at least this far apart, m
INK_DEPTH_TOL_M = 3e-3  # depth test tolerance of points on the board surface, m
INSET_ORIGIN_PX = (10, 10)  # top-left corner of the field inset (x, y)
INSET_WIDTH_PX = 200
CAPTION_HEIGHT_PX = 44
CHUNK_FRAMES = 6  # frames per worker task
STOP_GRACE_S = 30.0  # an abandoned render lets its workers finish their chunks this long before killing them
SUBPIXEL_SHIFT = 4  # cv2 fixed-point bits for anti-aliased polylines
CAMERA_OFFSET_M = (-0.9, -0.5, 0.85)  # review camera: from the board centre, world frame (above the robot's right)
CAMERA_FOV_DEG = 50.0


@dataclass
class VideoJob:
    """Everything a worker needs to render frames (pickled once per worker).

    Attributes
    ----------
    scene_config : SceneConfig
        The simulated cell (true board) to render.
    camera : CameraConfig
    q_rad : ndarray (F, 7)
        Arm posture per frame.
    tick : ndarray (F,)
        Log tick shown by each frame (ink up to it is drawn).
    captions : list of tuple of str
        Caption lines per frame.
    ink_world_m, ink_tick, ink_break : ndarray (P, 3), (P,), (P,)
        Ink vertices, the tick each was laid down, and True where a new stroke starts.
    ink_board_m : ndarray (P, 2)
        The same vertices in board coordinates (for the inset).
    pen_board_m : ndarray (F, 2)
        Pen tip per frame, board coordinates.
    demos_world_m : list of ndarray (K, 3)
        Demonstrations on the board, world frame.
    inset_rgb : ndarray (h, w, 3) or None
        Field plot over the board; `inset_extent` = (u_min, u_max, v_min, v_max) it spans.
    """

    scene_config: object
    camera: object
    q_rad: np.ndarray
    tick: np.ndarray
    captions: list
    ink_world_m: np.ndarray
    ink_tick: np.ndarray
    ink_break: np.ndarray
    ink_board_m: np.ndarray
    pen_board_m: np.ndarray
    demos_world_m: list
    inset_rgb: np.ndarray = None
    inset_extent: tuple = None


# ----- what to draw (pure numpy) ------------------------------------------------------------
def ink_strokes(tip_world_m, p_board_m, touching):
    """Ink vertices from the per-tick tip where `touching` (K,) is true, at least `INK_SPACING_M` apart.

    Returns ``(ink_world (P, 3), ink_board (P, 2), tick (P,), stroke_start (P,) bool)``; a
    stroke starts wherever the pen touches down again.
    """
    keep, brk, last, prev = [], [], None, -2
    for k in np.flatnonzero(touching):
        new_stroke = k != prev + 1
        if new_stroke or np.linalg.norm(p_board_m[k] - last) >= INK_SPACING_M:
            keep.append(k)
            brk.append(new_stroke)
            last = p_board_m[k]
        prev = k
    keep = np.array(keep, dtype=int)
    return tip_world_m[keep], p_board_m[keep], keep, np.array(brk, dtype=bool)


def decimate(polyline, spacing: float) -> np.ndarray:
    """Vertices of a polyline (K, d) at least `spacing` apart along it (first and last kept)."""
    P = np.asarray(polyline, dtype=float)
    keep, last = [0], P[0]
    for k in range(1, len(P) - 1):
        if np.linalg.norm(P[k] - last) >= spacing:
            keep.append(k)
            last = P[k]
    keep.append(len(P) - 1)
    return P[keep]


def drawable_segments(visible, stroke_start) -> list:
    """Index runs ``[a, b]`` (inclusive) of consecutive visible vertices within one stroke."""
    ok = visible[1:] & visible[:-1] & ~stroke_start[1:]  # segment i -> i+1 is drawable
    if not ok.any():
        return []
    edges = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(a, b) for a, b in zip(starts, ends)]


def board_to_inset_px(p_board_m, extent, size_px) -> np.ndarray:
    """Board points (N, 2) -> inset pixels (N, 2) (x right, y down) for a plot spanning `extent`."""
    u0, u1, v0, v1 = extent
    w, h = size_px
    p = np.asarray(p_board_m, dtype=float)
    return np.column_stack([(p[:, 0] - u0) / (u1 - u0) * w, (v1 - p[:, 1]) / (v1 - v0) * h])


def frame_ticks(t_s, fps: float, t_from: float = None, t_to: float = None) -> np.ndarray:
    """Log tick shown at each frame time ``t_from + f / fps`` up to `t_to` (nearest earlier tick)."""
    t_s = np.asarray(t_s)
    t_from = t_s[0] if t_from is None else t_from
    t_to = t_s[-1] if t_to is None else t_to
    times = t_from + np.arange(int(np.floor((t_to - t_from) * fps + 1e-9)) + 1) / fps
    return np.clip(np.searchsorted(t_s, times + 1e-9, side="right") - 1, 0, len(t_s) - 1)


def review_camera(board, width: int = 640, height: int = 480):
    """The review video's camera: above the robot's right shoulder, looking at the board centre."""
    from robot_app.sim.camera import CameraConfig

    target = board.origin_world
    return CameraConfig(width=width, height=height, fov_deg=CAMERA_FOV_DEG,
                        eye_m=tuple(float(x) for x in target + np.asarray(CAMERA_OFFSET_M)),
                        target_m=tuple(float(x) for x in target))


# ----- inset ---------------------------------------------------------------------------------
def field_inset(field, board_size_m, demos_board, width_px: int = INSET_WIDTH_PX):
    """The field's streamlines over the whole board, demos faintly, the goal: (rgb, extent)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w, h = board_size_m
    extent = (-w / 2, w / 2, -h / 2, h / 2)
    height_px = int(round(width_px * h / w / 2)) * 2
    u, v = np.meshgrid(np.linspace(-w / 2, w / 2, 50), np.linspace(-h / 2, h / 2, 40))
    vel = field.velocity(np.column_stack([u.ravel(), v.ravel()])).reshape(u.shape + (2,))
    speed = np.linalg.norm(vel, axis=-1)
    fig = plt.figure(figsize=(width_px / 100, height_px / 100), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.set_facecolor((0.97, 0.97, 0.95))
    ax.streamplot(u, v, vel[..., 0], vel[..., 1], color=speed, cmap="Greys", density=1.1, linewidth=0.5,
                  arrowsize=0.5)
    for d in demos_board:
        ax.plot(d[:, 0], d[:, 1], color=np.array(DEMO_RGB) / 255, alpha=0.6, lw=0.8)
    g = field.goal_board_m
    ax.plot(g[0], g[1], marker="*", color="k", ms=7)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xticks([])
    ax.set_yticks([])
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return rgb, extent


# ----- the worker ---------------------------------------------------------------------------
class FrameRenderer:
    """Renders the frames of a `VideoJob` (one per worker process)."""

    def __init__(self, job: VideoJob):
        from robot_app.sim.camera import RobotLayerCamera
        from robot_app.sim.scene import Scene

        self.job = job
        self.scene = Scene(job.scene_config)
        self.layers = RobotLayerCamera(self.scene, job.camera)
        cam = self.layers.camera
        self.ink_px, self.ink_depth = cam.project(job.ink_world_m) if len(job.ink_world_m) else (np.zeros((0, 2)), np.zeros(0))
        self.demo_proj = [cam.project(d) for d in job.demos_world_m]
        self.demo_box = None
        if self.demo_proj:  # the demos do not move: blend only inside their projected bounding box (+ margin)
            allpx = np.vstack([px for px, _ in self.demo_proj])
            lo = np.clip(np.floor(allpx.min(axis=0)) - 3, 0, [job.camera.width, job.camera.height]).astype(int)
            hi = np.clip(np.ceil(allpx.max(axis=0)) + 4, 0, [job.camera.width, job.camera.height]).astype(int)
            self.demo_box = (lo[0], lo[1], hi[0], hi[1]) if np.all(hi > lo) else None
        if job.inset_rgb is not None:
            h, w = job.inset_rgb.shape[:2]
            self.inset_ink = board_to_inset_px(job.ink_board_m, job.inset_extent, (w, h))
            self.inset_pen = board_to_inset_px(job.pen_board_m, job.inset_extent, (w, h))

    def _polyline(self, img, px, runs, colour, thickness):
        import cv2

        scale = 1 << SUBPIXEL_SHIFT
        pts = [np.round(px[a:b + 1] * scale).astype(np.int32) for a, b in runs]
        if pts:
            cv2.polylines(img, pts, False, colour, thickness, cv2.LINE_AA, SUBPIXEL_SHIFT)

    def _draw_demos(self, img, depth):
        """Blend the depth-tested demonstrations into `img` (only inside their fixed bounding box)."""
        import cv2

        from robot_app.sim.camera import visible

        if self.demo_box is None:
            return
        x0, y0, x1, y1 = self.demo_box
        roi = img[y0:y1, x0:x1]
        layer = roi.copy()
        for px, d in self.demo_proj:
            vis = visible(px, d, depth, INK_DEPTH_TOL_M)
            self._polyline(layer, px - [x0, y0], drawable_segments(vis, np.zeros(len(px), dtype=bool)), DEMO_RGB, 2)
        roi[:] = cv2.addWeighted(layer, DEMO_ALPHA, roi, 1 - DEMO_ALPHA, 0)

    def _draw_ink(self, img, depth, n):
        """The first `n` ink points, depth-tested."""
        from robot_app.sim.camera import visible

        if n < 2:
            return
        vis = visible(self.ink_px[:n], self.ink_depth[:n], depth, INK_DEPTH_TOL_M)
        self._polyline(img, self.ink_px[:n], drawable_segments(vis, self.job.ink_break[:n]), INK_RGB, 2)

    def _draw_inset(self, img, f, n):
        """The field inset with the first `n` ink points and the pen at frame `f`."""
        import cv2

        inset = self.job.inset_rgb.copy()
        if n >= 2:
            runs = drawable_segments(np.ones(n, dtype=bool), self.job.ink_break[:n])
            self._polyline(inset, self.inset_ink[:n], runs, INK_RGB, 1)
        c = np.round(self.inset_pen[f]).astype(int)
        cv2.circle(inset, (int(c[0]), int(c[1])), 4, PEN_RGB, -1, cv2.LINE_AA)
        cv2.circle(inset, (int(c[0]), int(c[1])), 4, (0, 0, 0), 1, cv2.LINE_AA)
        x0, y0 = INSET_ORIGIN_PX
        h, w = inset.shape[:2]
        img[y0:y0 + h, x0:x0 + w] = inset
        cv2.rectangle(img, (x0 - 1, y0 - 1), (x0 + w, y0 + h), (60, 60, 60), 1)

    def _draw_caption(self, img, lines):
        import cv2

        H, W = img.shape[:2]
        band = img[H - CAPTION_HEIGHT_PX:]
        band[:] = (band * 0.35).astype(np.uint8)
        for i, text in enumerate(lines):
            cv2.putText(img, text, (8, H - CAPTION_HEIGHT_PX + 17 + 19 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.48,
                        (255, 255, 255), 1, cv2.LINE_AA)

    def frame(self, f: int) -> np.ndarray:
        """Frame `f` as RGB (H, W, 3) uint8."""
        job = self.job
        img, depth = self.layers.render(job.q_rad[f])  # a fresh array, drawn on in place
        n_ink = int(np.searchsorted(job.ink_tick, job.tick[f], side="right"))
        self._draw_demos(img, depth)
        self._draw_ink(img, depth, n_ink)
        if job.inset_rgb is not None:
            self._draw_inset(img, f, n_ink)
        self._draw_caption(img, job.captions[f])
        return img


_RENDERER = None


def _init_worker(job):
    global _RENDERER
    _RENDERER = FrameRenderer(job)


def _init_pool_worker(job):
    leave_interrupts_to_parent()
    _init_worker(job)


def _stop_pool(pool, abandon: bool) -> None:
    """Shut the pool down; when abandoning (interrupt, error) cancel the queued chunks and let the running ones end.

    A worker killed while it sends its frames leaves half a message in the result pipe, and the
    executor's reader thread waits for the rest forever (a hung Ctrl-C). So workers are only
    killed if they are still running `STOP_GRACE_S` after the shutdown.
    """
    workers = list((pool._processes or {}).values())  # no public handle on the processes
    pool.shutdown(wait=not abandon, cancel_futures=True)
    if abandon:
        deadline = time.monotonic() + STOP_GRACE_S
        for proc in workers:
            proc.join(max(0.0, deadline - time.monotonic()))
        for proc in workers:
            if proc.is_alive():
                proc.kill()
                proc.join()


def _render_range(bounds):
    a, b = bounds
    return np.stack([_RENDERER.frame(f) for f in range(a, b)])


def _in_order(pool, chunks, window: int):
    """Results of `_render_range` over `chunks`, in order, with at most `window` chunks in flight."""
    pending, todo = deque(), iter(chunks)
    for chunk in islice(todo, window):
        pending.append(pool.submit(_render_range, chunk))
    while pending:
        batch = pending.popleft().result()
        nxt = next(todo, None)
        if nxt is not None:
            pending.append(pool.submit(_render_range, nxt))
        yield batch


def render_videos(job: VideoJob, outputs, fps: int, workers: int = None, progress: bool = True) -> dict:
    """Render the job's frames and encode them into one or more videos.

    Parameters
    ----------
    job : VideoJob
    outputs : list of (path, first_frame, end_frame)
        Frame ranges of the job written to each file, in order and contiguous.
    fps : int
    workers : int, optional
        Render processes (default: the CPU count, at most 4); 0 renders in this process.

    Returns
    -------
    dict
        ``frames``, ``wall_s``, ``video_s`` (total duration) and ``workers`` used.
    """
    from robot_app.io.video import H264Writer

    n_frames = len(job.q_rad)
    workers = min(os.cpu_count() or 1, 4) if workers is None else workers
    chunks = [(a, min(a + CHUNK_FRAMES, n_frames)) for a in range(0, n_frames, CHUNK_FRAMES)]
    H, W = job.camera.height, job.camera.width
    wall = time.perf_counter()
    bar = progress_bar(n_frames, "render video", "frame", disable=not progress)
    pool = writer = None
    finished = False
    try:
        if workers > 0:
            pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_pool_worker,
                                       initargs=(job,))
            batches = _in_order(pool, chunks, window=2 * workers)
        else:
            _init_worker(job)
            batches = map(_render_range, chunks)
        ends, end = iter(outputs), -1
        for f, img in enumerate(img for batch in batches for img in batch):
            if f >= end:
                if writer is not None:
                    writer.close()
                    writer = None
                path, _, end = next(ends)
                writer = H264Writer(path, W, H, fps)
            writer.write(img)
            bar.update()
        writer.close()
        writer = None
        finished = True
    except BrokenProcessPool as e:
        raise RuntimeError(f"a video render process died ({e})") from e
    finally:
        bar.close()
        if writer is not None:
            writer.abort()
        if pool is not None:
            _stop_pool(pool, abandon=not finished)
    return {"frames": n_frames, "wall_s": time.perf_counter() - wall, "video_s": n_frames / fps, "workers": workers}
