"""Every key and pointer event of the PyBullet window, read from the X server itself.

PyBullet's ``getKeyboardEvents`` / ``getMouseEvents`` are polls: keys pressed between two
polls merge into one flag and only the last mouse position survives. With other programs
using the cores, the window process polls at a few Hz, and 18-27 of 231 mouse moves and one
of ten taps reached the app (measured). `XCapture` reads the same input on its own X
connection, in a thread of the (normal-priority) physics process, with the X server's own
time stamps:

- keys: core ``KeyPress`` / ``KeyRelease`` selected on PyBullet's window (any number of
  clients may select them); an auto-repeat (release and press at the same time) is dropped;
- buttons: XInput 2.2 raw button events on the root window. A second client may not select
  ``ButtonPress`` on a window, and an XInput 2 selection on it would take the events away
  from PyBullet (whose Ctrl-drag moves the camera); raw events are copies, delivered even
  while PyBullet holds the drag's implicit grab. A press is where the last core
  ``MotionNotify`` / ``EnterNotify`` (selected on the window too) put the pointer;
- pointer motion during a drag: the server's motion history (``GetMotionEvents``: every
  pointer position with its time, inside the window), read every `SAMPLE_S`. Motion events
  themselves go only to the grabbing client (PyBullet) while a button is held.

Events come out as `robot_app.teleop.core` events stamped ``t_s`` = the X server's time, s
(the core uses only differences of one front end's stamps), with `epoch_of` for the wall
clock. Pixels become board points through the window's camera (`set_camera`).
"""

import collections
import select
import struct
import threading
import time

import numpy as np
from Xlib import XK, X, Xatom
from Xlib import display as xdisplay
from Xlib import error as xerror
from Xlib.ext import ge, xinput

from robot_app.errors import UserError
from robot_app.geometry import pixel_ray, ray_board_point
from robot_app.teleop import core

SAMPLE_S = 0.008  # during a drag the motion history is read this often (125 Hz), s
IDLE_WAIT_S = 0.1  # otherwise the thread wakes at least this often (to see `stop`), s
REPEAT_WAIT_S = 0.02  # after a key release, this long for the press of an auto-repeat, s
LEFT_BUTTON, WHEEL_BUTTONS = 1, (4, 5, 6, 7)
XI_RAW_PRESS, XI_RAW_RELEASE = xinput.RawButtonPress, xinput.RawButtonRelease
RAW_HEADER = struct.Struct("<HII")  # deviceid, time (ms), detail (button) at the start of a raw event's data
KEY_NAMES = {XK.XK_Left: "left", XK.XK_Right: "right", XK.XK_Up: "up", XK.XK_Down: "down", XK.XK_space: "space",
             XK.XK_Escape: "escape", XK.XK_BackSpace: "backspace",
             **{XK.string_to_keysym(ch): ch for ch in "wasdqxr"}}
CAMERA_HOME_KEYS = (XK.XK_Home, XK.XK_c)  # put the camera back where it started
GESTURE_KEYS = (XK.XK_Control_L, XK.XK_Control_R, XK.XK_Alt_L, XK.XK_Alt_R, XK.XK_Meta_L, XK.XK_Meta_R)
WINDOW_EVENTS = (X.KeyPressMask | X.KeyReleaseMask | X.FocusChangeMask | X.StructureNotifyMask | X.PointerMotionMask |
                 X.EnterWindowMask | X.LeaveWindowMask)


def top_level_windows(display) -> set:
    """Ids of the root window's children."""
    return {w.id for w in display.screen().root.query_tree().children}


