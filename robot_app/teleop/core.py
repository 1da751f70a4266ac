"""What input means, as pure functions shared by every front end (window keys and mouse, browser pad).

Front ends only translate their events into `KeyEvent`, `PointerEvent` and `Command`; this
module decides what they do: `decode_keys` turns one poll of key flags into events (a key
pressed and released between two polls is a ``"tap"``, never dropped), `teleop_step` moves
the virtual hand and emits episode actions, `episode_problem` says why an episode is not
worth saving. Nothing here touches the simulator or the clock.

Keys: arrows or W/A/S/D move the pen on the board (a tap nudges it one tick); SPACE starts
an episode and, pressed again, stops and saves it; X (or BACKSPACE, where the front end
reports it) discards the episode in progress; Q or ESC quits, saving an episode in progress
as a partial.
"""

from dataclasses import dataclass

import numpy as np

TELEOP_SPEED_M_S = 0.08  # hand speed for held keys, m/s
DRAW_SPEED_M_S = 0.3  # cap of the hand speed when it follows a pointer, m/s
BOARD_MARGIN_M = 0.02  # the hand stays this far inside the board edge, m
MIN_EPISODE_S = 0.3  # shorter episodes are not saved, s
INTERACTIVE_SOURCES = ("keyboard", "mouse", "browser")  # record sources where a person moves the hand live
MIN_TRAVEL_M = 0.005  # episodes whose pen never got this far from its start are not saved, m

# Key flags of one poll, as PyBullet's getKeyboardEvents reports them (the web pad uses the same).
KEY_IS_DOWN, KEY_WAS_TRIGGERED, KEY_WAS_RELEASED = 1, 2, 4

MOVE_KEYS = {"left": (-1.0, 0.0), "a": (-1.0, 0.0), "right": (1.0, 0.0), "d": (1.0, 0.0),
             "up": (0.0, 1.0), "w": (0.0, 1.0), "down": (0.0, -1.0), "s": (0.0, -1.0)}
COMMAND_KEYS = {"space": "toggle", "x": "discard", "backspace": "discard", "q": "quit", "escape": "quit"}
HELP_TEXT = "arrows/WASD or drag on the board: move pen | SPACE: start/stop | X: discard | Q: quit"


@dataclass(frozen=True)
class KeyEvent:
    """A key went ``"down"``, came ``"up"``, or was pressed and released within one poll (``"tap"``).

    `t_s`: when, on the front end's clock, s (None: when it reached the core).
    """

    key: str
    kind: str
    t_s: float = None


@dataclass(frozen=True)
class PointerEvent:
    """Left button / touch / pen ``"down"``, ``"move"`` or ``"up"`` at a board point.

    `p_board_m` is (u, v) in m, or None where the pointer is off the board; `gesture` marks
    a camera gesture (Ctrl/Alt held, wheel), which never moves the pen.
    """

    kind: str
    p_board_m: tuple = None
    gesture: bool = False
    t_s: float = None


@dataclass(frozen=True)
class Command:
    """A button or window action: ``"start"``, ``"stop"``, ``"discard"``, ``"partial"`` or ``"quit"`` (window closed too)."""

    name: str


@dataclass(frozen=True)
class TeleopState:
    """Hand and episode state between ticks."""

    hand_board_m: np.ndarray  # where the virtual hand is, (2,) m
    held: frozenset = frozenset()  # movement keys currently down
    drag_target_m: np.ndarray = None  # pointer target while a drag is on, (2,) m; None: no drag
    recording: bool = False  # an episode is in progress
    done: bool = False  # the session is over


def decode_keys(flags_by_key: dict, held_before) -> list:
    """One poll of key flags -> key events.

    Parameters
    ----------
    flags_by_key : dict str -> int
        Key name -> bitwise OR of `KEY_IS_DOWN`, `KEY_WAS_TRIGGERED`, `KEY_WAS_RELEASED`
        since the last poll.
    held_before : set of str
        Keys that were down after the previous poll (a trigger of one of them is the
        display's auto-repeat, not a new press).

    Returns
    -------
    list of KeyEvent
        ``"tap"`` for a press and release inside the poll (PyBullet then reports
        ``KEY_WAS_RELEASED``, with or without ``KEY_WAS_TRIGGERED``), ``"down"`` for a new
        press that is still held, ``"up"`` for a release. A held key missing from a poll
        counts as released.
    """
    events = []
    # PyBullet gives no order within a poll: quit keys go last, so "stop, then quit" typed
    # quickly saves the episode instead of keeping it as a partial
    for key in sorted(set(flags_by_key) | set(held_before), key=lambda k: (COMMAND_KEYS.get(k) == "quit", k)):
        flags = flags_by_key.get(key, 0)
        down_now, released = bool(flags & KEY_IS_DOWN), bool(flags & KEY_WAS_RELEASED)
        if key in held_before:
            if not down_now:
                events.append(KeyEvent(key, "up"))
        elif down_now:
            events.append(KeyEvent(key, "down"))
        elif released:  # pressed and released since the last poll (the trigger flag may be gone)
            events.append(KeyEvent(key, "tap"))
    return events


