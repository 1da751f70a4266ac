"""Interactive teleop recording: keys or a mouse drag on the board move the virtual hand.

The input handling is a pure function (`teleop_step`) from events to hand motion and episode
control, so it is tested headless by feeding synthetic events; `teleop_loop` runs it against
a scene with any event source (PyBullet's GUI in `run_teleop_session`, a script in tests).

Keys: arrows or W/A/S/D move the pen on the board; SPACE starts an episode and, pressed
again, stops and saves it; Q or ESC quits (saving an episode in progress); a left-button drag
on the board pulls the pen towards the mouse.
"""

import sys
import time
from dataclasses import dataclass, field, replace

import numpy as np

from robot_app.sim.recorder import EpisodeBuffer

TELEOP_SPEED_M_S = 0.08  # hand speed for held keys and the cap for mouse drags, m/s
BOARD_MARGIN_M = 0.02  # the hand stays this far inside the board edge, m
MOVE_KEYS = {"left": (-1.0, 0.0), "a": (-1.0, 0.0), "right": (1.0, 0.0), "d": (1.0, 0.0),
             "up": (0.0, 1.0), "w": (0.0, 1.0), "down": (0.0, -1.0), "s": (0.0, -1.0)}
TOGGLE_KEYS = ("space",)
QUIT_KEYS = ("q", "escape")


@dataclass(frozen=True)
class KeyEvent:
    """A key went ``"down"`` (pressed) or ``"up"`` (released)."""

    key: str
    kind: str


@dataclass(frozen=True)
class MouseEvent:
    """Left button ``"down"``/``"up"`` or a ``"move"``, at a board point (u, v) m or None (off the board)."""

    kind: str
    p_board_m: tuple = None


@dataclass(frozen=True)
class TeleopState:
    """Hand and episode state between ticks."""

    hand_board_m: np.ndarray  # where the virtual hand is, (2,) m
    held: frozenset = frozenset()  # movement keys currently down
    drag_target_m: np.ndarray = None  # mouse target while the button is down, (2,) m
    recording: bool = False
    done: bool = False
    actions: tuple = field(default=())  # what the last tick asked for: "start", "stop", "quit"


def teleop_step(state: TeleopState, events, dt_s: float, board_size_m, speed_m_s=TELEOP_SPEED_M_S,
                margin_m=BOARD_MARGIN_M) -> TeleopState:
    """Apply one tick of input events; returns the new state with its `actions`.

    Parameters
    ----------
    state : TeleopState
    events : iterable of KeyEvent / MouseEvent
        In arrival order.
    dt_s : float
        Tick length, s; the hand moves at most ``speed_m_s * dt_s``.
    board_size_m : array (2,)
        The hand is kept within the board less `margin_m`.
    """
    held, target, recording, actions = set(state.held), state.drag_target_m, state.recording, []
    for ev in events:
        if isinstance(ev, KeyEvent):
            key = ev.key.lower()
            if key in MOVE_KEYS:
                (held.add if ev.kind == "down" else held.discard)(key)
            elif ev.kind == "down" and key in TOGGLE_KEYS:
                actions.append("stop" if recording else "start")
                recording = not recording
            elif ev.kind == "down" and key in QUIT_KEYS:
                if recording:
                    actions.append("stop")
                    recording = False
                actions.append("quit")
        elif isinstance(ev, MouseEvent):
            if ev.kind == "up":
                target = None
            elif ev.p_board_m is not None and (ev.kind == "down" or target is not None):
                target = np.asarray(ev.p_board_m, dtype=float)
    step = speed_m_s * dt_s
    if target is not None:
        delta = target - state.hand_board_m
    else:
        delta = np.sum([MOVE_KEYS[k] for k in held], axis=0) if held else np.zeros(2)
        delta = delta / max(np.linalg.norm(delta), 1e-12) * step
    dist = np.linalg.norm(delta)
    if dist > step:
        delta = delta * step / dist
    half = np.asarray(board_size_m, dtype=float) / 2 - margin_m
    hand = np.clip(state.hand_board_m + delta, -half, half)
    return TeleopState(hand, frozenset(held), target, recording, "quit" in actions, tuple(actions))


def teleop_loop(scene, kin, board, config, poll_events, on_start, on_stop, q_start, realtime=False,
                max_ticks=None):
    """Run teleop until a quit event (or `max_ticks` sample ticks).

    Parameters
    ----------
    scene, kin, board, config
        As for `record_episode`; the hand starts at the board centre in posture `q_start`.
    poll_events : callable () -> list of events
        Called once per sample tick.
    on_start : callable () -> None
        An episode starts.
    on_stop : callable (EpisodeBuffer, partial=False) -> None
        An episode ended (saved by the callee); on an interrupt it is called with the
        samples so far and ``partial=True``, then the interrupt propagates.
    realtime : bool
        Pace the simulation with the wall clock (interactive use).
    """
    n_sub = config.steps_per_sample
    dt_tick = n_sub / config.sim_hz
    scene.reset(q_start)
    scene.set_pen_board_collision(False)
    scene.set_compliant(True)
    scene.grab_pen(config.hand_max_force_n)
    state = TeleopState(hand_board_m=np.zeros(2))
    buffer, k_episode, tick = None, 0, 0
    wall0 = time.perf_counter()
    try:
        while not state.done and (max_ticks is None or tick < max_ticks):
            previous = state.hand_board_m
            state = teleop_step(state, poll_events(), dt_tick, board.size_m)
            for action in state.actions:
                if action == "start":
                    buffer, k_episode = EpisodeBuffer(), 0
                    on_start()
                elif action == "stop" and buffer is not None:
                    on_stop(buffer)
                    buffer = None
            if buffer is not None:
                buffer.measure(scene, kin, board, k_episode / config.rate_hz, previous)
                k_episode += 1
            for i in range(1, n_sub + 1):
                scene.move_hand(board.board_to_world(previous + (state.hand_board_m - previous) * i / n_sub))
                scene.step()
            tick += 1
            if realtime:
                time.sleep(max(0.0, wall0 + tick * dt_tick - time.perf_counter()))
    except KeyboardInterrupt:
        if buffer is not None:
            on_stop(buffer, partial=True)
        raise
    if buffer is not None:  # max_ticks reached mid-episode
        on_stop(buffer)
    scene.release_pen()


