"""Live views of the cell, each in its own process: the PyBullet window and the browser's camera.

Neither view steps physics. Each mirrors the joint angles that the paced physics loop
(`robot_app.teleop.realtime`) sends it, so a slow display (software OpenGL costs ~10 ms per
GUI call) never slows the simulation.

- `window_main`: a PyBullet GUI window facing the board from the front, the board filling
  most of it, side panels off, a light (collision-mesh) arm so it opens in ~1 s; on screen the
  key help, the recording state, the episode time, the ink of the episode in progress, the
  previous saved demo (ghost) and the goal (mean end of the saved demos), all drawn in front
  of the arm. Its input is read from the X server by the physics process
  (`robot_app.teleop.xcapture`), to which it sends its X window id and camera. Closing the
  window sends a quit.
- `camera_main`: the review camera's TinyRenderer view of the arm as JPEG frames (browser pad).

Messages on the pipe: to the view ``("view", dict)`` and ``("close",)``; from it
``("ready", dict)``, ``("camera", dict)``, ``("frame", jpeg bytes)``, ``("closed",)`` and
``("error", text)``.
"""

import os
import signal
import time

import numpy as np

from robot_app.geometry import BoardFrame, camera_yaw_pitch_deg, fit_distance_m
from robot_app.sim.bodies import add_board
from robot_app.sim.quiet import quiet_c_output, silence_stdout_for_good
from robot_app.teleop import core

with quiet_c_output():
    import pybullet as p
    import pybullet_data
    from pybullet_utils.bullet_client import BulletClient

BOARD_FILL = 0.8  # share of the window's tighter axis that the board spans
INK_RGB = (0.1, 0.2, 0.85)
GHOST_RGB = (0.62, 0.66, 0.78)  # the previous saved demo, a reference for the next take
GOAL_RGB = (0.9, 0.45, 0.0)  # the mean end point of the saved demos
GOAL_HALF_M = 0.012  # half size of the goal cross, m
ARM_RGBA = (0.72, 0.72, 0.76, 0.5)  # the arm is see-through so the board stays visible behind it
# Ink, references and text are drawn on the eye's rays through their board points, this share
# of the way from the eye: they land on the same pixels, but in front of the arm (which never
# comes that close to the camera), so the arm cannot hide the stroke being drawn.
FRONT_FRACTION = 0.3
TEXT_HZ = 4.0  # the status line is redrawn at most this often (each redraw costs 10-200 ms), Hz
INK_HZ = 5.0  # new ink is drawn in batches at most this often (one call each), Hz
CAMERA_STILL_RAD = 1e-4  # the camera view renders again once a joint moved this much since its last frame, rad
HELP_BELOW_M = 0.035  # the key help sits this far below the board's lower edge, m
HELP_TEXT = core.HELP_TEXT + " | C/Home: camera back"
WINDOW_APPEAR_S = 20.0  # longest wait for PyBullet's X window to exist, s
VIEW_NICENESS = 5  # views run at lower CPU priority than the paced physics
WARM_UP_MAX_S = 5.0  # longest wait for the window's first frames, s
WARM_FRAME_S = 0.1  # frames faster than this count as warmed up, s


def _board_of(spec) -> BoardFrame:
    return BoardFrame(np.asarray(spec["T_world_board"]), np.asarray(spec["size_m"]))


def _status_text(view: dict) -> str:
    if view.get("recording"):
        return f"REC  {view['episode_s']:5.1f} s"
    return f"ready | saved {view.get('saved', 0)}"


def _as_background_process() -> None:
    """A view yields the CPU to the physics process: lower priority, one software-GL thread, no Ctrl-C.

    Mesa's llvmpipe otherwise rasterises on every core; on a 2-core machine that starved
    the paced physics (ticks 3x slower, measured).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the physics process handles Ctrl-C and saves
    os.environ.setdefault("LP_NUM_THREADS", "1")
    os.nice(VIEW_NICENESS)
    silence_stdout_for_good()  # the GUI thread's GL vendor lines; the session's stdout is its result line


def _wait_spec(conn) -> dict:
    msg = conn.recv()
    if msg[0] != "spec":
        raise EOFError("session ended before the view was configured")
    return msg[1]


def _open_gui(width: int, height: int, title: str):
    """A PyBullet GUI client and its X window's id (the new top-level window it made), retitled."""
    from Xlib import display as xdisplay

    from robot_app.teleop.xcapture import top_level_windows

    d = xdisplay.Display()
    try:
        before = top_level_windows(d)
        with quiet_c_output():
            client = BulletClient(connection_mode=p.GUI, options=f"--width={width} --height={height}")
        deadline = time.monotonic() + WINDOW_APPEAR_S
        while not (new := top_level_windows(d) - before) and time.monotonic() < deadline:
            time.sleep(0.02)
        if len(new) != 1:
            raise OSError(f"cannot tell PyBullet's window among {len(new)} new X windows")
        window_id = new.pop()
        window = d.create_resource_object("window", window_id)
        window.set_wm_name(title)
        window.change_property(d.intern_atom("_NET_WM_PID"), d.intern_atom("CARDINAL"), 32, [os.getpid()])
        d.flush()
    finally:
        d.close()
    return client, window_id


