"""The `record` mode: validate everything first, then simulate and write.

Bad input (unknown shape, malformed CSV, a stroke off the board or out of reach, a missing
calibration) is reported before anything is written. Episodes are written atomically as
they finish; Ctrl-C (or SIGTERM) keeps the finished ones and saves the samples of the one
in progress as ``demo_NNN_partial.npz``.
"""

import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from robot_app.progress import progress_bar
from robot_app.errors import UserError
from robot_app.io import calibration as calio
from robot_app.io import demos as demoio
from robot_app.io.calibration import utc_now
from robot_app.io.paths import check_apart, check_name_length, check_output_dir
from robot_app.robot.kinematics import ARM_JOINTS, TIP_FRAME, URDF_RELATIVE, PandaKinematics, urdf_sha256
from robot_app.sim import guide as guides
from robot_app.sim.recorder import EpisodeBuffer, RecordConfig, check_guide, record_episode
from robot_app.sim.scene import ARM_FRICTION_NM_S, Scene, load_calibration_for_sim
from robot_app.sim_defaults import LASA_SCALE_M_PER_MM

MAX_NOISE = 3.0  # --noise above this (0.9 mm tremor, +-45 % speed) shakes the pen off the board
MIN_EPISODE_SAMPLES = 2  # an episode with fewer samples is not saved

VELOCITY_SOURCE = ("J(q) @ dq: Pinocchio LOCAL_WORLD_ALIGNED pen_tip Jacobian times the measured joint "
                   "velocities, rotated into the calibrated board frame")


# ----- record -------------------------------------------------------------------------------
@dataclass(frozen=True)
class RecordRequest:
    """Everything the record mode was asked for."""

    source: str  # lasa:<Shape>[:i], a .csv path, keyboard or mouse
    skill: str = None  # folder name under demos_root (default: derived from the source)
    demos_root: Path = Path("demos")
    calibration_path: Path = calio.DEFAULT_PATH
    rate_hz: float = 100.0
    scale_m_per_mm: float = LASA_SCALE_M_PER_MM
    center_board_m: tuple = (0.0, 0.0)
    speed_m_s: float = guides.DEFAULT_SPEED_M_S
    noise: float = 0.0
    seed: int = 0
    force: bool = False
    gui: bool = False
    progress: bool = True
    teleop_speed_m_s: float = 0.08  # teleop: hand speed of held keys, m/s
    draw_speed_m_s: float = 0.3  # teleop: speed cap of the hand following a drawn path, m/s
    stroke_per_episode: bool = True  # teleop: pointer down starts an episode, pointer up ends and saves it
    host: str = "127.0.0.1"  # browser pad: interface to bind
    port: int = 0  # browser pad: port (0: a free one)
    trace: Path = None  # teleop: write a timing trace (JSON) here, for benchmark teleop

    def __post_init__(self):
        for name, value in (("--scale", self.scale_m_per_mm), ("--rate-hz", self.rate_hz),
                            ("--speed", self.speed_m_s)):
            if not (math.isfinite(value) and value > 0):
                raise UserError(f"{name} {value:g}: must be a positive number")
        if not (math.isfinite(self.noise) and 0 <= self.noise <= MAX_NOISE):
            raise UserError(f"--noise {self.noise:g}: must be between 0 and {MAX_NOISE:g} (1 = 0.3 mm tremor and "
                            f"+-15 % speed; more shakes the pen off the board)")
        if not all(math.isfinite(c) for c in self.center_board_m):
            raise UserError(f"--center {self.center_board_m}: must be finite numbers")
        if self.seed < 0:
            raise UserError(f"--seed {self.seed}: must be >= 0")


def default_skill_name(source: str) -> str:
    """``lasa:GShape:2 -> GShape``, ``strokes/s1.csv -> s1``, ``keyboard -> keyboard``."""
    kind, arg = guides.parse_source(source)
    if kind == "lasa":
        return arg.split(":")[0]
    if kind == "path":
        return Path(arg).stem
    return kind


def build_guides(req: RecordRequest) -> list:
    """The guide strokes of a non-interactive source, noise applied (seeded per episode)."""
    kind, arg = guides.parse_source(req.source)
    if kind == "lasa":
        base = guides.lasa_guides(arg, req.scale_m_per_mm, req.center_board_m)
    elif kind == "path":
        base = [guides.csv_guide(arg, req.speed_m_s)]
    else:
        raise UserError(f"--source {kind} is interactive")
    return [guides.add_noise(g, req.noise, np.random.default_rng([req.seed, i])) for i, g in enumerate(base)]


def session_meta(req: RecordRequest, skill: str, cal: calio.Calibration, config: RecordConfig, kin) -> dict:
    """meta.json of a skill folder (without the episode list)."""
    return {
        "schema": demoio.SCHEMA,
        "schema_version": demoio.SCHEMA_VERSION,
        "skill": skill,
        "created_utc": utc_now(),
        "robot": {"name": "Franka Emika Panda (simulated, PyBullet)", "urdf": f"pybullet_data/{URDF_RELATIVE}",
                  "urdf_sha256": urdf_sha256(kin.urdf_path), "arm_joints": list(ARM_JOINTS),
                  "tool": {"frame": TIP_FRAME, "offset_from_panda_hand_m": kin.pen_offset_m,
                           "tip_radius_m": cal.pen_tip_radius_m}, "base_frame": "panda_link0"},
        "frame": "board: u right, v up (facing the board), origin at the board centre, metres",
        "arrays": demoio.ARRAY_UNITS,
        "sample_rate_hz": config.rate_hz,
        "sim_rate_hz": config.sim_hz,
        "velocity_source": VELOCITY_SOURCE,
        "recorder": {"mode": "kinesthetic-style: compliant arm (gravity-compensated torque control, motors off), "
                             "virtual hand = fixed constraint dragging the pen along the guide; pen-board "
                             "collisions filtered, tip held on the calibrated plane by the hand",
                     "hand_max_force_n": config.hand_max_force_n, "arm_friction_nm_s_rad": ARM_FRICTION_NM_S,
                     "settle_s": config.settle_s},
        "calibration": {"path": str(req.calibration_path), "sha256": calio.file_sha256(req.calibration_path),
                        "created_utc": cal.created_utc, "T_base_board": cal.board.T_world_board.tolist(),
                        "size_m": cal.board.size_m.tolist()},
        "guide": {"source": req.source, "scale_m_per_mm": req.scale_m_per_mm,
                  "center_board_m": list(req.center_board_m), "speed_m_s": req.speed_m_s, "noise": req.noise,
                  "seed": req.seed},
    }


