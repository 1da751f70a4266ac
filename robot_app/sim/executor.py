"""Executing a board field on the simulated arm: approach, field phase, pushes, the per-tick log.

For each start the pen lifts off the board (`hover_m`), moves above the start, touches down,
settles, then the field runs (`PlaneController.field_step` every control tick, `control_hz`,
a divisor of the physics rate; sent with VELOCITY_CONTROL through a `JointVelocityServo`; the field's velocity is ramped in over
`ramp_s` because the arm starts from rest) until the tip is within `goal_tol_m` of the goal and slower than
`speed_tol_m_s`, or `time_limit_s`. A push is a person's hand: the arm goes compliant
(gravity-compensated, motors off), a virtual hand (`Scene.grab_pen`) drags the pen by
``(du, dv)`` on the board over `push_duration_s`, lets go, and the field takes over again.

Everything that can be checked is checked before the arm moves: each start lies on the board
and is reachable with the pen perpendicular (IK with joint margins), and the field's own path
from it stays on the board and within reach.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from robot_app.errors import UserError
from robot_app.signals import complete_length, complete_rows
from robot_app.robot.control import ControlConfig, PlaneController
from robot_app.robot.ik import solve_tip_ik
from robot_app.robot.paths import min_jerk, min_jerk_duration, rollout_to_goal

# phases of the log
APPROACH, FIELD, PUSH, REST = 0, 1, 2, 3
PHASE_NAMES = {APPROACH: "approach", FIELD: "field", PUSH: "push", REST: "rest"}
REACH_MIN_MARGIN_RAD = 0.1  # joint margin required at checked points, rad
# A point is reachable if IK puts the tip this close to it: the hover posture only seeds the
# approach, after which the controller closes any position error; 0.1 mm is a tenth of the
# 1 mm the executed path may deviate from the field's rollout (docs/review.md).
REACH_TIP_TOL_M = 1e-4
REACH_AXIS_TOL_RAD = 1e-3  # ... and the pen's axis this close to the board normal (the plane hold corrects it), rad
PATH_CHECK_POINTS = 15  # points of the field's own path checked by IK before moving
ROLLOUT_DT_S = 0.005  # RK4 step of the field's own rollout, s
MIN_JERK_PEAK = 1.875  # peak / mean speed of a minimum-jerk move


MAX_TIME_LIMIT_S = 3600.0  # longest field phase per start that execute accepts (1e308 once overflowed the log), s


@dataclass(frozen=True)
class ExecuteConfig:
    """How starts are approached and when a start is done."""

    time_limit_s: float = 60.0  # longest field phase per start, s
    goal_tol_m: float = 1e-3  # converged: within this distance of the goal ...
    speed_tol_m_s: float = 5e-3  # ... and commanded slower than this, m/s
    hover_m: float = 0.02  # approach moves travel this high above the board, m
    approach_speed_m_s: float = 0.25  # peak tip speed of approach moves, m/s
    settle_s: float = 0.1  # hold at the start before the field runs, s
    ramp_s: float = 0.1  # the field's velocity is ramped in (smoothstep) over this time from rest, s
    rest_s: float = 0.5  # rest at the end of the run, s
    push_duration_s: float = 0.3  # a push moves the hand over this time, s
    push_force_n: float = 200.0  # strength of the pushing hand, N
    servo_gain_1_s: float = 50.0  # joint-velocity servo: feedback on the integrated command, 1/s
    control_hz: float = 250.0  # rate of the control loop and of the log; the physics runs at its own rate, Hz
    control: ControlConfig = field(default_factory=ControlConfig)

    def __post_init__(self):
        if not self.time_limit_s <= MAX_TIME_LIMIT_S:
            raise UserError(f"time-limit {self.time_limit_s:g} s: at most {MAX_TIME_LIMIT_S:g} s per start")
        for name in ("time_limit_s", "goal_tol_m", "speed_tol_m_s", "hover_m", "approach_speed_m_s",
                     "push_duration_s", "push_force_n"):
            if not getattr(self, name) > 0:
                raise UserError(f"{name.replace('_', '-')} must be positive, got {getattr(self, name)}")
        if self.settle_s < 0 or self.rest_s < 0 or self.ramp_s < 0:
            raise UserError("settle, ramp and rest times must be >= 0")
        if not self.control_hz > 0:
            raise UserError(f"control rate must be positive, got {self.control_hz}")


def physics_steps_per_tick(sim_hz: float, control_hz: float) -> int:
    """Physics steps per control tick; the control rate must divide the physics rate."""
    n = round(sim_hz / control_hz)
    if n < 1 or abs(n * control_hz - sim_hz) > 1e-6 * sim_hz:
        raise UserError(f"control rate {control_hz:g} Hz must divide the physics rate {sim_hz:g} Hz")
    return n


@dataclass(frozen=True)
class Push:
    """A push: at `t_s` into the field phase, move the hand by (du, dv) m on the board.

    `start` is the index of the start it applies to, or None for every start.
    """

    t_s: float
    du_m: float
    dv_m: float
    start: int = None

    def applies_to(self, i: int) -> bool:
        return self.start is None or self.start == i


def smoothstep(x: float) -> float:
    """0 for x <= 0, 1 for x >= 1, ``3x^2 - 2x^3`` between (zero slope at both ends)."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


