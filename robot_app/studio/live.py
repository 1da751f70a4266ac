"""A learned field executed live on the simulated arm: the executor's controller, paced to the wall clock.

`LiveExecutor` is `robot_app.sim.executor.Executor` (the controller, servo, phases and log of
``execute``) with three additions: every control tick waits for the wall clock (`Pacer`), the
front end gets a `LiveView` at the display rate, and a person may grab the pen during the
field phase (`Hand`): the arm goes compliant and the virtual hand pulls the pen towards the
pointer at up to `HAND_SPEED_M_S`, every tick logged as a push; on release the field takes
over from where the pen was let go.
"""

import threading
import time

import numpy as np

from robot_app.sim.executor import FIELD, PUSH, Executor, Push
from robot_app.sim.review import INK_CONTACT_M
from robot_app.teleop.core import BOARD_MARGIN_M
from robot_app.teleop.realtime import LiveView

HAND_SPEED_M_S = 0.2  # a pushing hand follows the pointer at up to this speed, m/s ...
HAND_ACCEL_M_S2 = 2.0  # ... speeding up and slowing down at up to this (0.3 m/s from a standstill ran a joint 3 % over its limit), m/s^2
MAX_LAG_S = 0.2  # further behind the wall clock than this, a loop drops the backlog (counted), s


def thread_run_delay_s() -> float:
    """Time the calling thread has spent runnable but waiting for a CPU (Linux schedstat), s; NaN elsewhere.

    The difference over a tick is how long other programs kept the loop off the CPU, which a
    loaded machine inflates and the loop cannot help.
    """
    try:
        with open("/proc/thread-self/schedstat") as f:
            return int(f.read().split()[1]) * 1e-9
    except (OSError, ValueError, IndexError):
        return float("nan")


class TickStamps:
    """Per tick of a loop: when it was stamped (epoch s), and since the previous stamp the loop
    thread's CPU time and its wait for a CPU (s)."""

    def __init__(self):
        self.epoch_s, self.cpu_s, self.delay_s = [], [], []
        self._last = None

    def stamp(self) -> None:
        now = (time.time(), time.thread_time(), thread_run_delay_s())
        if self._last is not None:
            self.epoch_s.append(now[0])
            self.cpu_s.append(now[1] - self._last[1])
            self.delay_s.append(now[2] - self._last[2])
        self._last = now

    def as_dict(self) -> dict:
        return {"epoch_s": self.epoch_s, "cpu_s": self.cpu_s, "delay_s": self.delay_s}


class Pacer:
    """Keeps a loop of fixed ticks on the wall clock and stamps every tick.

    Parameters
    ----------
    tick_s : float
        Simulated time per tick, s.
    clock, sleep : callables
        Wall clock (s) and sleep (s).
    """

    def __init__(self, tick_s: float, max_lag_s: float = MAX_LAG_S, clock=time.perf_counter, sleep=time.sleep):
        self.tick_s, self.max_lag_s, self.clock, self.sleep = float(tick_s), float(max_lag_s), clock, sleep
        self.ticks, self.overruns = 0, 0
        self.wall0 = None
        self.stamps = TickStamps()
        self.stamps.stamp()

    def wait(self) -> None:
        """End of one tick's work: stamp it, then sleep until the wall clock reaches its end."""
        now = self.clock()
        if self.wall0 is None:
            self.wall0 = now
        self.stamps.stamp()
        self.ticks += 1
        target = self.wall0 + self.ticks * self.tick_s
        if now - target > self.max_lag_s:
            self.wall0 += now - target  # the machine could not keep up: drop the backlog
            self.overruns += 1
        elif target > now:
            self.sleep(target - now)


class Hand:
    """Where a person's pointer holds the pen, shared between the page's thread and the loop."""

    def __init__(self):
        self._lock = threading.Lock()
        self._target = None

    def set(self, p_board_m) -> None:
        """The pointer is down at board point (2,) m, or None: released."""
        with self._lock:
            self._target = None if p_board_m is None else np.asarray(p_board_m, dtype=float)

    def target(self):
        with self._lock:
            return self._target


class StopExecution(Exception):
    """The person stopped the execution (a new click, a mode switch, quitting)."""