def _eye_world(view) -> np.ndarray:
    """Camera position (3,) from PyBullet's column-major view matrix (16 floats)."""
    V = np.asarray(view, dtype=float).reshape(4, 4).T
    return -V[:3, :3].T @ V[:3, 3]


class Window:
    """The PyBullet GUI window of a teleop session (lives in `window_main`'s process).

    The window opens at once (`__init__`); `build` loads the cell once its spec arrives.
    It only draws: its input is read from the X server by the physics process
    (`robot_app.teleop.xcapture`), which it tells its X window id and camera.
    """

    def __init__(self, width: int, height: int, title: str):
        self.client, self.x_window = _open_gui(width, height, title)
        c = self.client
        for flag in (p.COV_ENABLE_RENDERING, p.COV_ENABLE_GUI, p.COV_ENABLE_SHADOWS, p.COV_ENABLE_KEYBOARD_SHORTCUTS,
                     p.COV_ENABLE_MOUSE_PICKING):
            c.configureDebugVisualizer(flag, 0)
        # draw a frame only when `render` asks: an idle GUI otherwise redraws as fast as it can
        # (most of a core under software GL), and every command waits for the frame in flight
        c.configureDebugVisualizer(p.COV_ENABLE_SINGLE_STEP_RENDERING, 1)
        c.setGravity(0.0, 0.0, 0.0)

    def render(self) -> None:
        """Draw one frame (the window's world has nothing to simulate)."""
        self.client.stepSimulation()

    def build(self, spec: dict) -> None:
        """Load the floor, the light arm and the board; aim the camera; draw the help and references."""
        c = self.client
        self.board = _board_of(spec)
        c.setAdditionalSearchPath(pybullet_data.getDataPath())
        c.loadURDF("plane.urdf")
        self.robot = c.loadURDF(spec["urdf_path"], useFixedBase=True)
        self.arm_idx = self._arm_joints(spec["arm_joints"])
        for link in range(-1, c.getNumJoints(self.robot) - 1):
            c.changeVisualShape(self.robot, link, rgbaColor=list(ARM_RGBA))
        add_board(c, spec["board_box"])
        self.set_joints(spec["q_rad"])
        c.configureDebugVisualizer(p.COV_ENABLE_RENDERING, 1)
        self.ink_ids, self.ink_all, self.ink_drawn, self.ink_t = [], np.zeros((0, 2)), 0, 0.0
        self.episode_id, self.recording, self.saved = None, False, 0
        self.ghost_board_m = np.asarray(spec.get("ghost_board_m") or np.zeros((0, 2))).reshape(-1, 2)
        self.ends_board_m = [np.asarray(e) for e in spec.get("demo_ends_board_m", [])]
        self.ref_ids, self.text_ids, self.text, self.text_t = {}, {}, {}, 0.0
        self.home_camera()

    def _arm_joints(self, arm_joints) -> list:
        c = self.client
        names = {c.getJointInfo(self.robot, j)[1].decode(): j for j in range(c.getNumJoints(self.robot))}
        return [names[n] for n in arm_joints]

    # ----- camera --------------------------------------------------------------------------
    def home_camera(self) -> None:
        """Face the board from the front, the board filling `BOARD_FILL` of the view; redraw the overlays."""
        yaw, pitch = camera_yaw_pitch_deg(self.board.normal_world)
        projection = self.client.getDebugVisualizerCamera()[3]
        distance = fit_distance_m(self.board.size_m, projection, BOARD_FILL)
        self.client.resetDebugVisualizerCamera(distance, yaw, pitch, self.board.origin_world.tolist())
        self.render()  # the camera PyBullet reports changes with the next frame
        self.camera_moved()

    def camera_moved(self) -> None:
        """After the camera moved: everything drawn on the eye's rays is drawn again for the new eye."""
        width, height, view, projection = self.client.getDebugVisualizerCamera()[:4]
        self.camera = {"width": width, "height": height, "view": list(view), "projection": list(projection)}
        self.eye_world = _eye_world(view)
        for item in self.ink_ids:
            self.client.removeUserDebugItem(item)
        self.ink_ids, self.ink_drawn, self.text = [], 0, {}
        self._draw_references()
        self._write_help()
        self.text_t = 0.0

    def _in_front(self, p_board_m) -> np.ndarray:
        """Board points (K, 2) -> world points (K, 3) on the eye's rays through them, in front of the arm."""
        p_world = self.board.board_to_world(np.asarray(p_board_m, dtype=float).reshape(-1, 2))
        return self.eye_world + (p_world - self.eye_world) * FRONT_FRACTION

    def set_joints(self, q_rad) -> None:
        self.client.resetJointStatesMultiDof(self.robot, self.arm_idx, [[float(q)] for q in q_rad])

    # ----- drawing -------------------------------------------------------------------------
    def _write(self, key: str, text: str, at_board_m, rgb=(0.1, 0.1, 0.1), size=1.3) -> None:
        if self.text.get(key) == text:
            return
        kwargs = {"replaceItemUniqueId": self.text_ids[key]} if key in self.text_ids else {}
        at = self._in_front(at_board_m)[0]
        self.text_ids[key] = self.client.addUserDebugText(text, at.tolist(), textColorRGB=list(rgb),
                                                          textSize=size, **kwargs)
        self.text[key] = text

    def _write_help(self) -> None:
        w, h = self.board.size_m
        self._write("help", HELP_TEXT, [-w / 2, -h / 2 - HELP_BELOW_M])

    def _replace(self, key: str, make) -> None:
        """Replace the reference item `key` with ``make()`` (an item id, or None for nothing)."""
        if key in self.ref_ids:
            self.client.removeUserDebugItem(self.ref_ids.pop(key))
        item = make()
        if item is not None:
            self.ref_ids[key] = item

    def _draw_references(self) -> None:
        """The previous saved demo (ghost) and the goal cross (mean end of the saved demos)."""
        c = self.client
        ghost = self.ghost_board_m
        self._replace("ghost", lambda: c.addUserDebugPoints(self._in_front(ghost).tolist(), [list(GHOST_RGB)] *
                                                             len(ghost), pointSize=3) if len(ghost) else None)
        goal = np.mean(self.ends_board_m, axis=0) if self.ends_board_m else None
        for k, (du, dv) in enumerate(((1, 1), (1, -1))):
            def cross(du=du, dv=dv):
                if goal is None:
                    return None
                a, b = self._in_front([goal - GOAL_HALF_M * np.array([du, dv]), goal + GOAL_HALF_M * np.array([du, dv])])
                return c.addUserDebugLine(a.tolist(), b.tolist(), list(GOAL_RGB), lineWidth=3)
            self._replace(f"goal{k}", cross)

    def _end_episode(self, saved: int) -> None:
        """Recording stopped: its ink goes; a saved take becomes the ghost and joins the goal."""
        for item in self.ink_ids:
            self.client.removeUserDebugItem(item)
        self.ink_ids, self.ink_drawn = [], 0
        if saved > self.saved and len(self.ink_all) > 1:
            self.ghost_board_m = self.ink_all
            self.ends_board_m.append(self.ink_all[-1])
        elif saved < self.saved and self.ends_board_m:  # the last take was taken back
            self.ends_board_m.pop()
            self.ghost_board_m = np.zeros((0, 2))
        self._draw_references()

    def draw(self, view: dict, ink_new) -> None:
        """Show a view message: joints, new ink points (K, 2) m, the status line.

        Debug items (ink, text) cost 10-200 ms each in the GUI (they wait for its render
        thread); input does not wait for them (it is read from the X server elsewhere).
        """
        self.set_joints(view["q"])
        if view["episode_id"] != self.episode_id:
            self.episode_id, self.ink_all, self.ink_drawn = view["episode_id"], np.zeros((0, 2)), 0
        self.ink_all = np.vstack([self.ink_all, np.asarray(ink_new, dtype=float).reshape(-1, 2)])
        recording = bool(view.get("recording"))
        if self.recording and not recording or view.get("saved", 0) != self.saved:
            self._end_episode(view.get("saved", 0))
        self.recording, self.saved = recording, view.get("saved", 0)
        now = time.monotonic()
        if recording and len(self.ink_all) > self.ink_drawn and now - self.ink_t >= 1.0 / INK_HZ:
            self.ink_t = now
            new = self.ink_all[max(self.ink_drawn - 1, 0):]  # from the last point drawn: no gap
            self.ink_ids.append(self.client.addUserDebugPoints(self._in_front(new).tolist(), [list(INK_RGB)] * len(new),
                                                               pointSize=4))
            self.ink_drawn = len(self.ink_all)
        if now - self.text_t >= 1.0 / TEXT_HZ:
            self.text_t = now
            rgb = (0.85, 0.05, 0.05) if recording else (0.05, 0.45, 0.1)
            w, h = self.board.size_m
            self._write("status", f"{_status_text(view)}   {view.get('status', '')}", [-w / 2, h / 2 + 0.02], rgb)