# ----- checks before moving ---------------------------------------------------------------
def _ik(kin, board, p_board, height_m, q_init=None):
    return solve_tip_ik(kin, board.board_to_world(np.array([p_board[0], p_board[1], height_m])),
                        -board.normal_world, q_init=q_init)


def _reach_error(label, p_board, r) -> UserError:
    return UserError(f"{label} (u, v) = ({p_board[0]:.3f}, {p_board[1]:.3f}) m is not reachable with the pen "
                     f"perpendicular to the board (IK tip error {r.pos_err_m * 1e3:.3g} mm, need <= "
                     f"{REACH_TIP_TOL_M * 1e3:g} mm; pen axis error {np.degrees(r.axis_err_rad):.2g} deg, need <= "
                     f"{np.degrees(REACH_AXIS_TOL_RAD):.2g} deg; joint margin {r.min_margin_rad:.2f} rad, need >= "
                     f"{REACH_MIN_MARGIN_RAD} rad)")


def reachable(r) -> bool:
    """Whether an IK result is close enough for the controller to start from (`REACH_TIP_TOL_M`, ...)."""
    return (r.pos_err_m <= REACH_TIP_TOL_M and r.axis_err_rad <= REACH_AXIS_TOL_RAD
            and r.min_margin_rad >= REACH_MIN_MARGIN_RAD)


def check_point(kin, board, p_board, label: str, height_m: float = 0.0, q_init=None) -> np.ndarray:
    """Joint angles (7,) with the pen tip at board point (2,) `height_m` above the board, or a UserError."""
    if not board.contains(p_board):
        w, h = board.size_m
        raise UserError(f"{label} (u, v) = ({p_board[0]:.3f}, {p_board[1]:.3f}) m is outside the {w:.2f} x {h:.2f} m "
                        f"board (u in +-{w / 2:.2f}, v in +-{h / 2:.2f})")
    r = _ik(kin, board, p_board, height_m, q_init)
    if not reachable(r):
        raise _reach_error(label, p_board, r)
    return r.q_rad


def check_path(kin, board, path_board, label: str, q_init) -> None:
    """The field's own path (K, 2) must stay on the board and within reach (IK at sample points)."""
    inside = board.contains(path_board)
    if not np.all(inside):
        u, v = path_board[np.argmin(inside)]
        raise UserError(f"the field's path from {label} leaves the board at (u, v) = ({u:.3f}, {v:.3f}) m; "
                        f"choose another start, --goal or --scale")
    q = q_init
    for k in np.linspace(0, len(path_board) - 1, PATH_CHECK_POINTS).round().astype(int):
        q = check_point(kin, board, path_board[k], f"the field's path from {label} at", q_init=q)


