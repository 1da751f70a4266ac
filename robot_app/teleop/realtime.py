"""The wall-clock-paced physics loop that every teleop front end shares.

The physics runs headless (PyBullet DIRECT) at the scene's 1 kHz, in ticks of one recorder
sample (10 steps at 100 Hz), each tick paced to the wall clock; front ends never render in
this loop. Every tick reads the input that arrived since the last one, moves the virtual
hand (`core.teleop_step`) and, while an episode is on, samples what the robot measured
(`EpisodeBuffer.measure`). At the display rate each front end gets a `LiveView` (joint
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
        self.state = core.TeleopState(hand_board_m=self._measured_pen())
        self.buffer, self.k_episode, self.episode_id, self.status = None, 0, 0, "ready"

    # ----- measurement and display -------------------------------------------------------
    def _measured_pen(self) -> np.ndarray:
        q, _ = self.scene.joint_state()
        return self.board.world_to_board(self.kin.pose_and_jacobian(q)[0][:3, 3])

    def _view(self, t_s: float) -> LiveView:
        q, _ = self.scene.joint_state()
        ink = np.array(self.buffer.rows["p_board_m"]).reshape(-1, 2) if self.buffer is not None else np.zeros((0, 2))
        return LiveView(t_s=t_s, q_rad=q, pen_board_m=self._measured_pen(), hand_board_m=self.state.hand_board_m,
                        recording=self.buffer is not None, episode_s=self.k_episode / self.record_config.rate_hz,
                        episode_id=self.episode_id, ink_board_m=ink, saved=len(self.result.files), status=self.status)

    def _say(self, text: str) -> None:
        """Tell the user: on the terminal now, on the front ends with the next LiveView."""
        self.status = text
        self.log(text)

    # ----- episodes ------------------------------------------------------------------------
    def _act(self, action: str) -> None:
        if action == "start":
            self.buffer, self.k_episode = EpisodeBuffer(), 0
            self.episode_id += 1
            self._say(f"recording episode {len(self.result.files) + 1}")
        elif action == "stop":
            self._finish(partial=False)
        elif action == "partial":
            self._finish(partial=True)
        elif action == "discard":
            self.buffer = None
            self._say("discarded the episode")

    def _finish(self, partial: bool) -> None:
        buffer, self.buffer = self.buffer, None
        if buffer is None:
            return
        arrays = buffer.arrays()
        problem = core.episode_problem(arrays["t_s"], arrays["p_board_m"]) if not partial else None
        if partial and len(buffer) < 2:
            problem = "nothing captured"
        if problem is not None:
            self._say(f"not saved: {problem}")
            return
        path = self.writer.write_episode(arrays, self.episode_info(), partial=partial)
        self.result.files.append(path)
        self._say(f"saved {path.name} ({len(buffer)} samples, {arrays['t_s'][-1]:.1f} s)"
                  + (" as a partial episode" if partial else ""))

    # ----- the loop ------------------------------------------------------------------------
    def _tick(self, events, dt_s: float) -> None:
        previous = self.state.hand_board_m
        cfg = self.config
        self.state, actions = core.teleop_step(self.state, events, dt_s, self.board.size_m, cfg.teleop_speed_m_s,
                                               cfg.draw_speed_m_s)
        for action in actions:
            self._act(action)
        if self.buffer is not None:
            self.buffer.measure(self.scene, self.kin, self.board, self.k_episode / self.record_config.rate_hz,
                                previous)
            self.k_episode += 1
        n_sub = self.record_config.steps_per_sample
        for i in range(1, n_sub + 1):
            self.scene.move_hand(self.board.board_to_world(previous + (self.state.hand_board_m - previous) * i / n_sub))
            self.scene.step()

    def _poll(self) -> list:
        return [ev for fe in self.front_ends for ev in fe.poll()]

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