def _drain(conn):
    """Every message waiting on the pipe: the last view, all new ink, camera requests, close."""
    view, ink, camera, close = None, [], [], False
    while conn.poll():
        msg = conn.recv()
        if msg[0] == "close":
            close = True
        elif msg[0] == "camera":
            camera.append(msg[1])
        elif msg[0] == "view":
            if view is not None and view["episode_id"] != msg[1]["episode_id"]:
                ink = []
            view = msg[1]
            ink.extend(msg[1]["ink_new"])
    return view, np.asarray(ink, dtype=float).reshape(-1, 2), camera, close


def _warm_up(window, max_s: float = WARM_UP_MAX_S) -> None:
    """Draw frames until they come at display speed (the first ones compile shaders, ~1 s)."""
    t_end, recent = time.monotonic() + max_s, []
    while time.monotonic() < t_end:
        t0 = time.monotonic()
        window.render()
        recent = (recent + [time.monotonic() - t0])[-3:]
        if len(recent) == 3 and max(recent) < WARM_FRAME_S:
            return


def window_main(conn, options: dict) -> None:
    """Process entry: open the window, build the cell, then draw views until closed.

    Camera requests: ``("camera", "home")`` puts the camera back, ``("camera", "moved")``
    (after a camera gesture) asks for it; either way the window answers ``("camera", dict)``.
    """
    _as_background_process()
    try:
        window = Window(options["width"], options["height"], options["title"])
    except (p.error, OSError) as e:
        conn.send(("error", str(e)))
        return
    try:
        spec = _wait_spec(conn)
        window.build(spec)
        _warm_up(window)
        window.camera_moved()
        conn.send(("ready", {"x_window": window.x_window, "camera": window.camera}))
        period = 1.0 / options["display_hz"]
        next_frame = time.monotonic()
        while window.client.isConnected():
            view, ink, camera, close = _drain(conn)
            if close:
                break
            if camera:
                window.home_camera() if "home" in camera else window.camera_moved()
                conn.send(("camera", window.camera))
            if view is not None:
                window.draw(view, ink)
            window.render()
            next_frame = max(next_frame + period, time.monotonic())
            conn.poll(max(0.0, next_frame - time.monotonic()))  # sleeps, woken early by a camera request
    except (p.error, EOFError, BrokenPipeError, OSError):
        pass  # the window was closed (or the session ended): report it below
    try:
        conn.send(("closed",))
    except (BrokenPipeError, OSError):
        pass