def plan(kin, board, field, starts, config: ExecuteConfig, skip_infeasible: bool = False, rollouts=None):
    """Check every start and the field's path from it; returns the hover postures and the rollouts.

    Parameters
    ----------
    skip_infeasible : bool
        Drop a start that fails a check (its reason is returned) instead of raising.
    rollouts : list of ndarray (K_s, 2), optional
        The field's paths from the starts as `rollout_to_goal` returns them, if already computed.

    Returns
    -------
    kept : list of int
        Indices of the starts that passed (all of them unless `skip_infeasible`).
    q_hover : list of ndarray (7,)
        Joint angles with the pen `hover_m` above each kept start.
    rollouts : list of ndarray (K_s, 2)
        The field's own RK4 path from each kept start (board m), cut where it reaches the goal
        tolerance.
    skipped : list of (int, str)
        Dropped starts and why.
    """
    goal = field.goal_board_m
    check_point(kin, board, goal, "the goal")
    starts = np.asarray(starts, dtype=float).reshape(-1, 2)
    skipped = []

    def failed(i, error) -> None:
        if not skip_infeasible:
            raise error
        skipped.append((i, str(error)))

    reachable = {}  # start index -> (q on the board, q above it)
    for i, s in enumerate(starts):
        try:
            q = check_point(kin, board, s, f"start {i}")
            reachable[i] = (q, check_point(kin, board, s, f"the point above start {i}", config.hover_m, q))
        except UserError as e:
            failed(i, e)
    idx = sorted(reachable)
    if rollouts is not None:
        rollouts = [rollouts[i] for i in idx]
    elif idx:
        rollouts = field_rollouts(field, starts[idx], config)
    else:
        rollouts = []
    kept, q_hover, paths = [], [], []
    for i, path in zip(idx, rollouts):
        try:
            check_path(kin, board, path, f"start {i}", reachable[i][0])
        except UserError as e:
            failed(i, e)
            continue
        kept.append(i)
        q_hover.append(reachable[i][1])
        paths.append(path)
    return kept, q_hover, paths, sorted(skipped)


def field_rollouts(field, starts, config) -> list:
    """The field's own RK4 paths from `starts` (S, 2) to the goal (`rollout_to_goal`), checked finite.

    A field too fast for the `ROLLOUT_DT_S` step (e.g. a huge ``--speed-scale`` without
    ``--max-speed``) makes RK4 overflow; that is refused as a `UserError` instead of the
    ``LinAlgError`` the model's solve raises on the non-finite states.
    """
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            paths = rollout_to_goal(field.velocity, starts, field.goal_board_m, ROLLOUT_DT_S, config.time_limit_s,
                                    config.goal_tol_m)
    except np.linalg.LinAlgError:
        paths = None
    if paths is None or not all(np.isfinite(p).all() for p in paths):
        raise UserError(f"the field's own path diverges (non-finite) in RK4 steps of {ROLLOUT_DT_S * 1e3:g} ms: "
                        f"the commanded speed is too high (--speed-scale {field.speed_scale:g}); lower "
                        f"--speed-scale or cap the speed with --max-speed")
    return paths


def check_pushes(kin, board, pushes, rollouts, config: ExecuteConfig) -> None:
    """Refuse a push that would drag the pen off the board or the arm beyond its joint speed limits.

    The pen is taken where the field's own rollout is `t_s` into the field phase; the push
    moves it by (du, dv) on a min-jerk path of `push_duration_s`, whose peak speed is
    `MIN_JERK_PEAK` times the mean: the joints move about as much as the IK postures at the two
    ends differ, so each needs ``MIN_JERK_PEAK |dq| / duration`` at most.
    """
    for ps in pushes:
        label = f"--push {ps.t_s:g},{ps.du_m:g},{ps.dv_m:g}"
        if not ps.t_s >= 0:
            raise UserError(f"{label}: the time must be >= 0 s")
        for i, path in enumerate(rollouts):
            if not ps.applies_to(i):
                continue
            p0 = path[min(int(round(ps.t_s / ROLLOUT_DT_S)), len(path) - 1)]
            p1 = p0 + np.array([ps.du_m, ps.dv_m])
            q0 = check_point(kin, board, p0, f"{label}: the pen of start {i} at")
            q1 = check_point(kin, board, p1, f"{label}: the pushed pen of start {i} at", q_init=q0)
            ratio = MIN_JERK_PEAK * np.abs(q1 - q0) / config.push_duration_s / kin.dq_max_rad_s
            j = int(np.argmax(ratio))
            if ratio[j] > 1.0:
                dist_mm = float(np.hypot(ps.du_m, ps.dv_m)) * 1e3
                raise UserError(f"{label}: moving the pen {dist_mm:.0f} mm in {config.push_duration_s:g} s needs "
                                f"panda_joint{j + 1} at {ratio[j]:.1f}x its speed limit; push at most "
                                f"{dist_mm / ratio[j]:.0f} mm")


