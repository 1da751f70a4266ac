"""What input means, as pure functions shared by every front end (window, browser pad, studio).

Front ends only translate their events into `KeyEvent`, `PointerEvent` and `Command`, each
stamped with the time it happened on the front end's own clock (`t_s`; only differences
between a front end's stamps are used, so its clock need not agree with ours). This module
decides what they do: `decode_keys` turns one poll of key flags into events (a key pressed
and released between two polls is a ``"tap"``, never dropped), `teleop_step` moves the
virtual hand and emits episode actions, `episode_problem` says why an episode is not worth
saving and `take_feedback` what a saved one was like. Nothing here touches the simulator or
the clock: time enters as the tick length and the events' stamps.

Keys: arrows or W/A/S/D move the pen on the board (a tap nudges it one tick); SPACE starts
an episode and, pressed again, stops and saves it; X (or BACKSPACE, where the front end
reports it) discards the episode in progress; R redoes the last take (deletes the demo
this session saved last and starts again); Q or ESC quits, saving an episode in progress
as a partial.

Pen up / pen down (the pointer: mouse, touch, pen):

- Pointer down *places* the pen: the hand travels to the down point at `PLACE_SPEED_M_S`
  without recording, waits until the measured pen is there (`SETTLE_M`, at most
  `SETTLE_MAX_S`) and at least `PATH_BUFFER_S` after the down arrived, and the episode's
  first sample is taken there.
- The hand then follows the pointer's *path*: every point in order, replayed with the
  drawing's own timing (a replay clock in the front end's time base, advanced by the tick
  length). Where the drawing is faster than the cap `draw_speed_m_s`, the hand moves along
  the path at the cap and the replay clock slips by the time lost, so everything after
  keeps its timing, just later; nothing is skipped and nothing is sped up to catch up.
  Points that arrived late (the queue ran dry while the pen was down) are caught up on at
  up to the cap. A pause longer than `MAX_PAUSE_S` with the pen down is replayed as that.
- Pointer up ends the stroke once the queue is drawn and the pen has settled. With
  ``stroke_per_episode`` (the default) pointer down starts an episode and pointer up ends
  and saves it, like pen on paper; without it, Start/Stop frame the episode and the pointer
  only moves the pen (a stroke while no episode is on is not recorded). Stop waits for the
  queue to be drawn; Discard, Redo and Quit act at once.
- A pointer down during an episode started with Start / SPACE in which the pen has not yet
  moved `MIN_TRAVEL_M` drops the resting samples (action ``"rewind"``), so the take still
  begins at the down point. If the pen had already moved (keys), the episode must stay one
  continuous trajectory: the approach to the down point is drawn, and recorded, at the cap.
"""

from dataclasses import dataclass, replace

import numpy as np

from robot_app.errors import UserError

TELEOP_SPEED_M_S = 0.08  # hand speed for held keys, m/s
DRAW_SPEED_M_S = 0.3  # cap of the hand speed when it follows a pointer's path, m/s
PLACE_SPEED_M_S = 0.5  # hand speed while it places the pen at a pointer-down point (not recorded), m/s
BOARD_MARGIN_M = 0.02  # the hand stays this far inside the board edge, m
MIN_EPISODE_S = 0.3  # shorter episodes are not saved, s
INTERACTIVE_SOURCES = ("keyboard", "mouse", "browser")  # record sources where a person moves the hand live
MIN_TRAVEL_M = 0.005  # episodes whose pen never got this far from its start are not saved, m
SETTLE_M = 0.5e-3  # the pen counts as placed / arrived when the measured pen is this close to the hand, m
SETTLE_MAX_S = 0.4  # ... or after this long waiting for it, s
PATH_BUFFER_S = 0.25  # a stroke's replay starts at least this long after its pointer down arrived (jitter buffer), s
MAX_PAUSE_S = 2.0  # a longer pause with the pen down is replayed as this long, s
HOLD_GAP_S = 0.05  # two path points further apart in time: the pointer stood at the first until just before the second, s
COALESCE_M = 0.1e-3  # a path point this close to the previous queued one (and soon after it) is merged into it, m
MAX_PATH_POINTS = 20000  # queued path points beyond this are dropped, and counted (`TeleopState.dropped`)
STILL_M_S = 0.01  # feedback: a sample slower than this is standing still, m/s
AT_CAP_FRACTION = 0.95  # feedback: a sample at least this fraction of the cap is at the speed cap
WARN_FRACTION = 0.2  # feedback: warn when still, or at the cap, for more than this fraction of the take

