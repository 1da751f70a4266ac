"""Live views of the cell, each in its own process: the PyBullet window and the browser's camera.

Neither view steps physics. Each mirrors the joint angles that the paced physics loop
(`robot_app.teleop.realtime`) sends it, so a slow display (software OpenGL costs ~10 ms per
GUI call) never slows the simulation.

- `window_main`: a PyBullet GUI window facing the board from the front, the board filling
  most of it, side panels off, a light (collision-mesh) arm so it opens in ~1 s; on screen the
  key help, the recording state, the episode time and the ink of the episode in progress. It
  reads the window's keys and mouse, turns them into `robot_app.teleop.core` events and sends
  them back. Closing the window sends a quit.
- `camera_main`: the review camera's TinyRenderer view of the arm as JPEG frames (browser pad).

Messages on the pipe: to the view ``("view", dict)`` and ``("close",)``; from it
``("ready", dict)``, ``("events", list, epoch_s)``, ``("frame", jpeg bytes)``,
``("closed",)`` and ``("error", text)``.
"""

import os
import signal
import time

import numpy as np

from robot_app.geometry import BoardFrame, camera_yaw_pitch_deg, fit_distance_m, pixel_ray, ray_board_point
from robot_app.sim.bodies import add_board
from robot_app.sim.quiet import quiet_c_output, silence_stdout_for_good
from robot_app.teleop import core

with quiet_c_output():
    import pybullet as p
    import pybullet_data
    from pybullet_utils.bullet_client import BulletClient

BOARD_FILL = 0.8  # share of the window's tighter axis that the board spans
INK_LIFT_M = 0.002  # ink drawn this far in front of the board plane (no z-fighting), m
INK_RGB = (0.1, 0.2, 0.85)
ARM_RGBA = (0.72, 0.72, 0.76, 0.5)  # the arm is see-through so the board stays visible behind it
TEXT_HZ = 2.0  # the overlay text is redrawn at most this often (each redraw costs 10-200 ms), Hz
TEXT_BUSY_HZ = 0.5  # ... and this often while a key is held or a drag is on, Hz
INK_HZ = 5.0  # new ink is drawn in batches at most this often (one call each), Hz
INK_BUSY_HZ = 2.0  # ... and this often while a key is held or a drag is on, Hz
HELP_BELOW_M = 0.035  # the key help sits this far below the board's lower edge, m
POLL_S = 0.005  # the window reads its keys and mouse this often between frames, s
VIEW_NICENESS = 5  # views run at lower CPU priority than the paced physics
WARM_UP_MAX_S = 5.0  # longest wait for the window's first frames, s
WARM_FRAME_S = 0.1  # frames faster than this count as warmed up, s
# PyBullet's X11 window reports BackSpace as -1, the code of every key it has no name for (Tab,
# Delete, Home, ...), so on Linux X discards and -1 means nothing: an Alt+Tab must not drop an episode.
KEY_NAMES = {p.B3G_LEFT_ARROW: "left", p.B3G_RIGHT_ARROW: "right", p.B3G_UP_ARROW: "up",
             p.B3G_DOWN_ARROW: "down", ord(" "): "space", 27: "escape", p.B3G_BACKSPACE: "backspace",
             **{ord(ch): ch for ch in "wasdqx"}}
GESTURE_KEYS = (p.B3G_CONTROL, p.B3G_ALT)  # held with a drag, PyBullet moves the camera
MOUSE_MOVE, MOUSE_BUTTON = 1, 2  # getMouseEvents event types (pybullet 3.2.7 exports no names for them)
LEFT_BUTTON = 0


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