def _command_of_key(event: KeyEvent, recording: bool):
    name = COMMAND_KEYS.get(event.key)
    if name is None or event.kind == "up":
        return None
    if name == "toggle":
        return "stop" if recording else "start"
    return name


def apply_command(name: str, recording: bool) -> tuple:
    """Episode actions of one command given whether an episode is in progress.

    Returns ``(actions, recording, done)``: ``start`` only when idle; ``stop``, ``discard``
    and ``partial`` (keep what was captured, e.g. the page went away) only while recording;
    ``quit`` always ends the session and turns an episode in progress into a ``partial``.
    """
    if name == "start" and not recording:
        return ("start",), True, False
    if name in ("stop", "discard", "partial") and recording:
        return (name,), False, False
    if name == "quit":
        return (("partial",) if recording else ()) + ("quit",), False, True
    return (), recording, False


def _pointer_target(event: PointerEvent, target):
    if event.kind == "up":
        return None
    if event.gesture or event.p_board_m is None:
        return target  # a camera gesture or a point off the board: the drag (if any) stays where it was
    if event.kind == "down" or target is not None:
        return np.asarray(event.p_board_m, dtype=float)
    return None


def teleop_step(state: TeleopState, events, dt_s: float, board_size_m, speed_m_s: float = TELEOP_SPEED_M_S,
                draw_speed_m_s: float = DRAW_SPEED_M_S, margin_m: float = BOARD_MARGIN_M):
    """Apply one tick of input; returns ``(new state, actions)``.

    Parameters
    ----------
    state : TeleopState
    events : iterable of KeyEvent, PointerEvent, Command
        In arrival order.
    dt_s : float
        Tick length, s: held keys move the hand by ``speed_m_s * dt_s``; a drag moves it
        toward the pointer by at most ``draw_speed_m_s * dt_s``; a tap nudges one tick.
    board_size_m : array (2,)
        The hand is kept within the board less `margin_m`.

    Returns
    -------
    state : TeleopState
    actions : tuple of str
        ``"start"``, ``"stop"``, ``"discard"``, ``"partial"``, ``"quit"`` in order.
    """
    held, target, recording, done = set(state.held), state.drag_target_m, state.recording, state.done
    actions, nudge = [], np.zeros(2)
    for ev in events:
        name = None
        if isinstance(ev, KeyEvent):
            if ev.key in MOVE_KEYS:
                if ev.kind == "down":
                    held.add(ev.key)
                elif ev.kind == "up":
                    held.discard(ev.key)
                else:
                    nudge += MOVE_KEYS[ev.key]
            name = _command_of_key(ev, recording)
        elif isinstance(ev, PointerEvent):
            target = _pointer_target(ev, target)
        elif isinstance(ev, Command):
            name = ev.name
        if name is not None and not done:
            new, recording, done = apply_command(name, recording)
            actions.extend(new)
    hand = _move_hand(state.hand_board_m, held, nudge, target, dt_s, speed_m_s, draw_speed_m_s)
    half = np.asarray(board_size_m, dtype=float) / 2 - margin_m
    hand = np.clip(hand, -half, half)
    return TeleopState(hand, frozenset(held), target, recording, done), tuple(actions)


def _unit(v) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.zeros(2)


def _move_hand(hand, held, nudge, target, dt_s, speed_m_s, draw_speed_m_s) -> np.ndarray:
    if target is not None:
        delta = target - hand
        step = draw_speed_m_s * dt_s
        dist = np.linalg.norm(delta)
        return hand + (delta * step / dist if dist > step else delta)
    direction = np.sum([MOVE_KEYS[k] for k in held], axis=0) if held else np.zeros(2)
    return hand + (_unit(direction) + _unit(nudge)) * speed_m_s * dt_s


def episode_problem(t_s, p_board_m, min_duration_s: float = MIN_EPISODE_S,
                    min_travel_m: float = MIN_TRAVEL_M):
    """Why an episode is not worth saving, or None if it is.

    Parameters
    ----------
    t_s : array (K,)
        Sample times, s.
    p_board_m : array (K, 2)
        Measured pen positions on the board, m.
    """
    t, p = np.asarray(t_s, dtype=float), np.asarray(p_board_m, dtype=float).reshape(-1, 2)
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    if duration < min_duration_s:
        return f"too short ({duration:.2f} s < {min_duration_s:g} s)"
    travel = float(np.max(np.linalg.norm(p - p[0], axis=1)))
    if travel < min_travel_m:
        return f"the pen moved only {travel * 1e3:.1f} mm (< {min_travel_m * 1e3:g} mm)"
    return None
