"""Recording benchmark: calibration accuracy, recorded path vs guide, real-time factor.

``python -m robot_app benchmark record [--shapes A,B] [--demos 0,3] [--out results/record]``

Targets (issue 3): recorded pen path within 1 mm of the guide in the plane and 0.5 mm off the
plane; recording at >= 5x real time headless (a 10 s stroke in <= 2 s wall).

In-plane deviation is a path distance, measured both ways and exactly against segments:
every recorded sample to the guide's polyline, and every point of the (densely sampled)
guide to the recorded polyline; the larger is reported. The guide is the path the hand
followed (noise included). Off-plane is the recorded tip height above the calibrated plane,
and against the simulator's true board.
"""

import time
from pathlib import Path

OUT_DIR = Path("results/record")
DEFAULT_SHAPES = ("GShape", "Sshape", "Angle", "Multi_Models_1", "WShape")
DEFAULT_DEMOS = (0, 3, 6)
TARGET_IN_PLANE_MM = 1.0
TARGET_OFF_PLANE_MM = 0.5
TARGET_REALTIME = 5.0
GUIDE_DENSE_S = 0.001  # guide sampling for the path distance, s


def add_parser(suites):
    p = suites.add_parser("record", help="calibration accuracy, recorded path vs guide, real-time factor")
    p.add_argument("--shapes", default=",".join(DEFAULT_SHAPES), help="comma-separated LASA shapes")
    p.add_argument("--demos", default=",".join(map(str, DEFAULT_DEMOS)), help="comma-separated demo indices")
    p.add_argument("--out", default=str(OUT_DIR), help="results folder (default: results/record)")
    p.set_defaults(run=main)


def path_deviation_mm(recorded_uv, guide):
    """Max in-plane path distance (both directions) between a recorded path and a guide, mm."""
    import numpy as np

    from robot_app.geometry import point_to_polyline_distance

    dense = guide.position(np.arange(0.0, guide.duration_s + GUIDE_DENSE_S / 2, GUIDE_DENSE_S))
    to_guide = point_to_polyline_distance(recorded_uv, dense).max()
    to_record = point_to_polyline_distance(dense, recorded_uv).max()
    return float(max(to_guide, to_record) * 1e3)


def _calibration_rows(kin):
    import numpy as np

    from robot_app.geometry import BoardFrame, upright_board_transform
    from robot_app.sim.calibrate import calibrate_board
    from robot_app.sim.scene import Scene, SceneConfig, default_board

    cases = {"default board": default_board(),
             "unknown pose (tilt 28 deg, yaw 4 deg, moved 32 mm)":
                 BoardFrame(upright_board_transform([0.58, 0.02, 0.73], 28.0, 4.0), default_board().size_m)}
    rows, cal_default = [], None
    for name, truth in cases.items():
        with Scene(SceneConfig(board=truth)) as scene:
            wall = time.perf_counter()
            cal = calibrate_board(scene, kin, default_board())
            wall = time.perf_counter() - wall
            sim_s = scene.time_s
        angle = float(np.degrees(np.arccos(np.clip(cal.board.normal_world @ truth.normal_world, -1, 1))))
        offset = float((cal.board.origin_world - truth.origin_world) @ truth.normal_world * 1e3)
        rows.append({"case": name, "normal_err_deg": angle, "plane_offset_err_mm": offset,
                     "fit_rms_mm": cal.fit_rms_m * 1e3, "touches": len(cal.points_base_m), "sim_s": sim_s,
                     "wall_s": wall})
        cal_default = cal_default or cal
    return rows, cal_default


def _record_row(scene, kin, cal, guide, config):
    import numpy as np

    from robot_app.sim.recorder import EpisodeBuffer, check_guide, record_episode

    q0 = check_guide(kin, cal.board, guide)
    wall = time.perf_counter()
    a = record_episode(scene, kin, cal.board, guide, config, q0, EpisodeBuffer()).arrays()
    wall = time.perf_counter() - wall
    sim_s = a["t_s"][-1]
    true_w = scene.config.board.world_to_board_uvw(a["tip_world_m"])[:, 2]
    fk_err = np.abs(kin.tip_positions(a["q_rad"]) - a["tip_world_m"]).max()
    return {"source": guide.source, "duration_s": float(sim_s), "samples": len(a["t_s"]),
            "in_plane_dev_mm": path_deviation_mm(a["p_board_m"], guide),
            "off_plane_mm": float(np.abs(a["w_board_m"]).max() * 1e3),
            "off_true_plane_mm": float(np.abs(true_w).max() * 1e3),
            "time_aligned_lag_mm": float(np.linalg.norm(a["p_board_m"] - a["guide_board_m"], axis=1).max() * 1e3),
            "min_joint_margin_rad": float(kin.joint_margin_rad(a["q_rad"]).min()),
            "fk_recheck_m": float(fk_err), "wall_s": wall, "realtime_x": float(sim_s / wall)}