# ----- PyBullet GUI input -------------------------------------------------------------------
def pixel_ray(width: int, height: int, view, projection, x: float, y: float):
    """World ray ``(near point (3,), far point (3,))`` through pixel (x, y) of an OpenGL camera.

    `view` and `projection` are PyBullet's column-major 16-float matrices (as returned by
    ``getDebugVisualizerCamera`` or ``computeViewMatrix``); pixel (0, 0) is the top left.
    """
    V = np.asarray(view, dtype=float).reshape(4, 4).T
    P = np.asarray(projection, dtype=float).reshape(4, 4).T
    inv = np.linalg.inv(P @ V)
    ndc_x, ndc_y = 2.0 * x / width - 1.0, 1.0 - 2.0 * y / height
    ends = []
    for z in (-1.0, 1.0):
        h = inv @ np.array([ndc_x, ndc_y, z, 1.0])
        ends.append(h[:3] / h[3])
    return ends[0], ends[1]


def ray_board_point(board, ray_from, ray_to):
    """Board point (u, v) where a world ray meets the board plane, or None (parallel/behind)."""
    o, d = np.asarray(ray_from, dtype=float), np.asarray(ray_to, dtype=float) - ray_from
    n = board.normal_world
    denom = d @ n
    if abs(denom) < 1e-12:
        return None
    s = ((board.origin_world - o) @ n) / denom
    if s < 0:
        return None
    return tuple(board.world_to_board(o + s * d))


def gui_event_source(client, board):
    """A `poll_events` callable reading PyBullet's GUI keyboard and mouse."""
    import pybullet as p

    names = {p.B3G_LEFT_ARROW: "left", p.B3G_RIGHT_ARROW: "right", p.B3G_UP_ARROW: "up",
             p.B3G_DOWN_ARROW: "down", ord(" "): "space", 27: "escape"}
    for ch in "wasdq":
        names[ord(ch)] = ch

    def poll():
        events = []
        for code, st in client.getKeyboardEvents().items():
            if code in names:
                if st & p.KEY_WAS_TRIGGERED:
                    events.append(KeyEvent(names[code], "down"))
                if st & p.KEY_WAS_RELEASED:
                    events.append(KeyEvent(names[code], "up"))
        camera = None
        for ev in client.getMouseEvents():
            kind, x, y, button, st = ev
            if kind == p.MOUSE_BUTTON_EVENT and button != 0:
                continue
            camera = camera or client.getDebugVisualizerCamera()
            point = ray_board_point(board, *pixel_ray(camera[0], camera[1], camera[2], camera[3], x, y))
            if kind == p.MOUSE_MOVE_EVENT:
                events.append(MouseEvent("move", point))
            elif st & p.KEY_WAS_TRIGGERED:
                events.append(MouseEvent("down", point))
            elif st & p.KEY_WAS_RELEASED:
                events.append(MouseEvent("up", point))
        return events

    return poll


def run_teleop_session(req, kind, skill, folder, cal, scene_config, config, kin) -> dict:
    """The interactive record mode (``--source keyboard`` / ``mouse`` with ``--gui``)."""
    from robot_app.errors import UserError
    from robot_app.io import calibration as calio
    from robot_app.io import demos as demoio
    from robot_app.robot.ik import solve_tip_ik
    from robot_app.sim.scene import Scene
    from robot_app.sim.session import episode_info, save_buffer, session_meta, sigterm_as_interrupt

    if not req.gui:
        raise UserError(f"--source {kind} is interactive: add --gui (needs a display)")
    start = solve_tip_ik(kin, cal.board.board_to_world([0.0, 0.0]), -cal.board.normal_world)
    if not start.converged:
        raise UserError("the board centre is not reachable with the pen perpendicular; recalibrate the board")
    writer = demoio.DemoWriter(folder, session_meta(req, skill, cal, config, kin), force=req.force)
    cal_sha = calio.file_sha256(req.calibration_path)
    written = []

    def on_stop(buffer, partial=False):
        path = save_buffer(writer, buffer, episode_info(kind, req, cal_sha), partial=partial)
        if path is not None:
            written.append(path)
            print(f"saved {path} ({len(buffer)} samples)", file=sys.stderr)

    print("teleop: arrows/WASD or drag the mouse on the board to move the pen; SPACE start/stop an "
          "episode; Q quit", file=sys.stderr)
    with sigterm_as_interrupt(), Scene(replace(scene_config, gui=True)) as scene:
        import pybullet as p

        scene.client.configureDebugVisualizer(p.COV_ENABLE_MOUSE_PICKING, 0)
        teleop_loop(scene, kin, cal.board, config, gui_event_source(scene.client, cal.board),
                    on_start=lambda: print("recording...", file=sys.stderr), on_stop=on_stop,
                    q_start=start.q_rad, realtime=True)
    return {"folder": folder, "files": written, "wall_s": None, "sim_s": None}