def episode_info(source: str, req: RecordRequest, cal_sha: str) -> dict:
    return {"source": source, "seed": req.seed, "noise": req.noise, "created_utc": utc_now(),
            "calibration_sha256": cal_sha}


def save_buffer(writer, buffer: EpisodeBuffer, info: dict, partial: bool):
    """Write an episode if it has at least `MIN_EPISODE_SAMPLES` samples; returns the path or None."""
    if len(buffer) < MIN_EPISODE_SAMPLES:
        return None
    return writer.write_episode(buffer.arrays(), info, partial=partial)


def check_sample_counts(all_guides, config: RecordConfig) -> None:
    """Refuse a sample rate that leaves a guide with fewer than `MIN_EPISODE_SAMPLES` samples.

    Such an episode would not be saved (`save_buffer`), so the session would end having
    recorded nothing while it reported the guides as recorded.
    """
    for g in all_guides:
        n = config.samples_of(g.duration_s)
        if n < MIN_EPISODE_SAMPLES:
            raise UserError(f"--rate-hz {config.rate_hz:g}: guide {g.source} ({g.duration_s:.2f} s) would give "
                            f"{n} sample(s), need at least {MIN_EPISODE_SAMPLES}; raise --rate-hz (default 100)")


def skill_folder(req: RecordRequest) -> Path:
    """``demos_root/skill``, checked as an output path before anything else is done."""
    skill = req.skill or default_skill_name(req.source)
    if not skill or "/" in skill or skill.startswith("."):
        raise UserError(f"--skill {skill!r}: expected a plain folder name")
    check_name_length(skill, "--skill")
    check_output_dir(req.demos_root, "--demos-dir")
    folder = Path(req.demos_root) / skill
    if folder.exists() and not folder.is_dir():
        raise UserError(f"--demos-dir {folder}: exists and is not a folder")
    if req.trace is not None:  # the CLI checks it too, before a window opens
        check_apart(req.trace, "--trace", folders=[req.demos_root], files=[req.calibration_path, req.source])
    return folder


def run_record(req: RecordRequest, views=None) -> dict:
    """Record a skill from `req.source`; returns a summary dict (folder, files, timing).

    `views`: for an interactive source, its view processes if already started
    (`robot_app.teleop.run.start_views`).
    """
    folder = skill_folder(req)
    skill = folder.name
    cal, scene_config = load_calibration_for_sim(req.calibration_path)
    config = RecordConfig(rate_hz=req.rate_hz, sim_hz=scene_config.sim_hz)
    kind, _ = guides.parse_source(req.source)
    kin = PandaKinematics(pen_offset_m=cal.pen_offset_m)
    if kind in guides.INTERACTIVE_SOURCES:
        from robot_app.teleop.run import run_teleop_session

        cal_sha = calio.file_sha256(req.calibration_path)
        return run_teleop_session(req, kind, folder, cal, scene_config, config, kin,
                                  session_meta(req, skill, cal, config, kin), lambda: episode_info(kind, req, cal_sha),
                                  views=views)
    all_guides = build_guides(req)
    check_sample_counts(all_guides, config)
    q_starts = [check_guide(kin, cal.board, g) for g in all_guides]
    scene_config = replace(scene_config, gui=req.gui)
    cal_sha = calio.file_sha256(req.calibration_path)
    total = sum(config.samples_of(g.duration_s) for g in all_guides)
    written, wall0 = [], time.perf_counter()
    writer = demoio.DemoWriter(folder, session_meta(req, skill, cal, config, kin), force=req.force)
    try:
        with writer, Scene(scene_config) as scene, \
                progress_bar(total, f"record {skill}", "sample", disable=not req.progress) as bar:
            for g, q0 in zip(all_guides, q_starts):
                buffer = EpisodeBuffer()
                try:
                    record_episode(scene, kin, cal.board, g, config, q0, buffer, on_sample=bar.update)
                except KeyboardInterrupt:
                    path = save_buffer(writer, buffer, episode_info(g.source, req, cal_sha), partial=True)
                    if path is not None:
                        print(f"interrupted: kept {len(written)} finished episode(s); partial episode saved as {path}",
                              file=sys.stderr)
                    raise
                written.append(save_buffer(writer, buffer, episode_info(g.source, req, cal_sha), partial=False))
    except KeyboardInterrupt:
        if writer.kept_in is not None:
            print(f"interrupted --force: the old demos of {folder} are back in place; this session's episodes are "
                  f"in {writer.kept_in}", file=sys.stderr)
        raise
    return {"folder": folder, "files": written, "wall_s": time.perf_counter() - wall0,
            "sim_s": sum(g.duration_s + config.settle_s for g in all_guides)}
