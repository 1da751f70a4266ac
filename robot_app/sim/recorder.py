"""Kinesthetic-style recording: a virtual hand drags the compliant arm's pen along a guide.

The arm is in teaching mode (motors off, gravity compensated); a fixed constraint (the hand)
pulls the pen tip along the guide on the calibrated board plane, keeping the pen's starting
orientation; pen-board collisions are filtered, so the plane is held kinematically by the
hand. Every ``sim_hz / rate_hz`` physics steps the recorder reads the *measured* joint
positions and velocities and maps them through Pinocchio forward kinematics and the tip
Jacobian into board coordinates. Nothing of the guide enters the stored robot arrays.
"""

from dataclasses import dataclass

import numpy as np

from robot_app.errors import UserError
from robot_app.signals import complete_length, complete_rows
from robot_app.robot.ik import solve_tip_ik

HAND_MAX_FORCE_N = 200.0  # the virtual hand's strength (constraint force cap), N
REACH_CHECK_POINTS = 25  # guide points checked by IK before recording
REACH_MIN_MARGIN_RAD = 0.1  # joint margin required at those points, rad


@dataclass(frozen=True)
class RecordConfig:
    """How an episode is sampled."""

    rate_hz: float = 100.0  # sample rate of the stored demo, Hz
    sim_hz: float = 1000.0  # physics rate, Hz; must be an integer multiple of rate_hz
    hand_max_force_n: float = HAND_MAX_FORCE_N  # virtual hand strength, N
    settle_s: float = 0.1  # recording goes on this long with the hand resting at the guide's end, s

    def __post_init__(self):
        if not (self.rate_hz > 0 and self.sim_hz > 0):
            raise UserError(f"--rate-hz {self.rate_hz:g} and sim rate {self.sim_hz:g} must be positive")
        ratio = self.sim_hz / self.rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise UserError(f"--rate-hz {self.rate_hz:g} does not divide the {self.sim_hz:g} Hz simulation into "
                            f"whole steps; choose e.g. 100, 200, 250, 500 or 1000")

    @property
    def steps_per_sample(self) -> int:
        return int(round(self.sim_hz / self.rate_hz))

    def samples_of(self, duration_s: float) -> int:
        """Samples of an episode whose guide lasts `duration_s` (the settling time included)."""
        return int(np.floor((duration_s + self.settle_s) * self.rate_hz + 1e-9)) + 1


class EpisodeBuffer:
    """Samples of one episode, appended as they are measured (survives an interrupt)."""

    def __init__(self):
        self.rows = {k: [] for k in ("t_s", "q_rad", "dq_rad_s", "tip_world_m", "p_board_m",
                                      "v_board_m_s", "w_board_m", "guide_board_m")}

    def __len__(self) -> int:
        return complete_length(self.rows)

    def append(self, **sample) -> None:
        for k, v in sample.items():
            self.rows[k].append(v)

    def measure(self, scene, kin, board, t_s: float, guide_board_m) -> None:
        """Append what the robot measures now: joints, FK tip, its board position and J(q) dq."""
        q, dq = scene.joint_state()
        T, J = kin.pose_and_jacobian(q)
        uvw = board.world_to_board_uvw(T[:3, 3])
        self.append(t_s=t_s, q_rad=q, dq_rad_s=dq, tip_world_m=T[:3, 3], p_board_m=uvw[:2], w_board_m=uvw[2],
                    v_board_m_s=board.velocity_world_to_board(J[:3] @ dq), guide_board_m=guide_board_m)

    def arrays(self) -> dict:
        """The samples as arrays (see `robot_app.io.demos` for names and shapes)."""
        shapes = {"q_rad": (7,), "dq_rad_s": (7,), "tip_world_m": (3,), "p_board_m": (2,),
                  "v_board_m_s": (2,), "guide_board_m": (2,)}
        rows = complete_rows(self.rows)
        return {k: np.array(v, dtype=float).reshape((len(v),) + shapes.get(k, ())) for k, v in rows.items()}


def check_guide(kin, board, guide) -> np.ndarray:
    """Check that a guide lies on the board and is reachable; return the start posture (7,).

    IK (pen perpendicular to the board) is solved at `REACH_CHECK_POINTS` points along the
    guide, each from the previous solution; each must converge with every joint at least
    `REACH_MIN_MARGIN_RAD` from its limit. Raises a one-line `UserError` naming the guide
    and the first offending point.
    """
    inside = board.contains(guide.p_board_m)
    if not np.all(inside):
        u, v = guide.p_board_m[np.argmin(inside)]
        w, h = board.size_m
        raise UserError(f"guide {guide.source} leaves the board: (u, v) = ({u:.3f}, {v:.3f}) m is outside the "
                        f"{w:.2f} x {h:.2f} m board centred at 0 (use --scale/--center)")
    axis = -board.normal_world
    q_path = []
    for t in np.linspace(0.0, guide.duration_s, REACH_CHECK_POINTS):
        p_board = guide.position(t)
        r = solve_tip_ik(kin, board.board_to_world(p_board), axis, q_init=q_path[-1] if q_path else None)
        if not r.converged or r.min_margin_rad < REACH_MIN_MARGIN_RAD:
            raise UserError(f"guide {guide.source} is not reachable with the pen perpendicular to the board at "
                            f"(u, v) = ({p_board[0]:.3f}, {p_board[1]:.3f}) m (tip error {r.pos_err_m * 1e3:.1f} mm, "
                            f"joint margin {r.min_margin_rad:.2f} rad)")
        q_path.append(r.q_rad)
    return q_path[0]


def record_episode(scene, kin, board, guide, config: RecordConfig, q_start, buffer: EpisodeBuffer,
                   on_sample=None) -> EpisodeBuffer:
    """Drag the pen along `guide` and fill `buffer` with the measured samples.

    Parameters
    ----------
    scene : Scene
        Reset here; its sim rate must equal ``config.sim_hz``.
    kin : PandaKinematics
    board : BoardFrame
        The calibrated board: maps the guide into the world and the measured tip back.
    guide : Guide
    config : RecordConfig
    q_start : array (7,)
        Posture with the pen at the guide's start (from `check_guide`).
    buffer : EpisodeBuffer
        Filled in place, so that an interrupt keeps what was captured.
    on_sample : callable, optional
        Called after each sample (progress).
    """
    if abs(scene.config.sim_hz - config.sim_hz) > 1e-9:
        raise ValueError(f"scene runs at {scene.config.sim_hz} Hz, config wants {config.sim_hz} Hz")
    n_sub = config.steps_per_sample
    n_samples = config.samples_of(guide.duration_s)
    t_step = np.arange(1, (n_samples - 1) * n_sub + 1) / config.sim_hz
    hand_world = board.board_to_world(guide.position(t_step))  # the hand's target at each step end
    scene.reset(q_start)
    scene.set_pen_board_collision(False)
    scene.set_compliant(True)
    scene.grab_pen(config.hand_max_force_n)
    for k in range(n_samples):
        buffer.measure(scene, kin, board, k / config.rate_hz, guide.position(k / config.rate_hz))
        if on_sample is not None:
            on_sample()
        if k == n_samples - 1:
            break
        for i in range(k * n_sub, (k + 1) * n_sub):
            scene.move_hand(hand_world[i])
            scene.step()
    scene.release_pen()
    return buffer
