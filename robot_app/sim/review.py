"""The review video of a run, drawn after the control loop from its log, in parallel processes.

Each frame (default 1280 x 720) has three parts:

- a **caption strip** at the top, outside the pictures: the start's colour, model, start k/N,
  field time, distance to the goal and, during a push, "PUSH" on an amber strip;
- the **board view** on the left, facing the board and drawn from the log with OpenCV: the
  field's streamlines and the demonstrations faintly, the ink the pen left (logged tip
  positions while touching the board) in one colour per start, the measured pen tip on top
  of everything, and an arrow at the pen while a hand pushes it;
- the **robot view** on the right, the arm in 3-D rendered offscreen (`RobotLayerCamera`) from
  beside the board, with the same ink projected and depth-tested, and under it a legend.

Frames are drawn by worker processes (each with its own PyBullet client) and encoded in order
by the parent (H.264, `robot_app.io.video`). The robot view is rendered every
`ROBOT_VIEW_EVERY` frames and held in between (it is the costly part: see docs/review.md).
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
from robot_app.signals import die_with_parent, leave_interrupts_to_parent

INK_CONTACT_M = 5e-4  # the pen leaves ink while its tip is this close to the plane, m
INK_SPACING_M = 3e-4  # ink polyline vertices at least this far apart, m
INK_DEPTH_TOL_M = 3e-3  # robot view: depth test tolerance of points on the board surface, m
DEMO_RGB = (0.45, 0.55, 0.75)  # the demonstrations (as in the report's board overview), drawn faintly
DEMO_ALPHA = 0.45
PANEL_RGB = (40, 44, 54)  # background around the views
CAPTION_RGB = (22, 25, 32)  # caption strip
PUSH_CAPTION_RGB = (150, 90, 0)  # caption strip while a hand pushes the pen
TEXT_RGB = (235, 238, 244)
MUTED_RGB = (160, 168, 184)
CAPTION_FRACTION = 0.05  # caption strip height / frame height
BOARD_PANEL_FRACTION = 0.625  # board view width / frame width (the robot view and legend take the rest)
BOARD_MARGIN_FRACTION = 0.045  # board view: margin around the board (for its axis labels) / frame height
BOARD_LEFT_MARGIN_FRACTION = 0.065  # ... on its left, where the v labels go
INK_PX = 3  # ink line width in the board view, px (at 720 lines)
PEN_PX = 6  # pen tip marker radius in the board view, px (at 720 lines)
PUSH_ARROW_PX = 90  # push arrow length, px (at 720 lines)
ROBOT_VIEW_EVERY = 3  # render the robot view every this many frames (10 fps of a 30 fps video)
LEGEND_LIST_MAX = 12  # up to this many starts the legend lists them; more get a colour strip
CHUNK_FRAMES = 6  # frames per worker task (a multiple of ROBOT_VIEW_EVERY)
STOP_GRACE_S = 30.0  # an abandoned render lets its workers finish their chunks this long before killing them
SUBPIXEL_SHIFT = 4  # cv2 fixed-point bits for anti-aliased polylines
ROBOT_EYE_OFFSET_M = (-0.6, -0.95, 0.3)  # robot view camera: from the board centre, world frame (robot's right)
ROBOT_TARGET_OFFSET_M = (-0.25, 0.0, -0.2)  # ... looking between the board and the arm
ROBOT_FOV_DEG = 50.0


# ----- layout and the board view's drawing transform (pure numpy) ------------------------------
@dataclass(frozen=True)
class Layout:
    """Where each part of a frame lies: rectangles ``(x, y, w, h)`` in frame pixels.

    Attributes
    ----------
    width, height : int
        Frame size, px.
    caption, board_panel, robot, legend : tuple of 4 int
        The caption strip, the board view, the robot view and the legend under it.
    board : tuple of 4 int
        The board itself inside the board view; `px_per_m` (sx, sy) maps board metres onto it.
    """

    width: int
    height: int
    caption: tuple
    board_panel: tuple
    board: tuple
    px_per_m: tuple
    robot: tuple
    legend: tuple

    @property
    def unit(self) -> float:
        """Line widths and text sizes scale with the frame height (1 at 720 lines)."""
        return self.height / 720.0


def _even(x: float) -> int:
    return max(2, int(round(x / 2)) * 2)


def video_layout(width: int, height: int, board_size_m) -> Layout:
    """The frame's layout for a board of `board_size_m` (w, h) m: caption on top, board left, robot right."""
    bw_m, bh_m = board_size_m
    cap_h = max(20, int(round(height * CAPTION_FRACTION)))
    panel_w = _even(width * BOARD_PANEL_FRACTION)
    side_w = width - panel_w
    body_h = height - cap_h
    robot_h = min(body_h, _even(side_w * 3 / 4))
    margin, left = BOARD_MARGIN_FRACTION * height, BOARD_LEFT_MARGIN_FRACTION * height
    scale = min((panel_w - margin - left) / bw_m, (body_h - 2 * margin) / bh_m)
    bw, bh = int(round(scale * bw_m)), int(round(scale * bh_m))
    bx, by = int(left + (panel_w - margin - left - bw) / 2), cap_h + (body_h - bh) // 2
    return Layout(width, height, (0, 0, width, cap_h), (0, cap_h, panel_w, body_h), (bx, by, bw, bh),
                  (bw / bw_m, bh / bh_m), (panel_w, cap_h, side_w, robot_h),
                  (panel_w, cap_h + robot_h, side_w, body_h - robot_h))