# ----- the log ------------------------------------------------------------------------------
class RunLog:
    """Per-tick records of a run, appended as the arm moves."""

    FIELDS = ("t_s", "start", "phase", "q_rad", "dq_rad_s", "dq_cmd_rad_s", "tip_world_m", "p_board_m", "w_board_m",
              "p_cmd_board_m", "v_cmd_board_m_s", "v_field_board_m_s", "step_s", "field_s", "kinematics_s",
              "solve_s", "sigma_min")

    def __init__(self):
        self.rows = {k: [] for k in self.FIELDS}

    def __len__(self) -> int:
        return complete_length(self.rows)

    def add(self, t_s, start, phase, q, dq, step=None, dq_cmd=None, tip_world=None, uvw=None, p_cmd=None,
            v_cmd=None, v_field=None) -> None:
        r = self.rows
        nan2, nan7 = (np.nan, np.nan), np.full(7, np.nan)
        if step is not None:
            dq_cmd, tip_world, uvw = step.dq_cmd_rad_s, step.tip_world_m, step.uvw_board_m
            v_cmd = step.v_cmd_board_m_s
        r["t_s"].append(t_s)
        r["start"].append(start)
        r["phase"].append(phase)
        r["q_rad"].append(q)
        r["dq_rad_s"].append(dq)
        r["dq_cmd_rad_s"].append(nan7 if dq_cmd is None else dq_cmd)
        r["tip_world_m"].append(tip_world)
        r["p_board_m"].append(uvw[:2])
        r["w_board_m"].append(uvw[2])
        r["p_cmd_board_m"].append(nan2 if p_cmd is None else p_cmd)
        r["v_cmd_board_m_s"].append(nan2 if v_cmd is None else v_cmd)
        r["v_field_board_m_s"].append(nan2 if v_field is None else v_field)
        r["step_s"].append(np.nan if step is None else step.total_s)
        r["field_s"].append(np.nan if step is None else step.field_s)
        r["kinematics_s"].append(np.nan if step is None else step.kinematics_s)
        r["solve_s"].append(np.nan if step is None else step.solve_s)
        r["sigma_min"].append(np.nan if step is None else step.sigma_min)

    def arrays(self) -> dict:
        ints = {"start", "phase"}
        return {k: np.array(v, dtype=np.int32 if k in ints else float) for k, v in complete_rows(self.rows).items()}


# ----- running -------------------------------------------------------------------------------
class JointVelocityServo:
    """The arm's low-level joint-velocity loop: what is sent to PyBullet's velocity motors.

    PyBullet's VELOCITY_CONTROL is a soft constraint: under gravity load a joint runs slower
    than its target by up to ~3e-4 rad/s (measured on joint 4), so tiny commands near the
    goal are not executed and the pen stalls a few mm short of the attractor. Like a real
    arm's joint controller, the servo integrates the commanded velocities into a reference
    ``q_ref`` and sends ``dq_cmd + k (q_ref - q)``, removing that bias; `reset` re-anchors
    ``q_ref`` at the measured joints (start, after a push).
    """

    def __init__(self, gain_1_s: float, dq_max_rad_s, dt_s: float):
        self.gain, self.dq_max, self.dt = float(gain_1_s), np.asarray(dq_max_rad_s), float(dt_s)
        self.q_ref = None

    def reset(self, q_rad) -> None:
        self.q_ref = np.array(q_rad, dtype=float)

    def command(self, dq_cmd, q_rad) -> np.ndarray:
        """Target velocities (7,) for this step; advances the reference by ``dq_cmd dt``."""
        out = np.minimum(np.maximum(dq_cmd + self.gain * (self.q_ref - q_rad), -self.dq_max), self.dq_max)
        self.q_ref = self.q_ref + dq_cmd * self.dt
        return out


