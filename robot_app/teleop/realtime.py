"""The wall-clock-paced physics loop that every teleop front end shares.

The physics runs headless (PyBullet DIRECT) at the scene's 1 kHz, in ticks of one recorder
sample (10 steps at 100 Hz), each tick paced to the wall clock; front ends never render in
this loop. Every tick reads the input that arrived since the last one, moves the virtual
hand (`core.teleop_step`: it places the pen at a pointer-down point, then follows the
pointer's queued path; in a tick the hand is moved through every path point it passes) and,
while the core says so (`TeleopState.sampling`), samples what the robot measured
(`EpisodeBuffer.measure`). After each take the terminal and the front ends get its numbers
(`core.take_feedback`); Redo deletes the demo this session saved last (`io.demos.delete_demos`). At the display rate each front end gets a `LiveView` (joint
angles, the pen, the ink of the episode in progress, the recording state), which it draws in
its own process or thread, so drawing can never slow the physics.
"""

import sys
import time
from dataclasses import dataclass, field

import numpy as np

from robot_app.errors import UserError
from robot_app.sim.recorder import EpisodeBuffer
from robot_app.teleop import core


@dataclass(frozen=True)
class RealtimeConfig:
    """Pacing and input speeds of an interactive session."""

    display_hz: float = 30.0  # how often the front ends get a LiveView, Hz
    max_lag_s: float = 0.2  # further behind the wall clock than this, the loop drops the backlog (counted), s
    teleop_speed_m_s: float = core.TELEOP_SPEED_M_S  # hand speed for held keys, m/s
    draw_speed_m_s: float = core.DRAW_SPEED_M_S  # hand speed cap when following a pointer, m/s
    stroke_per_episode: bool = True  # pointer down starts an episode, pointer up ends and saves it

    def __post_init__(self):
        if not 1.0 <= self.display_hz <= 120.0:
            raise UserError(f"display rate {self.display_hz:g} Hz outside 1..120 Hz")
        if not self.max_lag_s > 0:
            raise UserError(f"max lag {self.max_lag_s:g} s must be positive")
        for name in ("teleop_speed_m_s", "draw_speed_m_s"):
            value = getattr(self, name)
            if not 0.001 <= value <= 1.0:
                raise UserError(f"--{name.split('_m_s')[0].replace('_', '-')} {value:g} m/s outside 0.001..1 m/s")


@dataclass(frozen=True)
class LiveView:
    """What a front end shows, taken at one tick."""

    t_s: float  # session time (simulated = wall, when paced), s
    q_rad: np.ndarray  # measured arm joints (7,), rad
    pen_board_m: np.ndarray  # measured pen tip on the board (2,), m
    hand_board_m: np.ndarray  # the virtual hand (2,), m
    recording: bool  # an episode is in progress
    episode_s: float  # length of the episode in progress, s (0 when idle)
    episode_id: int  # increments at every episode start; the ink belongs to this episode
    ink_board_m: np.ndarray  # measured pen positions of the episode in progress (K, 2), m
    saved: int  # episodes saved in this session
    status: str  # the latest message (ready / saved demo_003.npz / not saved: ... )
    take: dict = None  # the last saved take's numbers (`core.take_feedback`, plus "file"), None before one


@dataclass
class SessionResult:
    """What an interactive session did and how well it kept time."""

    files: list = field(default_factory=list)  # demo files written, in order
    sim_s: float = 0.0  # simulated time, s
    wall_s: float = 0.0  # wall-clock time of the paced loop, s
    overruns: int = 0  # times the loop fell more than max_lag_s behind and dropped the backlog
    trace: dict = field(default_factory=dict)  # per tick: epoch time, compute time, the pen (benchmarks)

    @property
    def realtime_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("nan")


def hand_route(previous_m, via_m, end_m, n: int) -> np.ndarray:
    """The hand's targets at the `n` physics steps of a tick: evenly along the polyline
    previous -> via points -> end (so a corner passed within the tick is not cut), (n, 2) m."""
    poly = np.vstack([np.reshape(previous_m, (1, 2)), np.reshape(np.asarray(via_m, dtype=float), (-1, 2)),
                      np.reshape(end_m, (1, 2))])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    if s[-1] == 0:
        return np.repeat(poly[-1:], n, axis=0)
    at = s[-1] * np.arange(1, n + 1) / n
    return np.column_stack([np.interp(at, s, poly[:, 0]), np.interp(at, s, poly[:, 1])])