class Window:
    """The PyBullet GUI window of a teleop session (lives in `window_main`'s process).

    The window opens at once (`__init__`); `build` loads the cell once its spec arrives.
    """

    def __init__(self, width: int, height: int):
        with quiet_c_output():
            self.client = c = BulletClient(connection_mode=p.GUI, options=f"--width={width} --height={height}")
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
        """Load the floor, the light arm and the board; aim the camera; draw the help."""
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
        self._aim_camera()
        c.configureDebugVisualizer(p.COV_ENABLE_RENDERING, 1)
        self.held, self.gesture, self.dragging = set(), False, False
        self.ink_id, self.ink_pending, self.ink_t = None, [], 0.0
        self.text_ids, self.text, self.text_t = {}, {}, 0.0
        self._write_help()
        self.status_at = self.board.board_to_world([-self.board.size_m[0] / 2, self.board.size_m[1] / 2 + 0.02])

    def _arm_joints(self, arm_joints) -> list:
        c = self.client
        names = {c.getJointInfo(self.robot, j)[1].decode(): j for j in range(c.getNumJoints(self.robot))}
        return [names[n] for n in arm_joints]

    def _aim_camera(self) -> None:
        yaw, pitch = camera_yaw_pitch_deg(self.board.normal_world)
        projection = self.client.getDebugVisualizerCamera()[3]
        distance = fit_distance_m(self.board.size_m, projection, BOARD_FILL)
        self.client.resetDebugVisualizerCamera(distance, yaw, pitch, self.board.origin_world.tolist())

    def set_joints(self, q_rad) -> None:
        self.client.resetJointStatesMultiDof(self.robot, self.arm_idx, [[float(q)] for q in q_rad])

    def _write(self, key: str, text: str, at_world, rgb=(0.1, 0.1, 0.1), size=1.3) -> None:
        if self.text.get(key) == text:
            return
        kwargs = {"replaceItemUniqueId": self.text_ids[key]} if key in self.text_ids else {}
        self.text_ids[key] = self.client.addUserDebugText(text, list(at_world), textColorRGB=list(rgb),
                                                          textSize=size, **kwargs)
        self.text[key] = text

    # ----- drawing -------------------------------------------------------------------------
    def draw(self, view: dict, ink_new, pump) -> None:
        """Show a view message: joints, new ink points (K, 2) m, the status line.

        Debug items (ink, text) cost 10-200 ms each in the GUI (they wait for its render
        thread); `pump()` is called after each so that input is read between them.
        """
        self.set_joints(view["q"])
        if view["episode_id"] != self.ink_id:
            self.client.removeAllUserDebugItems()
            pump()
            self.text_ids, self.text = {}, {}
            self._write_help()
            pump()
            self.ink_id, self.ink_pending, self.text_t = view["episode_id"], [], 0.0  # status at once
        self.ink_pending.extend(np.asarray(ink_new).reshape(-1, 2).tolist())
        now = time.monotonic()
        # debug items wait for the GUI's render thread (text ~60 ms, points ~20 ms idle, 5x that
        # on a loaded machine): while keys are held or a drag is on they are drawn less often,
        # so that input is read at an even pace (a late key release lengthens a hold)
        busy = bool(self.held or self.dragging)
        if self.ink_pending and now - self.ink_t >= 1.0 / (INK_BUSY_HZ if busy else INK_HZ):
            self.ink_t = now
            lifted = self.board.board_to_world(np.asarray(self.ink_pending)) + self.board.normal_world * INK_LIFT_M
            self.client.addUserDebugPoints(lifted.tolist(), [list(INK_RGB)] * len(lifted), pointSize=4)
            self.ink_pending = [self.ink_pending[-1]]
            pump()
        if now - self.text_t >= 1.0 / (TEXT_BUSY_HZ if busy else TEXT_HZ):
            self.text_t = now
            rgb = (0.85, 0.05, 0.05) if view.get("recording") else (0.05, 0.45, 0.1)
            self._write("status", f"{_status_text(view)}   {view.get('status', '')}", self.status_at, rgb)
            pump()

    def _write_help(self) -> None:
        w, h = self.board.size_m
        self._write("help", core.HELP_TEXT, self.board.board_to_world([-w / 2, -h / 2 - HELP_BELOW_M]))

    # ----- input ---------------------------------------------------------------------------
    def events(self) -> list:
        """Key and pointer events since the last call, in `robot_app.teleop.core` terms."""
        # Mouse before keys: PyBullet fills the two queues from its own thread, so a Ctrl press
        # followed by a click can land between the two reads. Read in this order, any click seen
        # comes with the modifier keys pressed before it, and a Ctrl-drag never moves the pen.
        mouse = self.client.getMouseEvents()
        flags = {}
        for code, st in self.client.getKeyboardEvents().items():
            if code in GESTURE_KEYS:
                self.gesture = bool(st & core.KEY_IS_DOWN)
            if code in KEY_NAMES:
                flags[KEY_NAMES[code]] = st
        events = core.decode_keys(flags, self.held)
        for ev in events:
            (self.held.add if ev.kind == "down" else self.held.discard)(ev.key)
        if mouse:
            events.extend(self._pointer_events(mouse))
        return events

    def _pointer_events(self, mouse) -> list:
        width, height, view, projection = self.client.getDebugVisualizerCamera()[:4]
        out = []
        for kind, x, y, button, state in mouse:
            point = ray_board_point(self.board, *pixel_ray(width, height, view, projection, x, y))
            if kind == MOUSE_MOVE:
                if self.dragging:
                    out.append(core.PointerEvent("move", point))
            elif kind == MOUSE_BUTTON and button == LEFT_BUTTON:
                if state & core.KEY_WAS_TRIGGERED and not self.gesture and point is not None and \
                        self.board.contains(np.asarray(point))[()]:
                    out.append(core.PointerEvent("down", point))
                    self.dragging = True
                if state & core.KEY_WAS_RELEASED and self.dragging:
                    out.append(core.PointerEvent("up", point))
                    self.dragging = False
        return out