# Key flags of one poll, as PyBullet's getKeyboardEvents reports them (the web pad uses the same).
KEY_IS_DOWN, KEY_WAS_TRIGGERED, KEY_WAS_RELEASED = 1, 2, 4

MOVE_KEYS = {"left": (-1.0, 0.0), "a": (-1.0, 0.0), "right": (1.0, 0.0), "d": (1.0, 0.0),
             "up": (0.0, 1.0), "w": (0.0, 1.0), "down": (0.0, -1.0), "s": (0.0, -1.0)}
COMMAND_KEYS = {"space": "toggle", "x": "discard", "backspace": "discard", "r": "redo", "q": "quit",
                "escape": "quit"}
COMMANDS = ("start", "stop", "discard", "redo", "partial", "quit")
HELP_TEXT = "arrows/WASD or draw: move pen | SPACE: start/stop | X: discard | R: redo | Q: quit"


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
    a camera gesture (Ctrl/Alt held, wheel), which never moves the pen; `t_s` is when it
    happened on the front end's clock, s (None: when it reached the core). Stamps should
    come from the device (a browser's ``event.timeStamp``, an X event's time), so that the
    path is replayed with the drawing's timing whatever the delivery delays.
    """

    kind: str
    p_board_m: tuple = None
    gesture: bool = False
    t_s: float = None


@dataclass(frozen=True)
class Command:
    """A button or window action, one of `COMMANDS` (``"quit"`` when a window is closed too)."""

    name: str


@dataclass(frozen=True)
class TeleopConfig:
    """How input moves the hand."""

    board_size_m: tuple  # (width, height) of the board, m
    teleop_speed_m_s: float = TELEOP_SPEED_M_S  # hand speed for held keys, m/s
    draw_speed_m_s: float = DRAW_SPEED_M_S  # hand speed cap when it follows a pointer's path, m/s
    place_speed_m_s: float = PLACE_SPEED_M_S  # hand speed while it places the pen (not recorded), m/s
    margin_m: float = BOARD_MARGIN_M  # the hand stays this far inside the board edge, m
    stroke_per_episode: bool = True  # pointer down starts an episode, pointer up ends and saves it

    def __post_init__(self):
        size = np.asarray(self.board_size_m, dtype=float)
        if size.shape != (2,) or not np.all(size > 2 * self.margin_m):
            raise UserError(f"board size {self.board_size_m} m: needs two sides longer than twice the "
                            f"{self.margin_m:g} m margin")
        for name in ("teleop_speed_m_s", "draw_speed_m_s", "place_speed_m_s"):
            if not 0.001 <= getattr(self, name) <= 2.0:
                raise UserError(f"{name} {getattr(self, name):g} outside 0.001..2 m/s")

    @property
    def half_extent_m(self) -> np.ndarray:
        """Where the hand may go: |u|, |v| up to this, (2,) m."""
        return np.asarray(self.board_size_m, dtype=float) / 2 - self.margin_m


@dataclass(frozen=True)
class Stroke:
    """One pen-down .. pen-up pointer path, queued for the hand.

    Times are on the front end's clock, less `shift_s` (long pauses shortened).
    """

    prev: np.ndarray  # the path point the hand passed last, [t_s, u_m, v_m]; the down point at first
    points: np.ndarray  # path points not reached yet, in order, (N, 3) [t_s, u_m, v_m]
    phase: str = "new"  # "new" (queued), "placing", "drawing", "settling"
    clock_s: float = 0.0  # replay clock (front-end time base) while drawing, s
    waited_s: float = 0.0  # time spent in the placing / settling phase, s
    settle_s: float = 0.0  # time the hand has been at the down point while placing, s
    lifted: bool = False  # the pointer came up (its last point is queued)
    shift_s: float = 0.0  # pauses cut so far, s

    @property
    def last(self) -> np.ndarray:
        """The newest path point, [t_s, u_m, v_m]."""
        return self.points[-1] if len(self.points) else self.prev


@dataclass(frozen=True)
class TeleopState:
    """Hand and episode state between ticks."""

    hand_board_m: np.ndarray  # where the virtual hand is, (2,) m
    held: frozenset = frozenset()  # movement keys currently down
    recording: bool = False  # an episode is in progress (its samples are taken while `sampling`)
    done: bool = False  # the session is over
    strokes: tuple = ()  # pointer strokes to draw, in order; the first one is being drawn
    ignore_pointer: bool = False  # the pointer is still down after Stop/Discard/Redo: its moves are ignored
    stop_pending: bool = False  # Stop was asked while strokes were queued: stop once they are drawn
    clock_s: float = 0.0  # session time (sum of ticks), stamps events that carry no time, s
    origin_m: np.ndarray = None  # where the episode's pen started, (2,) m
    moved: bool = False  # the episode's hand got further than MIN_TRAVEL_M from `origin_m`
    inputs: frozenset = frozenset()  # what moved the hand in this episode: "keyboard", "pointer"
    dropped: int = 0  # path points dropped because the queue was full (MAX_PATH_POINTS), session total
    via_board_m: tuple = ()  # path points the hand went through in the last tick, in order, before its end point

    @property
    def placing(self) -> bool:
        """The hand is taking the pen to a pointer-down point (nothing is recorded meanwhile)."""
        return bool(self.strokes) and self.strokes[0].phase in ("new", "placing")

    @property
    def sampling(self) -> bool:
        """Samples are taken this tick: an episode is on and the pen is not being placed."""
        return self.recording and not self.placing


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


def apply_command(name: str, recording: bool, stroke_per_episode: bool = True) -> tuple:
    """Episode actions of one command given whether an episode is in progress.

    Returns ``(actions, recording, done)``: ``start`` only when idle; ``stop``, ``discard``
    and ``partial`` (keep what was captured, e.g. the page went away) only while recording;
    ``redo`` always (the session deletes the demo it saved last), after a ``discard`` of the
    episode in progress, and followed by a ``start`` unless strokes frame the episodes (then
    the next stroke is the new take); ``quit`` always ends the session and turns an episode
    in progress into a ``partial``.
    """
    if name == "start" and not recording:
        return ("start",), True, False
    if name in ("stop", "discard", "partial") and recording:
        return (name,), False, False
    if name == "redo":
        again = () if stroke_per_episode else ("start",)
        return (("discard",) if recording else ()) + ("redo",) + again, not stroke_per_episode, False
    if name == "quit":
        return (("partial",) if recording else ()) + ("quit",), False, True
    return (), recording, False


def _open_stroke(strokes):
    """The last stroke if its pointer is still down, else None."""
    return strokes[-1] if strokes and not strokes[-1].lifted else None


def _append_points(stroke: Stroke, new: list, dropped: int) -> tuple:
    """Queue pointer samples ``[(t_s, (u, v)), ...]`` on `stroke`; returns ``(stroke, dropped)``.

    A pause longer than `MAX_PAUSE_S` is cut to it (later stamps shift); a gap longer than
    `HOLD_GAP_S` means the pointer stood still until just before the next sample; a sample
    within `COALESCE_M` of the previous queued one, less than `HOLD_GAP_S` after it, merges
    into it. Beyond `MAX_PATH_POINTS` queued points, samples are dropped and counted.
    """
    rows, shift = [], stroke.shift_s
    last = stroke.last
    for t_s, p in new:
        t = float(t_s) - shift if np.isfinite(t_s) else last[0]
        t = max(t, last[0])
        if t - last[0] > MAX_PAUSE_S:
            shift += t - last[0] - MAX_PAUSE_S
            t = last[0] + MAX_PAUSE_S
        point = np.array([t, *p])
        gap = t - last[0]
        if np.linalg.norm(point[1:] - last[1:]) < COALESCE_M and gap < HOLD_GAP_S:
            continue
        if gap > HOLD_GAP_S:
            rows.append(np.array([t - HOLD_GAP_S, *last[1:]]))
        rows.append(point)
        last = point
    room = max(0, MAX_PATH_POINTS - len(stroke.points))
    dropped += max(0, len(rows) - room)
    rows = rows[:room]
    if not rows:
        return replace(stroke, shift_s=shift), dropped
    return replace(stroke, points=np.vstack([stroke.points, np.array(rows)]), shift_s=shift), dropped


class _Tick:
    """The mutable working copy of a state during one `teleop_step`."""

    def __init__(self, state: TeleopState, config: TeleopConfig):
        self.cfg, self.half = config, config.half_extent_m
        self.held, self.recording, self.done = set(state.held), state.recording, state.done
        self.strokes, self.ignore, self.stop_pending = list(state.strokes), state.ignore_pointer, state.stop_pending
        self.hand, self.clock = np.asarray(state.hand_board_m, dtype=float), state.clock_s
        self.origin, self.moved, self.inputs = state.origin_m, state.moved, set(state.inputs)
        self.dropped = state.dropped
        self.actions, self.nudge, self.via = [], np.zeros(2), []
        self.pending = []  # (t_s, (u, v)) samples for the open stroke, appended in one go

    # ----- input --------------------------------------------------------------------------
    def command(self, name: str) -> None:
        if self.done:
            return
        if name == "stop" and self.recording and self.strokes:
            self._flush()
            self.stop_pending = True
            self._lift(ignore_rest=True)
            return
        was_recording = self.recording
        new, self.recording, self.done = apply_command(name, self.recording, self.cfg.stroke_per_episode)
        self.actions.extend(new)
        if name in ("discard", "partial", "quit", "redo") and (was_recording or name == "redo"):
            self._flush()
            self._lift(ignore_rest=True)
            self.strokes, self.stop_pending = [], False
        if "start" in new:
            self._begin_episode()

    def _begin_episode(self) -> None:
        self.origin, self.moved, self.inputs = self.hand.copy(), False, set()

    def _lift(self, ignore_rest: bool) -> None:
        open_stroke = _open_stroke(self.strokes)
        if open_stroke is not None:
            self.strokes[-1] = replace(open_stroke, lifted=True)
            self.ignore = self.ignore or ignore_rest

    def _flush(self) -> None:
        if self.pending:
            open_stroke = _open_stroke(self.strokes)
            if open_stroke is not None:
                self.strokes[-1], self.dropped = _append_points(open_stroke, self.pending, self.dropped)
            self.pending = []

    def pointer(self, ev: PointerEvent) -> None:
        if ev.gesture:
            return
        t = self.clock if ev.t_s is None else float(ev.t_s)
        p = None if ev.p_board_m is None else np.clip(np.asarray(ev.p_board_m, dtype=float), -self.half, self.half)
        if ev.kind == "down":
            self._flush()
            self._lift(ignore_rest=False)  # a down without an up before it: that stroke ended
            self.ignore = False
            if p is not None and not self.done:
                t = t if np.isfinite(t) else self.clock
                self.strokes.append(Stroke(prev=np.array([t, *p]), points=np.zeros((0, 3))))
        elif self.ignore:
            self.ignore = ev.kind != "up"
        elif _open_stroke(self.strokes) is not None:
            if p is not None:
                self.pending.append((t, p))
            if ev.kind == "up":
                self._flush()
                self._lift(ignore_rest=False)

    def key(self, ev: KeyEvent) -> None:
        if ev.key in MOVE_KEYS:
            if ev.kind == "down":
                self.held.add(ev.key)
            elif ev.kind == "up":
                self.held.discard(ev.key)
            else:
                self.nudge += MOVE_KEYS[ev.key]
        name = _command_of_key(ev, self.recording)
        if name is not None:
            self.command(name)

    # ----- motion -------------------------------------------------------------------------
    def move(self, dt_s: float, pen_m) -> None:
        self._flush()
        if self.strokes:
            self._follow(dt_s, pen_m)
        else:
            direction = np.sum([MOVE_KEYS[k] for k in self.held], axis=0) if self.held else np.zeros(2)
            step = (_unit(direction) + _unit(self.nudge)) * self.cfg.teleop_speed_m_s * dt_s
            if np.any(step) and self.recording:
                self.inputs.add("keyboard")
            self.hand = np.clip(self.hand + step, -self.half, self.half)
        if self.recording and self.origin is not None and np.linalg.norm(self.hand - self.origin) > MIN_TRAVEL_M:
            self.moved = True
        self.clock += dt_s

    def _settled(self, pen_m) -> bool:
        return pen_m is None or np.linalg.norm(np.asarray(pen_m, dtype=float) - self.hand) <= SETTLE_M

    def _follow(self, dt_s: float, pen_m) -> None:
        s = self.strokes[0]
        if s.phase == "new":
            s = self._activate(s)
        if s.phase == "placing":
            there_before = np.array_equal(self.hand, s.prev[1:])
            self.hand = _toward(self.hand, s.prev[1:], self.cfg.place_speed_m_s * dt_s)
            s = replace(s, waited_s=s.waited_s + dt_s, settle_s=s.settle_s + dt_s if there_before else 0.0)
            settled = there_before and (self._settled(pen_m) or s.settle_s >= SETTLE_MAX_S)
            if settled and s.waited_s >= PATH_BUFFER_S:
                s = replace(s, phase="drawing", clock_s=s.prev[0], waited_s=0.0)
                if self.recording:
                    self.origin, self.moved = self.hand.copy(), False  # the take begins here
        elif s.phase == "drawing":
            s = self._draw(s, dt_s)
            if s.lifted and not len(s.points):
                s = replace(s, phase="settling", waited_s=0.0)
        elif s.phase == "settling":
            s = replace(s, waited_s=s.waited_s + dt_s)
            if self._settled(pen_m) or s.waited_s >= SETTLE_MAX_S:
                self._finish_stroke()
                return
        self.strokes[0] = s

    def _activate(self, s: Stroke) -> Stroke:
        """A stroke's turn: place the pen (starting an episode, or rewinding a resting one), or draw on."""
        if not self.recording:
            if self.cfg.stroke_per_episode and not self.done:
                self.recording = True
                self.actions.append("start")
                self._begin_episode()
        elif self.moved:  # one continuous take: draw the approach too
            return replace(s, prev=np.array([s.prev[0], *self.hand]), points=np.vstack([s.prev, s.points]),
                           phase="drawing", clock_s=s.prev[0])
        else:
            self.actions.append("rewind")
        return replace(s, phase="placing")

    def _draw(self, s: Stroke, dt_s: float) -> Stroke:
        """Advance the hand along the queued path by one tick of the replay clock, at most at the cap."""
        clock, budget = s.clock_s + dt_s, self.cfg.draw_speed_m_s * dt_s
        prev, points, pos, k = s.prev, s.points, self.hand, 0
        capped = False
        while k < len(points):
            nxt = points[k]
            if nxt[0] <= clock:
                goal = nxt[1:]
            else:  # the point lies ahead of the replay clock: go where the path is at that time
                f = (clock - prev[0]) / (nxt[0] - prev[0])
                goal = prev[1:] + f * (nxt[1:] - prev[1:])
            d = float(np.linalg.norm(goal - pos))
            if d > budget:
                pos = pos + (goal - pos) * (budget / d)
                capped = True
                break
            budget -= d
            pos = goal
            if nxt[0] > clock:
                break
            prev, k = nxt, k + 1
            self.via.append(tuple(pos))
        if capped and k < len(points):  # the replay clock slips to where the hand is on the path
            seg = points[k][1:] - prev[1:]
            L2 = float(seg @ seg)
            f = float(np.clip((pos - prev[1:]) @ seg / L2, 0.0, 1.0)) if L2 > 0 else 1.0
            clock = min(clock, prev[0] + f * (points[k][0] - prev[0]))
        if self.recording and np.any(pos != self.hand):
            self.inputs.add("pointer")
        self.hand = pos
        return replace(s, prev=prev, points=points[k:], clock_s=clock)

    def _finish_stroke(self) -> None:
        self.strokes.pop(0)
        last_of_take = self.cfg.stroke_per_episode or (self.stop_pending and not self.strokes)
        if self.recording and last_of_take and not self.done:
            self.recording, self.stop_pending = False, False
            self.actions.append("stop")

    def state(self) -> TeleopState:
        return TeleopState(self.hand, frozenset(self.held), self.recording, self.done, tuple(self.strokes),
                           self.ignore, self.stop_pending, self.clock, self.origin, self.moved,
                           frozenset(self.inputs), self.dropped,
                           tuple(v for v in self.via if v != tuple(self.hand)))