class XCapture:
    """A thread reading one window's input from the X server; `take` hands over what it read.

    Parameters
    ----------
    window_id : int
        PyBullet's X window.
    board : BoardFrame
        Pixels are mapped onto this board (presses off it are not pen-downs).
    camera : dict
        ``width``, ``height``, ``view``, ``projection`` of the window's camera (PyBullet's
        ``getDebugVisualizerCamera``); replace it with `set_camera` when it moves.
    on_camera : callable (str) or None
        Called from the thread with ``"home"`` (C / Home pressed) or ``"moved"`` (a camera
        gesture ended: Ctrl/Alt-drag, wheel), so that the window can act and report its camera.
    display_name : str or None
        X display (None: $DISPLAY).
    """

    def __init__(self, window_id: int, board, camera: dict, on_camera=None, display_name=None):
        try:
            self.display = xdisplay.Display(display_name)
        except (xerror.DisplayError, OSError) as e:
            raise UserError(f"cannot read the window's input: no X display ({e})") from None
        if not self.display.has_extension(xinput.extname):
            raise UserError("cannot read the window's input: the X server has no XInput extension")
        d = self.display
        version = xinput.XIQueryVersion(display=d.display, opcode=d.display.get_extension_major(xinput.extname),
                                        major_version=2, minor_version=2)  # >= 2.1: raw events even during grabs
        if (version.major_version, version.minor_version) < (2, 1):
            raise UserError(f"cannot read the window's input: XInput {version.major_version}."
                            f"{version.minor_version} < 2.1")
        self.window = d.create_resource_object("window", window_id)
        self.window.change_attributes(event_mask=WINDOW_EVENTS)
        d.screen().root.xinput_select_events([(xinput.AllMasterDevices, xinput.RawButtonPressMask |
                                               xinput.RawButtonReleaseMask)])
        self.board, self.camera, self.on_camera = board, camera, on_camera
        self.offset_s = self._clock_offset_s()
        self.held, self.gesture_keys = set(), set()  # keycodes down; gesture modifiers down
        self.dragging, self.gesturing = False, False
        self.repeat = None  # keycode of an auto-repeat whose press is still to be dropped
        self.motion_t_ms, self.motion_seen = None, set()  # motion history read up to here; entries seen at that ms
        self.last_point = None
        pointer = self.window.query_pointer()  # where the pointer hovers (window px), None: not over the window
        self.hover_px = (pointer.win_x, pointer.win_y) if self._pointer_inside(pointer) else None
        self.queue = collections.deque()  # core events, appended by the thread
        self.closed = False  # the window is gone
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="robot_app-xcapture", daemon=True)
        self.thread.start()

    # ----- clocks --------------------------------------------------------------------------
    def _clock_offset_s(self) -> float:
        """Wall clock minus X server time, s, from a property change's PropertyNotify."""
        d = self.display
        probe = d.screen().root.create_window(0, 0, 1, 1, 0, X.CopyFromParent, X.InputOnly, X.CopyFromParent,
                                              event_mask=X.PropertyChangeMask)
        atom = d.intern_atom("ROBOT_APP_CLOCK")
        t0 = time.time()
        probe.change_property(atom, Xatom.STRING, 8, b"t")
        while True:
            ev = d.next_event()
            if ev.type == X.PropertyNotify and ev.window.id == probe.id:
                break
        t1 = time.time()
        probe.destroy()
        d.flush()
        return (t0 + t1) / 2 - ev.time / 1e3

    def epoch_of(self, t_s: float) -> float:
        """An event stamp (X server time, s) as wall-clock epoch s."""
        return t_s + self.offset_s

    # ----- the public side -----------------------------------------------------------------
    def set_camera(self, camera: dict) -> None:
        self.camera = camera

    def take(self) -> list:
        """``(stamp as epoch s, event)`` read since the last call, in time order."""
        events = []
        while self.queue:
            events.append(self.queue.popleft())
        return [(self.epoch_of(ev.t_s), ev) for ev in sorted(events, key=lambda ev: ev.t_s)]

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)
        self.display.close()

    # ----- the thread ----------------------------------------------------------------------
    def _run(self) -> None:
        fd = self.display.fileno()
        try:
            while not self._stop.is_set() and not self.closed:
                select.select([fd], [], [], SAMPLE_S if self.dragging else IDLE_WAIT_S)
                batch = self._drain()
                # an auto-repeat is a release and a press with one time stamp: never split them
                while batch and batch[-1].type == X.KeyRelease and select.select([fd], [], [], REPEAT_WAIT_S)[0]:
                    batch += self._drain()
                self._handle(batch)
                if self.dragging:
                    self._read_motion(None)
        except (xerror.XError, xerror.ConnectionClosedError, OSError):
            self.closed = True

    def _drain(self) -> list:
        return [self.display.next_event() for _ in range(self.display.pending_events())]

    def _emit(self, t_ms: int, event) -> None:
        self.queue.append(event)
        self.offset_s = min(self.offset_s, time.time() - t_ms / 1e3)  # an event never arrives before it happened

    def _handle(self, batch) -> None:
        for i, ev in enumerate(batch):
            if ev.type in (X.KeyPress, X.KeyRelease):
                self._key(ev, batch[i + 1] if i + 1 < len(batch) else None)
            elif ev.type in (X.MotionNotify, X.EnterNotify):
                self.hover_px = (ev.event_x, ev.event_y)
            elif ev.type == X.LeaveNotify and ev.mode == X.NotifyNormal:
                self.hover_px = None
            elif ev.type == X.FocusOut and ev.mode == X.NotifyNormal:
                self._release_all()
            elif ev.type == X.DestroyNotify:
                self.closed = True
            elif ev.type == ge.GenericEventCode and ev.evtype in (XI_RAW_PRESS, XI_RAW_RELEASE):
                _, t_ms, button = RAW_HEADER.unpack_from(ev.data, 0)
                self._button(ev.evtype == XI_RAW_PRESS, button, t_ms)

    def _key(self, ev, following) -> None:
        code, t_ms = ev.detail, ev.time
        keysym = self.display.keycode_to_keysym(code, 0)
        if ev.type == X.KeyRelease and following is not None and following.type == X.KeyPress and \
                following.detail == code and following.time == t_ms and code in self.held:
            self.repeat = code  # auto-repeat: this release and the press that follows are dropped
            return
        if ev.type == X.KeyPress and self.repeat == code:
            self.repeat = None
            return
        down = ev.type == X.KeyPress
        if down == (code in self.held):
            return  # a press of a held key or a release of a key not seen down
        (self.held.add if down else self.held.discard)(code)
        if keysym in GESTURE_KEYS:
            (self.gesture_keys.add if down else self.gesture_keys.discard)(keysym)
        elif keysym in CAMERA_HOME_KEYS:
            if down and self.on_camera is not None:
                self.on_camera("home")
        elif keysym in KEY_NAMES:
            self._emit(t_ms, core.KeyEvent(KEY_NAMES[keysym], "down" if down else "up", t_s=t_ms / 1e3))

    def _release_all(self) -> None:
        """The window lost the keyboard (FocusOut has no time): every key still down counts as released now."""
        t_ms = int((time.time() - self.offset_s) * 1e3)
        for code in sorted(self.held):
            keysym = self.display.keycode_to_keysym(code, 0)
            if keysym in KEY_NAMES:
                self._emit(t_ms, core.KeyEvent(KEY_NAMES[keysym], "up", t_s=t_ms / 1e3))
        self.held.clear()
        self.gesture_keys.clear()

    def _button(self, pressed: bool, button: int, t_ms: int) -> None:
        if button in WHEEL_BUTTONS:
            if pressed and self.on_camera is not None and self._pointer_inside():
                self.on_camera("moved")
            return
        if button != LEFT_BUTTON:
            return
        if pressed:
            if self.gesture_keys:
                self.gesturing = True
                return
            if self.hover_px is None:
                return  # not over the window
            point = self._board_point(*self.hover_px)
            # the drag's path: the motion history after the press (an entry at its very time can be stale:
            # a warped pointer's old place, measured)
            self.motion_t_ms, self.motion_seen = t_ms + 1, set()
            if point is not None and self.board.contains(np.asarray(point))[()]:
                self.dragging, self.last_point = True, point
                self._emit(t_ms, core.PointerEvent("down", point, t_s=t_ms / 1e3))
        elif self.gesturing:
            self.gesturing = False
            if self.on_camera is not None:
                self.on_camera("moved")
        elif self.dragging:
            self._read_motion(t_ms)
            self.dragging = False
            self._emit(t_ms, core.PointerEvent("up", self.last_point, t_s=t_ms / 1e3))

    def _pointer_inside(self, reply=None) -> bool:
        reply = reply or self.window.query_pointer()
        return bool(reply.same_screen) and 0 <= reply.win_x < self.camera["width"] and \
            0 <= reply.win_y < self.camera["height"]

    def _read_motion(self, until_ms) -> None:
        """Motion history since the last read (up to `until_ms`, or now): every new position
        becomes a ``move`` (None where it is off the board)."""
        stop = X.CurrentTime if until_ms is None else until_ms
        entries = self.window.get_motion_events(self.motion_t_ms, stop)
        seen = set()
        for e in entries:
            key = (e.time, e.x, e.y)
            if (e.x, e.y) == (0, 0) or (e.time == self.motion_t_ms and key in self.motion_seen):
                continue  # (0, 0) entries come with key and button events, not with motion (measured)
            seen.add(key)
            point = self._board_point(e.x, e.y)
            on_board = point is not None and self.board.contains(np.asarray(point))[()]
            self._emit(e.time, core.PointerEvent("move", point if on_board else None, t_s=e.time / 1e3))
            if on_board:
                self.last_point = point
        if entries:
            last = max(e.time for e in entries)
            self.motion_seen = {k for k in seen if k[0] == last} | (self.motion_seen if last == self.motion_t_ms
                                                                    else set())
            self.motion_t_ms = last

    def _board_point(self, x: float, y: float):
        c = self.camera
        point = ray_board_point(self.board, *pixel_ray(c["width"], c["height"], c["view"], c["projection"], x, y))
        return None if point is None else (float(point[0]), float(point[1]))