def hand_step(p, v, target, dt_s: float, max_speed: float, max_accel: float) -> tuple:
    """One tick of a hand moving towards `target`: speed and acceleration capped, arriving at rest.

    Parameters
    ----------
    p, v : array (2,)
        Hand position (m) and velocity (m/s) now.
    target : array (2,)
        Where the pointer is, m.

    Returns
    -------
    p, v : array (2,)
        After `dt_s`: the velocity turns towards the speed that still stops at the target
        (``sqrt(2 a d)``, at most `max_speed`) by at most ``max_accel dt_s``.
    """
    delta = np.asarray(target, dtype=float) - p
    dist = float(np.linalg.norm(delta))
    if dist < 1e-9:
        return np.asarray(target, dtype=float), np.zeros(2)
    want = delta / dist * min(max_speed, np.sqrt(2.0 * max_accel * dist), dist / dt_s)
    dv = want - v
    n = float(np.linalg.norm(dv))
    v = v + (dv * (max_accel * dt_s / n) if n > max_accel * dt_s else dv)
    return p + v * dt_s, v


class LiveExecutor(Executor):
    """`Executor` paced to the wall clock, showing itself, pushed by a person's hand.

    Parameters
    ----------
    scene, kin, board, field, config
        As for `Executor`.
    hand : Hand
        The pointer while a person holds the pen (field phase only).
    show : callable (LiveView)
        Receives the live view at `display_hz`.
    run_id : int
        The views' ``episode_id`` (the page starts a new ink layer when it changes).
    stop : threading.Event
        Set to stop the execution at the next tick (`StopExecution`).
    """

    def __init__(self, scene, kin, board, field, config, hand: Hand, show, run_id: int, stop: threading.Event,
                 display_hz: float = 30.0):
        super().__init__(scene, kin, board, field, config)
        self.hand, self.show, self.run_id, self.stop = hand, show, run_id, stop
        self.pacer = Pacer(self.dt_s)
        self.every = max(1, int(round(1.0 / (display_hz * self.dt_s))))
        self.ink, self.status = [], "approach"  # status: approach, running, pushed, resting
        self._logged = 0  # log rows already looked at for ink

    def _advance(self):
        super()._advance()
        self.pacer.wait()
        if self.stop.is_set():
            raise StopExecution()
        if self.pacer.ticks % self.every == 0:
            self.show(self.view())

    def view(self) -> LiveView:
        rows = self.log.rows
        for k in range(self._logged, len(rows["w_board_m"])):
            if abs(rows["w_board_m"][k]) <= INK_CONTACT_M and rows["phase"][k] in (FIELD, PUSH):
                self.ink.append(rows["p_board_m"][k])
        self._logged = len(rows["w_board_m"])
        pen = self.board.world_to_board(self.kin.tip_position(self._q))
        target = self.hand.target()
        return LiveView(t_s=self.scene.time_s, q_rad=self._q, pen_board_m=pen,
                        hand_board_m=pen if target is None else target, recording=False, episode_s=0.0,
                        episode_id=self.run_id, ink_board_m=np.array(self.ink).reshape(-1, 2), saved=0,
                        status=self.status)

    def live_push(self, i, t_s):
        if self.hand.target() is None:
            return None
        self.status = "pushed"
        self.grab()
        p0 = self.board.world_to_board(self.kin.tip_position(self._q))
        half = self.board.size_m / 2 - BOARD_MARGIN_M
        hand, v = p0.copy(), np.zeros(2)
        while (target := self.hand.target()) is not None:
            hand, v = hand_step(hand, v, np.clip(target, -half, half), self.dt_s, HAND_SPEED_M_S, HAND_ACCEL_M_S2)
            self._hand_tick(i, self.board.board_to_world(hand))
        while (speed := float(np.linalg.norm(v))) > 0:  # the pointer is up: the hand slows down, then lets go
            v = v * (max(0.0, speed - HAND_ACCEL_M_S2 * self.dt_s) / speed)
            hand = np.clip(hand + v * self.dt_s, -half, half)
            self._hand_tick(i, self.board.board_to_world(hand))
        self.let_go()
        self.status = "running"
        return Push(t_s, float(hand[0] - p0[0]), float(hand[1] - p0[1]), i)

    def execute_from(self, start_board_m) -> dict:
        """Approach `start_board_m` from where the pen is, run the field to the goal, rest; the outcome."""
        self.begin()
        self.status = "approach"
        self.approach(0, np.asarray(start_board_m, dtype=float))
        self.status = "running"
        outcome = self.run_field(0, [])
        self.status = "resting"
        self.rest(0)
        return outcome