def _guides(shapes, demos):
    import numpy as np

    from robot_app.sim.guide import Guide, add_noise, lasa_guides, min_jerk_guide

    out = []
    for shape in shapes:
        for i in demos:
            out.extend(lasa_guides(f"{shape}:{i}"))
    g = lasa_guides("GShape:0")[0]
    out.append(Guide("lasa:GShape:0 slowed to 10 s", g.t_s * (10.0 / g.duration_s), g.p_board_m))
    out.append(add_noise(lasa_guides("Sshape:0")[0], 1.0, np.random.default_rng(0)))
    theta = np.linspace(0, 2 * np.pi, 400)
    circle = np.column_stack([0.08 * np.cos(theta), 0.08 * np.sin(theta)])
    out.append(min_jerk_guide("circle r=80 mm, min-jerk 0.1 m/s", circle, 0.1))
    return out


def format_table(cal_rows, rec_rows) -> str:
    lines = ["## Calibration (5 touches, nominal = default board)", "",
             "| case | normal err (deg) | plane offset err (mm) | fit rms (mm) | sim (s) | wall (s) |",
             "|---|---:|---:|---:|---:|---:|"]
    for r in cal_rows:
        lines.append(f"| {r['case']} | {r['normal_err_deg']:.4f} | {r['plane_offset_err_mm']:+.4f} | "
                     f"{r['fit_rms_mm']:.4f} | {r['sim_s']:.1f} | {r['wall_s']:.2f} |")
    lines += ["", f"## Recording (targets: in-plane <= {TARGET_IN_PLANE_MM} mm, off-plane <= {TARGET_OFF_PLANE_MM} mm, "
                  f">= {TARGET_REALTIME}x real time)", "",
              "| guide | dur (s) | in-plane dev (mm) | off plane (mm) | off true plane (mm) | hand lag (mm) | "
              "min joint margin (rad) | wall (s) | x real time |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rec_rows:
        lines.append(f"| {r['source']} | {r['duration_s']:.2f} | {r['in_plane_dev_mm']:.4f} | {r['off_plane_mm']:.4f} | "
                     f"{r['off_true_plane_mm']:.4f} | {r['time_aligned_lag_mm']:.3f} | {r['min_joint_margin_rad']:.2f} | "
                     f"{r['wall_s']:.2f} | {r['realtime_x']:.1f} |")
    worst_in = max(r["in_plane_dev_mm"] for r in rec_rows)
    worst_off = max(r["off_plane_mm"] for r in rec_rows)
    slowest = min(r["realtime_x"] for r in rec_rows)
    ok = worst_in <= TARGET_IN_PLANE_MM and worst_off <= TARGET_OFF_PLANE_MM and slowest >= TARGET_REALTIME
    lines += ["", f"worst in-plane {worst_in:.4f} mm, worst off-plane {worst_off:.4f} mm, slowest "
                  f"{slowest:.1f}x real time: {'all targets met' if ok else 'TARGET MISSED'}"]
    return "\n".join(lines)


def main(args):
    import platform

    from robot_app.io.atomic import write_bytes_atomic, write_json_atomic
    from robot_app.robot.kinematics import PandaKinematics
    from robot_app.sim.recorder import RecordConfig
    from robot_app.progress import progress_bar
    from robot_app.sim.scene import Scene

    from robot_app.errors import UserError
    from robot_app.io.paths import check_output_dir

    check_output_dir(args.out, "--out")
    shapes = [s for s in args.shapes.split(",") if s]
    try:
        demos = [int(i) for i in args.demos.split(",") if i]
    except ValueError:
        raise UserError(f"--demos {args.demos!r}: expected comma-separated integers") from None
    kin = PandaKinematics()
    cal_rows, cal = _calibration_rows(kin)
    guides = _guides(shapes, demos)
    config = RecordConfig()
    rec_rows = []
    with Scene() as scene, progress_bar(len(guides), "benchmark record", "stroke") as bar:
        for g in guides:
            rec_rows.append(_record_row(scene, kin, cal, g, config))
            bar.update()
    table = format_table(cal_rows, rec_rows)
    print(table)
    out = Path(args.out)
    write_json_atomic(out / "results.json", {"calibration": cal_rows, "recording": rec_rows,
                                             "targets": {"in_plane_mm": TARGET_IN_PLANE_MM,
                                                         "off_plane_mm": TARGET_OFF_PLANE_MM,
                                                         "realtime_x": TARGET_REALTIME},
                                             "machine": platform.platform(), "python": platform.python_version()})
    write_bytes_atomic(out / "table.md", (table + "\n").encode())
    print(f"wrote {out / 'results.json'} and {out / 'table.md'}")
