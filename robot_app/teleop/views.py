"""A live view in its own process (`robot_app.sim.window`), seen from the physics loop.

`ViewProcess` starts the view, sends it `LiveView`s (only the ink it has not seen yet) and
collects what comes back: JPEG frames (the camera view) or, for the window, its X window id
and camera, from which a `robot_app.teleop.xcapture.XCapture` thread here, in the physics
process, reads every key and pointer event of the window from the X server. A view that dies
or is closed turns into one ``Command("quit")``, so closing the window ends the session like
Q does, and the episode in progress is kept.
"""

import collections
import multiprocessing as mp
import threading
import time

import numpy as np

from robot_app.errors import UserError
from robot_app.geometry import BoardFrame
from robot_app.teleop import core

READY_TIMEOUT_S = 60.0  # a view that is not up by then is reported as failed, s
CLOSE_TIMEOUT_S = 3.0  # a view that does not exit by then after "close" is terminated, s
INPUT_DELAY_S = 0.06  # the window's input reaches the core this long after it happened (a jitter buffer), s
TAP_MAX_S = 0.05  # a key released this soon after its press is a tap (one tick), s
SCHEDULE_WINDOW = 50  # polls over which the physics tick's scheduled time is estimated


class InputSchedule:
    """Hands stamped input to the core tick by tick, so that key holds last as long as they did.

    The core moves the hand one tick for every tick a movement key is down, and the physics
    loop's ticks do not follow the wall clock evenly: on a busy machine it falls behind (and
    drops the backlog), or catches up with ticks back to back. So:

    - an event is handed over at the first tick scheduled at least `delay_s` after its stamp
      (a tick's scheduled wall time is estimated as the earliest ``poll time - tick *
      tick_s`` over the last `window` polls), which absorbs delivery delays up to `delay_s`;
    - a movement key's release is handed over ``round((t_up - t_down) / tick_s)`` ticks after
      its press was (later only if it arrives later), so a hold lasts its stamped time in
      simulated time, however fast the loop runs; what came after it waits behind it;
    - a key released less than `tap_s` after its press is one ``"tap"`` (one tick);
    - pointer events go at once, unless key events before them wait: the core replays a
      pointer's path by its stamps (`robot_app.teleop.core`), after a jitter buffer of its own.

    `feed` is called once per tick with ``(stamp epoch s, event)`` pairs in stamp order.
    """

    def __init__(self, tick_s: float, delay_s: float = INPUT_DELAY_S, tap_s: float = TAP_MAX_S,
                 window: int = SCHEDULE_WINDOW):
        self.tick_s, self.delay_s, self.tap_s, self.tick = tick_s, delay_s, tap_s, 0
        self.starts = collections.deque(maxlen=window)  # poll epoch s - tick * tick_s
        self.waiting = collections.deque()  # (stamp epoch s, event) not handed over yet
        self.down = {}  # movement key -> (tick its press was handed over, its stamp s)

    def feed(self, now_epoch_s: float, items) -> list:
        self.tick += 1
        self.starts.append(now_epoch_s - self.tick * self.tick_s)
        tick_epoch_s = min(self.starts) + self.tick * self.tick_s
        self.waiting.extend(items)
        out = []
        while self.waiting and self._due(*self.waiting[0], tick_epoch_s):
            _, ev = self.waiting.popleft()
            ev = self._tap_or(ev)
            if isinstance(ev, core.KeyEvent) and ev.key in core.MOVE_KEYS:
                if ev.kind == "down":
                    self.down[ev.key] = (self.tick, ev.t_s)
                elif ev.kind == "up":
                    self.down.pop(ev.key, None)
            out.append(ev)
        return out

    def _due(self, stamp_epoch_s: float, ev, tick_epoch_s: float) -> bool:
        if isinstance(ev, core.PointerEvent):
            return True  # the core replays a pointer's path by its stamps, after its own jitter buffer
        if isinstance(ev, core.KeyEvent) and ev.kind == "up" and ev.key in self.down:
            tick0, t0_s = self.down[ev.key]
            return self.tick >= tick0 + round((ev.t_s - t0_s) / self.tick_s)
        return stamp_epoch_s + self.delay_s <= tick_epoch_s

    def _tap_or(self, ev):
        """A key press whose release is waiting less than `tap_s` after it becomes a tap."""
        if not (isinstance(ev, core.KeyEvent) and ev.kind == "down"):
            return ev
        for i, (_, later) in enumerate(self.waiting):
            if isinstance(later, core.KeyEvent) and later.key == ev.key:
                if later.kind == "up" and later.t_s - ev.t_s < self.tap_s:
                    del self.waiting[i]
                    return core.KeyEvent(ev.key, "tap", t_s=ev.t_s)
                break
        return ev