def board_to_frame_px(p_board_m, layout: Layout, board_size_m) -> np.ndarray:
    """Board points (N, 2) m -> frame pixels (N, 2) (x right, y down) in the board view: u right, v up."""
    p = np.asarray(p_board_m, dtype=float).reshape(-1, 2)
    bx, by, bw, bh = layout.board
    sx, sy = layout.px_per_m
    w, h = board_size_m
    return np.column_stack([bx + (p[:, 0] + w / 2) * sx, by + (h / 2 - p[:, 1]) * sy])


def board_corners_m(board_size_m) -> np.ndarray:
    """The board's four corners (4, 2), board m."""
    w, h = board_size_m
    return np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])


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


def drawable_segments(visible, stroke_start) -> list:
    """Index runs ``[a, b]`` (inclusive) of consecutive visible vertices within one stroke."""
    ok = visible[1:] & visible[:-1] & ~stroke_start[1:]  # segment i -> i+1 is drawable
    if not ok.any():
        return []
    edges = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(a, b) for a, b in zip(starts, ends)]


def push_directions(p_board_m, pushing) -> np.ndarray:
    """Per tick (K, 2): the unit direction the hand moves the pen in during each push (its net displacement), else 0."""
    out = np.zeros((len(pushing), 2))
    k = np.flatnonzero(pushing)
    for run in np.split(k, np.flatnonzero(np.diff(k) > 1) + 1) if len(k) else ():
        d = p_board_m[run[-1]] - p_board_m[run[0]]
        n = np.linalg.norm(d)
        if n > 0:
            out[run] = d / n
    return out


def review_camera(board, width: int = 480, height: int = 360):
    """The robot view's camera: on the robot's right, a little above the board, looking between arm and board."""
    from robot_app.sim.camera import CameraConfig

    c = board.origin_world
    return CameraConfig(width=width, height=height, fov_deg=ROBOT_FOV_DEG,
                        eye_m=tuple(float(x) for x in c + np.asarray(ROBOT_EYE_OFFSET_M)),
                        target_m=tuple(float(x) for x in c + np.asarray(ROBOT_TARGET_OFFSET_M)))