class TeleopSession:
    """One interactive recording session on a scene; `run` until a quit.

    Parameters
    ----------
    scene : Scene
        Headless (DIRECT) scene, already reset with the pen on the board in `q_start`.
    kin : PandaKinematics
    board : BoardFrame
        The calibrated board.
    record_config : RecordConfig
        Sample rate (one tick per sample) and the hand's strength.
    config : RealtimeConfig
    writer : DemoWriter
        Receives every saved episode.
    episode_info : callable () -> dict
        Metadata of an episode (source, calibration, ...), called when it is saved.
    front_ends : list
        Objects with ``poll() -> list of events`` and ``show(LiveView)``.
    clock, sleep : callables
        The wall clock (s) and a sleep (s); injectable for tests.
    """

    def __init__(self, scene, kin, board, record_config, config: RealtimeConfig, writer, episode_info, front_ends,
                 clock=time.perf_counter, sleep=time.sleep, log=None):
        self.scene, self.kin, self.board = scene, kin, board
        self.record_config, self.config = record_config, config
        self.writer, self.episode_info, self.front_ends = writer, episode_info, list(front_ends)
        self.clock, self.sleep = clock, sleep
        self.log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        self.result = SessionResult(trace={"epoch_s": [], "work_s": [], "pen_board_m": []})
        self.core_config = core.TeleopConfig(tuple(board.size_m), config.teleop_speed_m_s, config.draw_speed_m_s,
                                             stroke_per_episode=config.stroke_per_episode)
        self.state = core.TeleopState(hand_board_m=self._measured_pen())
        self.buffer, self.k_episode, self.episode_id, self.status = None, 0, 0, "ready"
        self.take, self.pointer_source = None, "mouse"

    # ----- measurement and display -------------------------------------------------------
    def _measured_pen(self) -> np.ndarray:
        q, _ = self.scene.joint_state()
        return self.board.world_to_board(self.kin.pose_and_jacobian(q)[0][:3, 3])

    def _view(self, t_s: float) -> LiveView:
        q, _ = self.scene.joint_state()
        ink = np.array(self.buffer.rows["p_board_m"]).reshape(-1, 2) if self.buffer is not None else np.zeros((0, 2))
        return LiveView(t_s=t_s, q_rad=q, pen_board_m=self._measured_pen(), hand_board_m=self.state.hand_board_m,
                        recording=self.buffer is not None, episode_s=self.k_episode / self.record_config.rate_hz,
                        episode_id=self.episode_id, ink_board_m=ink, saved=len(self.result.files), status=self.status,
                        take=self.take)

    def _say(self, text: str) -> None:
        """Tell the user: on the terminal now, on the front ends with the next LiveView."""
        self.status = text
        self.log(text)

    # ----- episodes ------------------------------------------------------------------------
    def _act(self, action: str) -> None:
        if action in ("start", "rewind"):  # rewind: the resting samples go, the take starts where the pen is placed
            self.buffer, self.k_episode = EpisodeBuffer(), 0
            self.episode_id += 1
            if action == "start":
                self._say(f"recording episode {len(self.result.files) + 1}")
        elif action == "stop":
            self._finish(partial=False)
        elif action == "partial":
            self._finish(partial=True)
        elif action == "discard":
            self.buffer = None
            self._say("discarded the episode")
        elif action == "redo":
            self._redo()

    def _redo(self) -> None:
        """Delete the demo this session saved last (from disk and meta.json); the next take replaces it."""
        from robot_app.io.demos import delete_demos, demo_index

        if not self.result.files:
            self._say("redo: this session has saved no demo yet")
            return
        path = self.result.files[-1]
        try:
            delete_demos(path.parent, [demo_index(path)])
        except UserError as e:
            self._say(f"redo: {path.name} not deleted ({e})")
            return
        self.result.files.pop()
        self.take = None
        self._say(f"redo: deleted {path.name}; record it again")

    def _episode_source(self, default: str) -> str:
        """What really moved the pen in this take: keyboard, the pointer's front end (mouse, browser), or both."""
        used = sorted(self.pointer_source if i == "pointer" else i for i in self.state.inputs)
        return "+".join(used) if used else default

    def _finish(self, partial: bool) -> None:
        buffer, self.buffer = self.buffer, None
        if buffer is None:
            return
        arrays = buffer.arrays()
        # a partial keeps whatever was drawn, however short; a pen that never moved drew nothing
        problem = core.episode_problem(arrays["t_s"], arrays["p_board_m"], min_duration_s=0.0 if partial else
                                       core.MIN_EPISODE_S)
        if partial and len(buffer) < 2:
            problem = "nothing captured"
        if problem is not None:
            self._say(f"not saved: {problem}")
            return
        info = self.episode_info()
        feedback = core.take_feedback(arrays["t_s"], arrays["p_board_m"], self.config.draw_speed_m_s)
        info = {**info, "source": self._episode_source(info.get("source")),
                "take": {k: v for k, v in feedback.items() if k != "warnings"}}
        path = self.writer.write_episode(arrays, info, partial=partial)
        self.result.files.append(path)
        self.take = {**feedback, "file": path.name, "partial": partial}
        self._say(f"saved {path.name}" + (" as a partial episode" if partial else "") + f": {core.feedback_line(feedback)}")

    # ----- the loop ------------------------------------------------------------------------
    def _tick(self, events, dt_s: float) -> None:
        previous = self.state.hand_board_m
        self.state, actions = core.teleop_step(self.state, events, dt_s, self.core_config, self._measured_pen())
        for action in actions:
            self._act(action)
        if self.buffer is not None and self.state.sampling:
            self.buffer.measure(self.scene, self.kin, self.board, self.k_episode / self.record_config.rate_hz,
                                previous)
            self.k_episode += 1
        n_sub = self.record_config.steps_per_sample
        route = hand_route(previous, self.state.via_board_m, self.state.hand_board_m, n_sub)
        for p in route:
            self.scene.move_hand(self.board.board_to_world(p))
            self.scene.step()

    def _poll(self) -> list:
        events = []
        for fe in self.front_ends:
            new = fe.poll()
            if any(isinstance(ev, core.PointerEvent) for ev in new):
                self.pointer_source = getattr(fe, "pointer_source", "mouse")
            events.extend(new)
        return events

    def run(self, max_s: float = None) -> SessionResult:
        """Run until a quit (or `max_s` of session time); Ctrl-C saves the episode in progress.

        Returns
        -------
        SessionResult
            On KeyboardInterrupt the episode in progress is saved as a partial first and the
            interrupt propagates.
        """
        dt_s = self.record_config.steps_per_sample / self.record_config.sim_hz
        every = max(1, int(round(1.0 / (self.config.display_hz * dt_s))))
        trace, tick = self.result.trace, 0
        wall_start = wall0 = self.clock()
        try:
            while not self.state.done and (max_s is None or tick * dt_s < max_s):
                t_work = self.clock()
                self._tick(self._poll(), dt_s)
                tick += 1
                if tick % every == 0:
                    view = self._view(tick * dt_s)
                    for fe in self.front_ends:
                        fe.show(view)
                target = wall0 + tick * dt_s
                now = self.clock()
                trace["epoch_s"].append(time.time())
                trace["work_s"].append(now - t_work)
                trace["pen_board_m"].append(self._measured_pen())
                if now - target > self.config.max_lag_s:
                    wall0 += now - target  # the machine could not keep up: drop the backlog
                    self.result.overruns += 1
                elif target > now:
                    self.sleep(target - now)
        except KeyboardInterrupt:
            self._finish(partial=True)
            raise
        finally:
            self.result.sim_s = tick * dt_s
            self.result.wall_s = self.clock() - wall_start
        if self.buffer is not None:  # max_s reached mid-episode
            self._finish(partial=False)
        return self.result