class ViewProcess:
    """One view process and its pipe.

    The process starts at once (its interpreter, imports and display connection overlap the
    physics side's start-up); the cell it shows follows with `configure`.

    Parameters
    ----------
    target : callable (conn, options)
        Process entry, e.g. `robot_app.sim.window.window_main`.
    options : dict
        Picklable settings known before the cell (window size, frame rate).
    name : str
        For messages (``"window"``, ``"camera view"``).
    """

    def __init__(self, target, options: dict, name: str):
        ctx = mp.get_context("spawn")  # a fresh interpreter: no physics client or threads inherited
        self.conn, child = ctx.Pipe()
        self.name = name
        self.process = ctx.Process(target=target, args=(child, options), name=f"robot_app-{name}", daemon=True)
        self.process.start()
        child.close()
        self.closed = False
        self.frame = None  # latest JPEG (camera views)
        self.inputs = []  # (arrival epoch s, event's own time as epoch s, event) received, for latency measurements
        self.board, self.capture = None, None  # the window's input reader, once it is up
        self._send_lock = threading.Lock()  # the sender and the capture threads both write to the pipe
        # `show` only hands the latest view to a sender thread: a view that falls behind can
        # make the pipe full, and a blocked send must never stall the physics loop
        self._latest, self._wake, self._lock = None, threading.Event(), threading.Lock()
        self._sender = threading.Thread(target=self._send_views, name=f"robot_app-{name}-sender", daemon=True)
        self._sender.start()

    def configure(self, spec: dict) -> None:
        """Send the cell to show (board pose and size, pen offset, start posture, display rate)."""
        self.board = BoardFrame(np.asarray(spec["T_world_board"]), np.asarray(spec["size_m"]))
        self.schedule = InputSchedule(spec["tick_s"])
        self._send(("spec", spec))

    def _send(self, msg) -> None:
        with self._send_lock:
            self.conn.send(msg)

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        """Block until the view says it is up; a one-line error if it fails or times out."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.conn.poll(0.05):
                msg = self._recv()
                if msg is None or msg[0] in ("closed", "error"):
                    detail = msg[1] if msg and msg[0] == "error" else "it exited"
                    raise UserError(f"the {self.name} could not start: {detail}")
                if msg[0] == "ready":
                    if "x_window" in msg[1]:
                        self._start_capture(msg[1])
                    return
            elif not self.process.is_alive():
                raise UserError(f"the {self.name} could not start (exit code {self.process.exitcode}); "
                                f"is the display usable?")
        raise UserError(f"the {self.name} did not start within {timeout_s:g} s")

    def _start_capture(self, info: dict) -> None:
        """Read the window's input from the X server (see `robot_app.teleop.xcapture`)."""
        from robot_app.teleop.xcapture import XCapture

        self.capture = XCapture(info["x_window"], self.board, info["camera"], on_camera=self._camera_request)

    def _camera_request(self, what: str) -> None:
        """From the capture thread: ``"home"`` puts the window's camera back, ``"moved"`` asks for it."""
        try:
            self._send(("camera", what))
        except (BrokenPipeError, OSError, ValueError):
            pass

    def _recv(self):
        try:
            return self.conn.recv()
        except (EOFError, OSError):
            return None

    # ----- front-end protocol ----------------------------------------------------------------
    def poll(self) -> list:
        """Input events since the last call (called once per physics tick: see `InputSchedule`);
        ``[Command("quit")]`` once if the view went away."""
        events = []
        while not self.closed:
            try:
                ready = self.conn.poll()
            except (EOFError, OSError):
                ready = True
            if not ready:
                break
            msg = self._recv()
            if msg is None or msg[0] == "closed":
                self.closed = True
                events.append(core.Command("quit"))
            elif msg[0] == "camera" and self.capture is not None:
                self.capture.set_camera(msg[1])
            elif msg[0] == "frame":
                self.frame = msg[1]
        if self.capture is not None:
            arrival = time.time()
            taken = self.capture.take()
            self.inputs.extend((arrival, stamp, ev) for stamp, ev in taken)
            # a quit (window closed) waits behind the input before it, a hold still being drawn too
            events = self.schedule.feed(arrival, taken + [(arrival, ev) for ev in events])
        return events

    def show(self, view) -> None:
        """Hand over a LiveView; the sender thread sends the newest one (and all unsent ink)."""
        with self._lock:
            self._latest = view
        self._wake.set()

    def _send_views(self) -> None:
        sent_episode, sent_ink = None, 0
        while not self.closed:
            self._wake.wait()
            self._wake.clear()
            with self._lock:
                view, self._latest = self._latest, None
            if view is None:
                continue
            if sent_episode != view.episode_id:
                sent_episode, sent_ink = view.episode_id, 0
            msg = {"q": view.q_rad.tolist(), "episode_id": view.episode_id, "ink_new": view.ink_board_m[sent_ink:].tolist(),
                   "recording": view.recording, "episode_s": view.episode_s, "saved": view.saved, "status": view.status}
            sent_ink = len(view.ink_board_m)
            try:
                self._send(("view", msg))
            except (BrokenPipeError, OSError, ValueError):
                return

    def close(self) -> None:
        """Ask the view to exit; terminate it if it does not."""
        self.closed = True
        self._wake.set()
        self._sender.join(CLOSE_TIMEOUT_S)
        if self.capture is not None:
            self.capture.stop()
        try:
            self._send(("close",))
        except (BrokenPipeError, OSError):
            pass
        self.process.join(CLOSE_TIMEOUT_S)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(CLOSE_TIMEOUT_S)
        self.conn.close()