class Executor:
    """Runs starts one after another on a scene, logging every tick.

    Parameters
    ----------
    scene : Scene
    kin : PandaKinematics
    board : BoardFrame
        The calibrated board.
    field : BoardField
    config : ExecuteConfig
    on_start_done : callable, optional
        Called with the simulated time when a start's field phase ends (progress).
    """

    def __init__(self, scene, kin, board, field, config: ExecuteConfig, on_start_done=None):
        self.scene, self.kin, self.board, self.field, self.config = scene, kin, board, field, config
        self.ctrl = PlaneController(kin, board, config.control)
        self.substeps = physics_steps_per_tick(scene.config.sim_hz, config.control_hz)
        self.dt_s = self.substeps * scene.dt_s  # control period, s
        self.servo = JointVelocityServo(config.servo_gain_1_s, kin.dq_max_rad_s, self.dt_s)
        self.log = RunLog()
        self.on_start_done = on_start_done
        self.results = []

    # one tick of each kind -------------------------------------------------------------------
    def _tick(self, start, phase, step, p_cmd=None, v_field=None):
        q, dq = self._q, self._dq
        self._v_cmd = step.v_cmd_board_m_s
        self.log.add(self.scene.time_s, start, phase, q, dq, step=step, p_cmd=p_cmd, v_field=v_field)
        self.scene.set_joint_velocities(self.servo.command(step.dq_cmd_rad_s, q))
        self._advance()

    def _advance(self):
        """Step the physics one control tick and read the joints."""
        self.scene.step(self.substeps)
        self._read()

    def _read(self):
        self._q, self._dq = self.scene.joint_state()

    def _hand_tick(self, start, target_world):
        """One tick of the pen held by a person's hand (the arm compliant), logged as a push."""
        T = self.kin.tip_pose(self._q)
        self.log.add(self.scene.time_s, start, PUSH, self._q, self._dq, tip_world=T[:3, 3],
                     uvw=self.board.world_to_board_uvw(T[:3, 3]), p_cmd=self.board.world_to_board(target_world))
        self.scene.move_hand(target_world)
        self._advance()

    def grab(self):
        """A hand takes the pen: the arm goes compliant, the virtual hand holds the pen where it is."""
        self.scene.set_compliant(True)
        self.scene.grab_pen(self.config.push_force_n)

    def let_go(self):
        """The hand lets go of a pen at rest; the servo re-anchors at the measured joints."""
        self.scene.release_pen()
        self.servo.reset(self._q)
        self._v_cmd = np.zeros(2)

    def _track(self, start, phase, path, duration_s):
        """Follow ``path(t) -> (p_world, v_world)`` for `duration_s`."""
        n = int(round(duration_s / self.dt_s))
        for k in range(n):
            p_ref, v_ref = path((k + 1) * self.dt_s)
            step = self.ctrl.track_step(self._q, p_ref, v_ref)
            self._tick(start, phase, step, p_cmd=self.board.world_to_board(p_ref))

    def _move(self, start, p_to_world, peak_speed, min_s=0.05):
        p_from = self.kin.tip_position(self._q)
        T = min_jerk_duration(float(np.linalg.norm(p_to_world - p_from)), peak_speed, min_s)
        self._track(start, APPROACH, lambda t: min_jerk(p_from, p_to_world, T, t), T)

    def approach(self, i, start_board):
        """Lift off the board, move above `start_board`, touch down and settle."""
        cfg = self.config
        p_tip = self.kin.tip_position(self._q)
        uvw = self.board.world_to_board_uvw(p_tip)
        if uvw[2] < cfg.hover_m - 1e-4:
            self._move(i, self.board.board_to_world([uvw[0], uvw[1], cfg.hover_m]), cfg.approach_speed_m_s)
        above = self.board.board_to_world([start_board[0], start_board[1], cfg.hover_m])
        self._move(i, above, cfg.approach_speed_m_s)
        touch = self.board.board_to_world(start_board)
        self._move(i, touch, cfg.approach_speed_m_s)
        self._track(i, APPROACH, lambda t: (touch, np.zeros(3)), cfg.settle_s)

    def push(self, i, push: Push):
        """A person's hand displaces the pen by (du, dv) on the board; the arm is compliant meanwhile."""
        cfg = self.config
        self.grab()
        p0 = self.kin.tip_position(self._q)
        delta = self.board.velocity_board_to_world([push.du_m, push.dv_m])
        n = int(round(cfg.push_duration_s / self.dt_s))
        for k in range(n):
            target, _ = min_jerk(p0, p0 + delta, cfg.push_duration_s, (k + 1) * self.dt_s)
            self._hand_tick(i, target)
        self.let_go()

    def live_push(self, i, t_s):
        """A push a person is making now (interactive front ends override this), run to its end.

        Returns the `Push` it was (``t_s`` into the field phase, the hand's displacement), or
        None when nobody holds the pen.
        """
        return None

    def run_field(self, i, pushes):
        """The field phase of start `i`; returns its outcome."""
        cfg, scene, goal = self.config, self.scene, self.field.goal_board_m
        t0 = scene.time_s
        pending = sorted((p for p in pushes if p.applies_to(i)), key=lambda p: p.t_s)
        pushed_at, t_rest = [], 0.0  # t_rest: when the arm last started from rest
        while True:
            t = scene.time_s - t0
            if pending and t >= pending[0].t_s - 1e-9:
                pushed_at.append((len(self.log), pending[0]))
                self.push(i, pending.pop(0))
                t_rest = scene.time_s - t0
                continue
            k = len(self.log)
            live = self.live_push(i, t)
            if live is not None:
                pushed_at.append((k, live))
                t_rest = scene.time_s - t0
                continue
            step = self.ctrl.field_step(self._q, self.field, smoothstep((t - t_rest) / cfg.ramp_s) if cfg.ramp_s else 1.0,
                                        0.5 * self.dt_s * self._v_cmd)
            dist = math.hypot(step.uvw_board_m[0] - goal[0], step.uvw_board_m[1] - goal[1])
            speed = math.hypot(*step.v_field_board_m_s)
            if not pending and dist <= cfg.goal_tol_m and speed <= cfg.speed_tol_m_s:
                return {"converged": True, "time_to_converge_s": t, "final_error_m": dist, "pushes": pushed_at}
            if t >= cfg.time_limit_s:
                return {"converged": False, "time_to_converge_s": None, "final_error_m": dist, "pushes": pushed_at}
            self._tick(i, FIELD, step, p_cmd=step.uvw_board_m[:2] + step.v_cmd_board_m_s * self.dt_s,
                       v_field=step.v_field_board_m_s)

    def rest(self, i):
        """Hold the pen where it is for `rest_s`."""
        p = self.kin.tip_position(self._q)
        self._track(i, REST, lambda t: (p, np.zeros(3)), self.config.rest_s)

    def begin(self):
        """Take over the arm where it is: the servo anchored at its joints, the pen's orientation held."""
        self.scene.set_pen_board_collision(False)
        self._read()
        self.servo.reset(self._q)
        self._v_cmd = np.zeros(2)  # last commanded in-plane velocity, m/s (the field looks half a tick ahead)
        self.ctrl.hold_orientation(self.kin.tip_pose(self._q)[:3, :3])

    def run(self, starts, q_hover, pushes=()) -> list:
        """Execute every start; returns one outcome dict per start (the log is `self.log`)."""
        self.scene.restart(q_hover[0])
        self.begin()
        for i, s in enumerate(starts):
            self.approach(i, np.asarray(s, dtype=float))
            self.results.append(self.run_field(i, pushes))
            if self.on_start_done is not None:
                self.on_start_done(self.scene.time_s)
        self.rest(len(starts) - 1)
        return self.results