def teleop_step(state: TeleopState, events, dt_s: float, config: TeleopConfig, pen_board_m=None):
    """Apply one tick of input; returns ``(new state, actions)``.

    Parameters
    ----------
    state : TeleopState
    events : iterable of KeyEvent, PointerEvent, Command
        In arrival order.
    dt_s : float
        Tick length, s: held keys move the hand by ``teleop_speed_m_s * dt_s``, a tap nudges
        it one tick; a pointer stroke is placed and drawn as the module docstring says.
    config : TeleopConfig
    pen_board_m : array (2,), optional
        The measured pen now, m: placing and the end of a stroke wait until it has reached
        the hand (`SETTLE_M`, at most `SETTLE_MAX_S`). None: the pen counts as where the hand is.

    Returns
    -------
    state : TeleopState
    actions : tuple of str
        In order: ``"start"``, ``"stop"``, ``"discard"``, ``"partial"``, ``"quit"``,
        ``"redo"`` (delete the session's last saved demo), ``"rewind"`` (drop the samples of
        the episode in progress: the pen had not moved, and is now being placed).
    """
    tick = _Tick(state, config)
    for ev in events:
        if isinstance(ev, KeyEvent):
            tick.key(ev)
        elif isinstance(ev, PointerEvent):
            tick.pointer(ev)
        elif isinstance(ev, Command):
            tick.command(ev.name)
    tick.move(dt_s, pen_board_m)
    if not tick.recording and not tick.strokes:
        tick.stop_pending = False
    if tick.done:
        tick.strokes = []
    return tick.state(), tuple(tick.actions)