def camera_main(conn, options: dict) -> None:
    """Process entry: render the arm from the review camera as JPEG at up to ``options['fps']``."""
    import cv2

    from robot_app.sim.camera import RobotLayerCamera
    from robot_app.sim.review import review_camera
    from robot_app.sim.scene import Scene, SceneConfig

    _as_background_process()
    try:
        spec = _wait_spec(conn)
    except (EOFError, OSError):
        return
    board = _board_of(spec)
    scene = Scene(SceneConfig(board=board, pen_offset_m=spec["pen_offset_m"]))
    camera = RobotLayerCamera(scene, review_camera(board, options["width"], options["height"]))
    conn.send(("ready", {}))
    period, q, shown = 1.0 / options["fps"], np.asarray(spec["q_rad"], dtype=float), None
    try:
        while True:
            t0 = time.monotonic()
            view, _, _, close = _drain(conn)
            if close:
                break
            q = np.asarray(view["q"], dtype=float) if view is not None else q
            if shown is None or np.abs(q - shown).max() > CAMERA_STILL_RAD:  # an arm at rest is not drawn again
                rgb, _ = camera.render(q)
                ok, jpeg = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 80])
                conn.send(("frame", jpeg.tobytes()))
                shown = q
            time.sleep(max(0.0, period - (time.monotonic() - t0)))
    except (EOFError, BrokenPipeError, OSError):
        pass
    scene.close()
