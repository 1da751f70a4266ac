"""A live view in its own process (`robot_app.sim.window`), seen from the physics loop.

`ViewProcess` starts the view, sends it `LiveView`s (only the ink it has not seen yet) and
collects what comes back: JPEG frames (the camera view) or, for the window, its X window id
and camera, from which a `robot_app.teleop.xcapture.XCapture` thread here, in the physics
process, reads every key and pointer event of the window from the X server. A view that dies
or is closed turns into one ``Command("quit")``, so closing the window ends the session like
Q does, and the episode in progress is kept.
"""

import multiprocessing as mp
import threading
import time

import numpy as np

from robot_app.errors import UserError
from robot_app.geometry import BoardFrame
from robot_app.teleop import core

READY_TIMEOUT_S = 30.0  # a view that is not up by then is reported as failed, s
CLOSE_TIMEOUT_S = 3.0  # a view that does not exit by then after "close" is terminated, s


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
        """Input events since the last call; ``[Command("quit")]`` once if the view went away."""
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
            events = [ev for _, ev in taken] + events  # a quit (window closed) after the input before it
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