def board_background(field_velocity, board_size_m, demos_board, goal_board_m, size_px) -> np.ndarray:
    """The board as the board view shows it: streamlines, demos faintly, the goal; rgb (h, w, 3) of `size_px` (w, h).

    The picture spans exactly the board (u right, v up), so `board_to_frame_px` places it.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w, h = board_size_m
    wpx, hpx = size_px
    fig = plt.figure(figsize=(wpx / 100, hpx / 100), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.set_facecolor((0.975, 0.975, 0.96))
    for x in np.arange(-np.floor(w / 2 / 0.1) * 0.1, w / 2 + 1e-9, 0.1):
        ax.axvline(x, color="#e2e2dc", lw=0.8, zorder=0)
    for y in np.arange(-np.floor(h / 2 / 0.1) * 0.1, h / 2 + 1e-9, 0.1):
        ax.axhline(y, color="#e2e2dc", lw=0.8, zorder=0)
    if field_velocity is not None:
        u, v = np.meshgrid(np.linspace(-w / 2, w / 2, 60), np.linspace(-h / 2, h / 2, 48))
        vel = field_velocity(np.column_stack([u.ravel(), v.ravel()])).reshape(u.shape + (2,))
        ax.streamplot(u, v, vel[..., 0], vel[..., 1], color="#b4b4b4", density=1.4, linewidth=0.7, arrowsize=0.8,
                      zorder=1)
    for d in demos_board:
        ax.plot(d[:, 0], d[:, 1], color=DEMO_RGB, alpha=DEMO_ALPHA, lw=4.0, solid_capstyle="round", zorder=2)
    ax.plot(goal_board_m[0], goal_board_m[1], marker="*", color="#111111", ms=18, mec="white", mew=1.2, zorder=3)
    ax.set_xlim(-w / 2, w / 2)
    ax.set_ylim(-h / 2, h / 2)
    ax.set_axis_off()
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return rgb


@dataclass
class VideoJob:
    """Everything a worker needs to draw frames (pickled once per worker).

    Attributes
    ----------
    scene_config : SceneConfig
        The simulated cell (true board) to render.
    layout : Layout
    robot_camera : CameraConfig
        The robot view's camera, of the layout's robot rectangle size.
    board_size_m : tuple (w, h)
    q_rad : ndarray (F, 7)
        Arm posture per frame.
    tick : ndarray (F,)
        Log tick shown by each frame (ink up to it is drawn).
    start : ndarray (F,) int
        Start shown by each frame.
    captions : list of str
        Caption line per frame.
    pen_board_m, push_dir : ndarray (F, 2)
        Measured pen tip per frame, board m, and the unit push direction (0 without a push).
    ink_world_m, ink_board_m, ink_tick, ink_break, ink_start : ndarray (P, 3), (P, 2), (P,), (P,), (P,)
        Ink vertices, the tick each was laid down, True where a new stroke starts, its start.
    start_rgb : list of (r, g, b)
        Ink colour per start, 0..255 (the report's board overview colours).
    start_names : list of str
        Legend entry per start ("1 demo 0", ...).
    background_rgb : ndarray (h, w, 3)
        `board_background` at the layout's board size.
    """

    scene_config: object
    layout: Layout
    robot_camera: object
    board_size_m: tuple
    q_rad: np.ndarray
    tick: np.ndarray
    start: np.ndarray
    captions: list
    pen_board_m: np.ndarray
    push_dir: np.ndarray
    ink_world_m: np.ndarray
    ink_board_m: np.ndarray
    ink_tick: np.ndarray
    ink_break: np.ndarray
    ink_start: np.ndarray
    start_rgb: list
    start_names: list
    background_rgb: np.ndarray


# ----- the worker ---------------------------------------------------------------------------
def _text(img, text, org, scale, colour=TEXT_RGB, thickness=1):
    import cv2

    cv2.putText(img, text, (int(org[0]), int(org[1])), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thickness, cv2.LINE_AA)


def _polylines(img, px, runs, colour, thickness):
    import cv2

    scale = 1 << SUBPIXEL_SHIFT
    pts = [np.round(px[a:b + 1] * scale).astype(np.int32) for a, b in runs]
    if pts:
        cv2.polylines(img, pts, False, colour, thickness, cv2.LINE_AA, SUBPIXEL_SHIFT)


def draw_pen(img, c_px, rgb, unit: float) -> None:
    """The measured pen tip: a disc in its start's colour inside black and white rings (visible on any ink)."""
    import cv2

    c = (int(round(c_px[0])), int(round(c_px[1])))
    r = max(3, int(round(PEN_PX * unit)))
    cv2.circle(img, c, r + 3, (255, 255, 255), -1, cv2.LINE_AA)
    cv2.circle(img, c, r + 1, (0, 0, 0), -1, cv2.LINE_AA)
    cv2.circle(img, c, r - 1, tuple(int(x) for x in rgb), -1, cv2.LINE_AA)


def draw_push_arrow(img, c_px, d_board, unit: float) -> None:
    """An arrow ending at the pen, pointing the way the hand pushes it (`d_board` (2,) unit vector, v up)."""
    import cv2

    d = np.array([d_board[0], -d_board[1]])
    tail = np.asarray(c_px) - d * PUSH_ARROW_PX * unit
    head = np.asarray(c_px) - d * (PEN_PX + 6) * unit
    t, h = tuple(int(x) for x in np.round(tail)), tuple(int(x) for x in np.round(head))
    th = max(2, int(round(4 * unit)))
    cv2.arrowedLine(img, t, h, (255, 255, 255), th + 4, cv2.LINE_AA, tipLength=0.3)
    cv2.arrowedLine(img, t, h, (20, 20, 20), th, cv2.LINE_AA, tipLength=0.3)
    _text(img, "push", (tail[0] - 22 * unit, tail[1] - 8 * unit), 0.55 * unit, (20, 20, 20), max(1, int(round(unit))))


class FrameRenderer:
    """Draws the frames of a `VideoJob` (one per worker process); ``timings`` sums seconds per part."""

    def __init__(self, job: VideoJob):
        from robot_app.sim.camera import RobotLayerCamera
        from robot_app.sim.scene import Scene

        self.job = job
        L = job.layout
        self.scene = Scene(job.scene_config)
        self.layers = RobotLayerCamera(self.scene, job.robot_camera)
        cam = self.layers.camera
        self.ink_robot_px, self.ink_robot_depth = cam.project(job.ink_world_m) if len(job.ink_world_m) else \
            (np.zeros((0, 2)), np.zeros(0))
        self.ink_board_px = board_to_frame_px(job.ink_board_m, L, job.board_size_m)
        self.pen_px = board_to_frame_px(job.pen_board_m, L, job.board_size_m)
        self.ink_cut = job.ink_break | np.concatenate([[True], np.diff(job.ink_start) != 0])
        self.legend_rows = []  # legend rectangle (x0, y0, x1, y1) of each start, framed while it plays
        self.static = self._static_frame()
        x, y, w, h = L.board_panel
        self._panel = (slice(y, y + h), slice(x, x + w))
        self._canvas, self._canvas_n = None, 0  # board view with the ink of its first _canvas_n vertices
        self._robot_key, self._robot_rgb = None, None
        self.timings = {"robot_view_s": 0.0, "robot_views": 0, "board_view_s": 0.0, "compose_s": 0.0, "frames": 0}

    # ----- static parts --------------------------------------------------------------------
    def _static_frame(self) -> np.ndarray:
        """Panels, the board background, its axis labels, view titles and the legend: drawn once."""
        import cv2

        job, L = self.job, self.job.layout
        u = L.unit
        img = np.empty((L.height, L.width, 3), np.uint8)
        img[:] = PANEL_RGB
        bx, by, bw, bh = L.board
        img[by:by + bh, bx:bx + bw] = cv2.resize(job.background_rgb, (bw, bh)) \
            if job.background_rgb.shape[:2] != (bh, bw) else job.background_rgb
        cv2.rectangle(img, (bx - 1, by - 1), (bx + bw, by + bh), (90, 96, 110), 1)
        w, h = job.board_size_m
        for x in np.arange(-np.floor(w / 2 / 0.1) * 0.1, w / 2 + 1e-9, 0.1):
            px = board_to_frame_px([[x, -h / 2]], L, job.board_size_m)[0]
            _text(img, f"{x:+.1f}", (px[0] - 14 * u, px[1] + 17 * u), 0.42 * u, MUTED_RGB)
        for y in np.arange(-np.floor(h / 2 / 0.1) * 0.1, h / 2 + 1e-9, 0.1):
            px = board_to_frame_px([[-w / 2, y]], L, job.board_size_m)[0]
            _text(img, f"{y:+.1f}", (px[0] - 38 * u, px[1] + 5 * u), 0.42 * u, MUTED_RGB)
        px0 = board_to_frame_px([[w / 2, -h / 2]], L, job.board_size_m)[0]
        _text(img, "u (m)", (px0[0] - 40 * u, px0[1] + 30 * u), 0.42 * u, MUTED_RGB)
        px1 = board_to_frame_px([[-w / 2, h / 2]], L, job.board_size_m)[0]
        _text(img, "v (m)", (px1[0] - 40 * u, px1[1] - 8 * u), 0.42 * u, MUTED_RGB)
        cx, cy = L.board_panel[:2]
        _text(img, "board view: facing the board, drawn from the log", (cx + 10 * u, cy + 18 * u), 0.45 * u, MUTED_RGB)
        self._draw_legend_static(img)
        return img

    def _draw_legend_static(self, img) -> None:
        import cv2

        job, L = self.job, self.job.layout
        u = L.unit
        x0, y0, w, h = L.legend
        x, y = x0 + 14 * u, y0 + 24 * u
        line = 22 * u
        fs = 0.46 * u
        items = [("pen", "pen tip (measured)"), ("push", "push: the hand moves the pen"), ("goal", "goal (attractor)"),
                 ("demo", "demonstrations"), ("stream", "the field's streamlines")]
        for kind, label in items:
            cy = int(y - 5 * u)
            if kind == "pen":
                draw_pen(img, (x + 12 * u, cy), (200, 200, 200), u * 0.8)
            elif kind == "push":
                cv2.arrowedLine(img, (int(x), cy), (int(x + 26 * u), cy), (235, 235, 235), max(2, int(3 * u)),
                                cv2.LINE_AA, tipLength=0.4)
            elif kind == "goal":
                _text(img, "*", (x + 4 * u, y + 6 * u), 0.9 * u, (235, 235, 235), 2)
            elif kind == "demo":
                cv2.line(img, (int(x), cy), (int(x + 26 * u), cy), tuple(int(255 * c) for c in DEMO_RGB),
                         max(2, int(4 * u)), cv2.LINE_AA)
            else:
                cv2.line(img, (int(x), cy), (int(x + 26 * u), cy), (180, 180, 180), 1, cv2.LINE_AA)
            _text(img, label, (x + 36 * u, y), fs, TEXT_RGB)
            y += line
        y += 6 * u
        n = len(job.start_rgb)
        _text(img, f"ink: one colour per start ({n})", (x, y), fs, TEXT_RGB)
        y += line
        if n <= LEGEND_LIST_MAX:
            col_w = (w - 28 * u) / 2
            rows_per_col = (n + 1) // 2
            for i, (rgb, name) in enumerate(zip(job.start_rgb, job.start_names)):
                cx = x + (i // rows_per_col) * col_w
                cy = y + (i % rows_per_col) * line
                cv2.rectangle(img, (int(cx), int(cy - 11 * u)), (int(cx + 14 * u), int(cy + 1 * u)),
                              tuple(int(c) for c in rgb), -1)
                _text(img, name[:22], (cx + 20 * u, cy), 0.42 * u, TEXT_RGB)
                self.legend_rows.append((int(cx - 4 * u), int(cy - 15 * u), int(cx + col_w - 6 * u), int(cy + 6 * u)))
        else:
            cell = (w - 28 * u) / n
            for i, rgb in enumerate(job.start_rgb):
                a = int(x + i * cell)
                cv2.rectangle(img, (a, int(y - 12 * u)), (max(a, int(x + (i + 1) * cell) - 1), int(y + 4 * u)),
                              tuple(int(c) for c in rgb), -1)
                self.legend_rows.append((a - 1, int(y - 15 * u), int(x + (i + 1) * cell), int(y + 7 * u)))
            _text(img, f"start 1 .. {n}, left to right", (x, y + 24 * u), 0.42 * u, MUTED_RGB)

    # ----- per frame -----------------------------------------------------------------------
    def _board_canvas(self, n: int) -> np.ndarray:
        """The board view with the ink of the first `n` vertices (kept and extended frame to frame)."""
        job = self.job
        if self._canvas is None or n < self._canvas_n:
            self._canvas, self._canvas_n = self.static[self._panel].copy(), 0
        a = max(self._canvas_n - 1, 0)
        if n - a >= 2:
            ox, oy = job.layout.board_panel[:2]
            px = self.ink_board_px[a:n] - [ox, oy]
            cut = self.ink_cut[a:n].copy()
            cut[0] = True
            thick = max(1, int(round(INK_PX * job.layout.unit)))
            starts = job.ink_start[a:n]
            for s in np.unique(starts):
                runs = drawable_segments(starts == s, cut)
                _polylines(self._canvas, px, runs, tuple(int(c) for c in job.start_rgb[s]), thick)
        self._canvas_n = max(self._canvas_n, n)
        return self._canvas

    def _robot_view(self, f: int) -> np.ndarray:
        """The robot view at the first frame of `f`'s group of `ROBOT_VIEW_EVERY` frames (rendered once per group)."""
        key = f // ROBOT_VIEW_EVERY
        if key != self._robot_key:
            from robot_app.sim.camera import visible

            t0 = time.process_time()
            g = min(key * ROBOT_VIEW_EVERY, len(self.job.q_rad) - 1)
            rgb, depth = self.layers.render(self.job.q_rad[g])
            n = int(np.searchsorted(self.job.ink_tick, self.job.tick[g], side="right"))
            if n >= 2:
                vis = visible(self.ink_robot_px[:n], self.ink_robot_depth[:n], depth, INK_DEPTH_TOL_M)
                starts = self.job.ink_start[:n]
                for s in np.unique(starts):
                    runs = drawable_segments(vis & (starts == s), self.ink_cut[:n])
                    _polylines(rgb, self.ink_robot_px[:n], runs, tuple(int(c) for c in self.job.start_rgb[s]), 2)
            self._robot_key, self._robot_rgb = key, rgb
            self.timings["robot_view_s"] += time.process_time() - t0
            self.timings["robot_views"] += 1
        return self._robot_rgb

    def frame(self, f: int) -> np.ndarray:
        """Frame `f` as RGB (H, W, 3) uint8."""
        import cv2

        job, L = self.job, self.job.layout
        u = L.unit
        robot = self._robot_view(f)
        t0 = time.process_time()
        n_ink = int(np.searchsorted(job.ink_tick, job.tick[f], side="right"))
        canvas = self._board_canvas(n_ink)
        t1 = time.process_time()
        img = self.static.copy()
        img[self._panel] = canvas
        s = int(job.start[f])
        if np.any(job.push_dir[f]):
            draw_push_arrow(img, self.pen_px[f], job.push_dir[f], u)
        draw_pen(img, self.pen_px[f], job.start_rgb[s], u)
        x, y, w, h = L.robot
        img[y:y + h, x:x + w] = robot
        _text(img, "robot view", (x + 8 * u, y + 18 * u), 0.45 * u, (60, 60, 60))
        if s < len(self.legend_rows):
            a, b, c, d = self.legend_rows[s]
            cv2.rectangle(img, (a, b), (c, d), (255, 255, 255), max(1, int(round(2 * u))))
        x, y, w, h = L.caption
        img[y:y + h, x:x + w] = PUSH_CAPTION_RGB if np.any(job.push_dir[f]) else CAPTION_RGB
        sw = h - int(12 * u)
        cv2.rectangle(img, (int(8 * u), y + (h - sw) // 2), (int(8 * u) + sw, y + (h + sw) // 2),
                      tuple(int(c) for c in job.start_rgb[s]), -1)
        _text(img, job.captions[f], (int(8 * u) + sw + 12 * u, y + h / 2 + 7 * u), 0.62 * u, TEXT_RGB,
              max(1, int(round(1.4 * u))))
        t2 = time.process_time()
        self.timings["board_view_s"] += t1 - t0
        self.timings["compose_s"] += t2 - t1
        self.timings["frames"] += 1
        return img


_RENDERER = None


def _init_worker(job):
    global _RENDERER
    _RENDERER = FrameRenderer(job)


def _init_pool_worker(job, parent_pid):
    die_with_parent(parent_pid)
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
    """Frames ``a..b-1`` as yuv420p (what the encoder takes, half the bytes of RGB) and the worker's timings so far
    (reset after each chunk; the conversion counts as composing)."""
    from robot_app.io.video import rgb_to_yuv420p

    a, b = bounds
    frames = []
    for f in range(a, b):
        img = _RENDERER.frame(f)
        t0 = time.process_time()
        frames.append(rgb_to_yuv420p(img))
        _RENDERER.timings["compose_s"] += time.process_time() - t0
    frames = np.stack(frames)
    timings = dict(_RENDERER.timings)
    _RENDERER.timings = {k: 0 * v for k, v in timings.items()}
    return frames, timings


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


def _per_frame_ms(total: dict, encode_s: float, n_frames: int) -> dict:
    """CPU ms per video frame of each part, and per robot view render."""
    n = max(n_frames, 1)
    return {"robot_view_ms_per_render": 1e3 * total["robot_view_s"] / max(total["robot_views"], 1),
            "robot_view_ms": 1e3 * total["robot_view_s"] / n, "board_view_ms": 1e3 * total["board_view_s"] / n,
            "compose_ms": 1e3 * total["compose_s"] / n, "encode_ms": 1e3 * encode_s / n,
            "robot_view_every": ROBOT_VIEW_EVERY}


def render_videos(job: VideoJob, outputs, fps: int, workers: int = None, progress: bool = True) -> dict:
    """Draw the job's frames and encode them into one or more videos.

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
        ``frames``, ``wall_s``, ``video_s`` (total duration), ``workers`` used, and CPU ms per
        frame of each part (``robot_view_ms``, ``board_view_ms``, ``compose_ms``, ``encode_ms``).
    """
    from robot_app.io.video import H264Writer

    n_frames = len(job.q_rad)
    workers = min(os.cpu_count() or 1, 4) if workers is None else workers
    chunks = [(a, min(a + CHUNK_FRAMES, n_frames)) for a in range(0, n_frames, CHUNK_FRAMES)]
    L = job.layout
    wall = time.perf_counter()
    bar = progress_bar(n_frames, "render video", "frame", disable=not progress)
    pool = writer = None
    finished = False
    total = {"robot_view_s": 0.0, "robot_views": 0, "board_view_s": 0.0, "compose_s": 0.0, "frames": 0}
    encode_s = 0.0
    try:
        if workers > 0:
            pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_pool_worker,
                                       initargs=(job, os.getpid()))
            batches = _in_order(pool, chunks, window=2 * workers)
        else:
            _init_worker(job)
            batches = map(_render_range, chunks)
        ends, end, f = iter(outputs), -1, 0
        for frames, timings in batches:
            for k in total:
                total[k] += timings[k]
            for img in frames:
                if f >= end:
                    if writer is not None:
                        writer.close()
                        writer = None
                    path, _, end = next(ends)
                    writer = H264Writer(path, L.width, L.height, fps)
                t0 = time.process_time()
                writer.write(img)
                encode_s += time.process_time() - t0
                f += 1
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
    return {"frames": n_frames, "wall_s": time.perf_counter() - wall, "video_s": n_frames / fps, "workers": workers,
            **_per_frame_ms(total, encode_s, n_frames)}