def _drain(conn):
    """Every message waiting on the pipe (the last view wins; ink accumulates)."""
    view, ink, close = None, [], False
    while conn.poll():
        msg = conn.recv()
        if msg[0] == "close":
            close = True
        elif msg[0] == "view":
            if view is not None and view["episode_id"] != msg[1]["episode_id"]:
                ink = []
            view = msg[1]
            ink.extend(msg[1]["ink_new"])
    return view, np.asarray(ink, dtype=float).reshape(-1, 2), close


def _warm_up(window, max_s: float = WARM_UP_MAX_S) -> None:
    """Draw frames until they come at display speed (the first ones compile shaders, ~1 s)."""
    t_end, recent = time.monotonic() + max_s, []
    while time.monotonic() < t_end:
        t0 = time.monotonic()
        window.render()
        window.events()  # input that arrives meanwhile is dropped: "ready" is said only after this
        recent = (recent + [time.monotonic() - t0])[-3:]
        if len(recent) == 3 and max(recent) < WARM_FRAME_S:
            return


def window_main(conn, options: dict) -> None:
    """Process entry: open the window, build the cell, then draw views and send input until closed."""
    _as_background_process()
    try:
        window = Window(options["width"], options["height"])
        spec = _wait_spec(conn)
        window.build(spec)
        _warm_up(window)
        conn.send(("ready", {}))
        period = 1.0 / options["display_hz"]

        def pump():
            events = window.events()
            if events:
                conn.send(("events", events, time.time()))

        next_frame = time.monotonic()
        while window.client.isConnected():
            pump()  # input is read every POLL_S, frames are drawn at the display rate
            if time.monotonic() >= next_frame:
                next_frame = max(next_frame + period, time.monotonic())
                view, ink, close = _drain(conn)
                if close:
                    break
                if view is not None:
                    window.draw(view, ink, pump)
                window.render()
            time.sleep(POLL_S)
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
    period, q = 1.0 / options["fps"], spec["q_rad"]
    try:
        while True:
            t0 = time.monotonic()
            view, _, close = _drain(conn)
            if close:
                break
            q = view["q"] if view is not None else q
            rgb, _ = camera.render(q)
            ok, jpeg = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 80])
            conn.send(("frame", jpeg.tobytes()))
            time.sleep(max(0.0, period - (time.monotonic() - t0)))
    except (EOFError, BrokenPipeError, OSError):
        pass
    scene.close()