def _unit(v) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.zeros(2)


def _toward(p, goal, step: float) -> np.ndarray:
    delta = np.asarray(goal, dtype=float) - p
    dist = float(np.linalg.norm(delta))
    return p + delta * (step / dist) if dist > step else np.asarray(goal, dtype=float).copy()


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
    if len(t) == 0:
        return "nothing captured"
    travel = float(np.max(np.linalg.norm(p - p[0], axis=1)))
    if travel < min_travel_m:
        return f"the pen moved only {travel * 1e3:.1f} mm (< {min_travel_m * 1e3:g} mm)"
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    if duration < min_duration_s:
        return f"too short ({duration:.2f} s < {min_duration_s:g} s)"
    return None


def take_feedback(t_s, p_board_m, cap_m_s: float = DRAW_SPEED_M_S) -> dict:
    """What a take was like: duration, path length, peak speed, and warnings.

    Parameters
    ----------
    t_s : array (K,)
        Sample times, s.
    p_board_m : array (K, 2)
        Measured pen positions, m.
    cap_m_s : float
        The hand's speed cap, m/s.

    Returns
    -------
    dict
        ``duration_s``, ``path_length_m``, ``peak_speed_m_s``, ``still_fraction`` (time at
        under `STILL_M_S`), ``at_cap_fraction`` (time at `AT_CAP_FRACTION` of the cap or
        more), ``warnings`` (list of str: either fraction over `WARN_FRACTION`).
    """
    t, p = np.asarray(t_s, dtype=float), np.asarray(p_board_m, dtype=float).reshape(-1, 2)
    step_m = np.linalg.norm(np.diff(p, axis=0), axis=1)
    dt = np.diff(t)
    speed = np.divide(step_m, dt, out=np.zeros_like(step_m), where=dt > 0)
    total = float(dt.sum())
    still = float(dt[speed < STILL_M_S].sum() / total) if total > 0 else 1.0
    capped = float(dt[speed >= AT_CAP_FRACTION * cap_m_s].sum() / total) if total > 0 else 0.0
    warnings = []
    if still > WARN_FRACTION:
        warnings.append(f"stood still {still:.0%} of the time")
    if capped > WARN_FRACTION:
        warnings.append(f"at the speed cap ({cap_m_s:g} m/s) {capped:.0%} of the time: drawn slower than you drew")
    return {"duration_s": total, "path_length_m": float(step_m.sum()),
            "peak_speed_m_s": float(speed.max()) if len(speed) else 0.0, "still_fraction": still,
            "at_cap_fraction": capped, "warnings": warnings}


def feedback_line(fb: dict) -> str:
    """`take_feedback` as one line: ``2.1 s, 412 mm, peak 0.30 m/s; warning: ...``."""
    line = f"{fb['duration_s']:.1f} s, {fb['path_length_m'] * 1e3:.0f} mm, peak {fb['peak_speed_m_s']:.2f} m/s"
    return line + "".join(f"; warning: {w}" for w in fb["warnings"])
