"""Execution benchmark: accuracy on the board, control-step time, video speed, demo end to end.

``python -m robot_app benchmark execute [--cache DIR] [--out results/execute] [--demo]``

Targets (issue 4):
- executed pen path vs the field's own RK4 rollout from the same start <= 1 mm (max path
  distance both ways; for a pushed start, before the push one way, after it both ways
  against the rollout from the release point); off the plane <= 0.1 mm; every start within
  2 mm of the goal;
- control step (field evaluation + FK + Jacobian + DLS) median <= 0.2 ms, each part shown;
- review video (1280x720, 30 fps) render time <= 0.5x its duration on 2 idle cores; the table
  gives each part's CPU time per frame (robot view, board view, composing, encoder) and the
  wall time with the load beside it (``--video-only`` measures only this);
- ``demo`` end to end <= 5 min on 2 cores, and a second ``demo`` with nothing changed (it
  reuses the run) <= 20 s (``--demo``; runs both in a fresh folder).

Starts that fail the pre-motion checks (e.g. a demo start from which the learned field's own
path leaves the board) are skipped and listed, not executed.

The cache folder holds what the cases need and is made on first use: a calibration of the
default board and of a moved, tilted one (touch calibrations), the GShape skill recorded
through the robot, and models learned from it and from LASA Multi_Models_1. The machine's
load average is recorded with every case: on a shared machine timings depend on it.
"""

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

OUT_DIR = Path("results/execute")
CACHE_DIR = Path(".bench_cache/execute")
TARGET_DEV_MM = 1.0
TARGET_OFF_PLANE_MM = 0.1
TARGET_FINAL_MM = 2.0
TARGET_STEP_US = 200.0
TARGET_VIDEO_RATIO = 0.5
TARGET_DEMO_S = 300.0
TARGET_DEMO_AGAIN_S = 20.0
MICRO_TICKS = 3000  # control steps timed in isolation
MOVED_BOARD = ((0.57, 0.04, 0.72), 30.0, 5.0)  # centre (m), tilt, yaw (deg) of the moved board


def add_parser(suites):
    from robot_app.argtypes import int_at_least

    p = suites.add_parser("execute", help="execution accuracy, control-step time, video speed, demo time")
    p.add_argument("--cache", default=str(CACHE_DIR), help=f"models, demos, calibrations (default: {CACHE_DIR})")
    p.add_argument("--out", default=str(OUT_DIR), help=f"results folder (default: {OUT_DIR})")
    p.add_argument("--workers", type=int_at_least(1), default=2, help="video render processes (default: 2)")
    p.add_argument("--no-video", action="store_true", help="skip the video measurement")
    p.add_argument("--video-only", action="store_true", help="only the video measurement")
    p.add_argument("--demo", action="store_true", help="also time `python -m robot_app demo` in a fresh folder")
    p.set_defaults(run=main)


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def prepare(cache: Path, video_only: bool = False) -> dict:
    """Make (once) the calibrations, recorded demos and models the cases use (the video case: only GShape's)."""
    from robot_app.geometry import BoardFrame, upright_board_transform
    from robot_app.modes.learn import learn
    from robot_app.sim.scene import default_board
    from robot_app.modes.calibrate import run_calibrate
    from robot_app.modes.record import RecordRequest, run_record

    paths = {"calibration": cache / "calibration" / "board.json", "moved": cache / "calibration" / "moved.json",
             "demos": cache / "demos" / "GShape", "gshape": cache / "models" / "GShape.pt",
             "mm1": cache / "models" / "lasa_Multi_Models_1.pt"}
    if not paths["calibration"].is_file():
        run_calibrate(paths["calibration"], default_board(), default_board(), progress=False)
    if not paths["moved"].is_file() and not video_only:
        centre, tilt, yaw = MOVED_BOARD
        moved = BoardFrame(upright_board_transform(centre, tilt, yaw), default_board().size_m)
        run_calibrate(paths["moved"], moved, default_board(), progress=False)
    if not (paths["demos"] / "meta.json").is_file():
        run_record(RecordRequest(source="lasa:GShape", demos_root=paths["demos"].parent,
                                 calibration_path=paths["calibration"], progress=False))
    if not paths["gshape"].is_file():
        learn(paths["gshape"], source_folder=str(paths["demos"]), figure=False, progress=False, print_fn=lambda *_: 0)
    if not paths["mm1"].is_file() and not video_only:
        learn(paths["mm1"], lasa_shape="Multi_Models_1", figure=False, progress=False, print_fn=lambda *_: 0)
    return paths


def cases(paths, runs: Path):
    from robot_app.modes.execute import ExecuteRequest

    common = dict(runs_root=runs, progress=False, force=True, skip_infeasible=True)
    yield ("GShape skill (recorded through the robot): 7 demo starts + 3 random + 1 push",
           ExecuteRequest(model_path=paths["gshape"], from_demos=True, random=3, calibration_path=paths["calibration"],
                          name="gshape", video=False, **common), "push_last")
    yield ("LASA Multi_Models_1 (the paper's robot experiment): 4 random starts",
           ExecuteRequest(model_path=paths["mm1"], random=4, calibration_path=paths["calibration"], name="paper",
                          video=False, **common), None)
    yield ("GShape skill retargeted to goal (0.05, -0.03) on a moved, tilted board (calibration only): 3 random",
           ExecuteRequest(model_path=paths["gshape"], random=3, goal=(0.05, -0.03), calibration_path=paths["moved"],
                          name="moved", video=False, **common), None)


def run_case(name, req, push_mode):
    """Execute one case; returns a row and the summary."""
    from dataclasses import replace

    from robot_app.modes.demo import _planned_starts, push_towards_centre
    from robot_app.modes.execute import run_execute

    if push_mode == "push_last":
        starts, labels = _planned_starts(req)
        req = replace(req, starts=tuple(map(tuple, starts)), start_labels=tuple(labels), from_demos=False, random=0,
                      pushes=(push_towards_centre(starts[-1], index=len(starts) - 1),))
    load0, wall = _load(), time.perf_counter()
    s = run_execute(req, print_fn=lambda *_: None)
    wall = time.perf_counter() - wall
    st = s["starts"]
    cs = s["control_step"]
    row = {"case": name, "starts": len(st), "skipped": len(s["skipped_starts"]),
           "skipped_why": [x["reason"] for x in s["skipped_starts"]], "converged": sum(x["converged"] for x in st),
           "max_final_mm": max(x["final_error_mm"] for x in st),
           "max_dev_mm": max(x["max_deviation_from_rollout_mm"] for x in st),
           "max_off_plane_mm": max(x["max_off_plane_mm"] for x in st),
           "peak_joint_ratio": max(x["peak_joint_speed_ratio"] for x in st),
           "max_time_to_converge_s": max(x["time_to_converge_s"] for x in st) if all(x["converged"] for x in st)
           else None,
           "step_median_us": cs["median_us"], "field_us": cs["field_median_us"], "fk_jac_us": cs["kinematics_median_us"],
           "dls_us": cs["dls_median_us"], "sim_s": s["simulated_s"], "wall_s": wall, "load_avg": [load0, _load()],
           "folder": s["folder"]}
    return row, s


def micro_step(paths) -> dict:
    """The control step alone, repeated at board postures of the GShape skill: total and parts, us."""
    import numpy as np
    import torch

    from robot_app.board_model import default_placement, load_board_model
    from robot_app.io.calibration import load_calibration
    from robot_app.robot.control import PlaneController
    from robot_app.robot.field import BoardField
    from robot_app.robot.ik import solve_tip_ik
    from robot_app.robot.kinematics import PandaKinematics

    torch.set_num_threads(1)
    cal = load_calibration(paths["calibration"])
    model = load_board_model(paths["gshape"], allow_uncertified=False)
    field = BoardField(model, default_placement(model))
    kin = PandaKinematics(pen_offset_m=cal.pen_offset_m)
    ctrl = PlaneController(kin, cal.board)
    rng = np.random.default_rng(0)
    qs = [solve_tip_ik(kin, cal.board.board_to_world(p), -cal.board.normal_world).q_rad
          for p in rng.uniform([-0.15, -0.12], [0.15, 0.12], size=(10, 2))]
    ctrl.hold_orientation(kin.tip_pose(qs[0])[:3, :3])
    total, fld, kinem, dls = [], [], [], []
    for k in range(MICRO_TICKS):
        step = ctrl.field_step(qs[k % len(qs)], field)
        total.append(step.total_s)
        fld.append(step.field_s)
        kinem.append(step.kinematics_s)
        dls.append(step.solve_s)
    us = lambda x: float(np.median(x) * 1e6)  # noqa: E731
    return {"ticks": MICRO_TICKS, "median_us": us(total), "p95_us": float(np.percentile(total, 95) * 1e6),
            "field_us": us(fld), "fk_jac_us": us(kinem), "dls_us": us(dls), "load_avg": _load()}


VIDEO_PARTS = (("robot_view_ms", "robot view"), ("board_view_ms", "board view"), ("compose_ms", "compose + caption"),
               ("encode_ms", "H.264 encoder"))  # CPU ms per video frame, as render_videos reports them


def video_case(runs: Path, paths, workers) -> dict:
    """A short GShape run (2 seeded random starts) with its review video: time per part and wall vs duration."""
    from robot_app.modes.execute import ExecuteRequest, run_execute

    load0 = _load()
    req = ExecuteRequest(model_path=paths["gshape"], random=2, seed=1, calibration_path=paths["calibration"],
                         runs_root=runs, name="video", force=True, video=True, workers=workers, progress=False)
    s = run_execute(req, print_fn=lambda *_: None)
    v = s["video"]
    cpu_ms = sum(v[k] for k, _ in VIDEO_PARTS)
    frame_ms = 1e3 / v["fps"]
    return {**{k: v[k] for k in ("frames", "video_s", "wall_s", "wall_over_duration", "workers", "files", "width",
                                  "height", "fps", "robot_view_every", "robot_view_ms_per_render")},
            **{k: v[k] for k, _ in VIDEO_PARTS}, "cpu_ms_per_frame": cpu_ms,
            "cpu_over_duration_2_cores": cpu_ms / (2 * frame_ms), "load_avg": [load0, _load()]}


def demo_case() -> dict:
    """`python -m robot_app demo` in a fresh folder (calibration, recording, training, execution, video), then again."""
    load0 = _load()
    walls, codes, tails = [], [], []
    with tempfile.TemporaryDirectory(prefix="robot_app_demo_") as tmp:
        env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
        for _ in range(2):  # the second finds the first's run up to date
            wall = time.perf_counter()
            proc = subprocess.run([sys.executable, "-m", "robot_app", "demo", "--quiet"], cwd=tmp, env=env,
                                  capture_output=True, text=True)
            walls.append(time.perf_counter() - wall)
            codes.append(proc.returncode)
            tails.append(proc.stdout.strip().splitlines()[-3:])
    return {"wall_s": walls[0], "again_wall_s": walls[1], "returncode": max(codes), "stdout_tail": tails,
            "load_avg": [load0, _load()]}


def _num(x, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def video_table(v) -> str:
    """The review video's cost: CPU ms per frame of each part, and render time over video duration."""
    frame_ms = 1e3 / v["fps"]
    head = " | ".join(name for _, name in VIDEO_PARTS)
    cells = " | ".join(f"{v[k]:.1f}" for k, _ in VIDEO_PARTS)
    return "\n".join([
        f"## Review video {v['width']}x{v['height']} @ {v['fps']} fps (target: render time <= {TARGET_VIDEO_RATIO}x "
        f"the duration on 2 idle cores)", "",
        f"CPU ms per video frame (one frame lasts {frame_ms:.1f} ms); the robot view is rendered every "
        f"{v['robot_view_every']} frames ({v['robot_view_ms_per_render']:.0f} ms per render). 'CPU / duration' is "
        f"the parts' CPU time spread over 2 cores, what an idle machine's wall time would be; 'wall / duration' is "
        f"what this run took beside the other work (load).", "",
        f"| {head} | total CPU | CPU / duration (2 cores) | frames | wall (s) | wall / duration | render processes "
        f"| load avg |", "|" + "---:|" * (len(VIDEO_PARTS) + 7) + "---|",
        f"| {cells} | {v['cpu_ms_per_frame']:.1f} | {v['cpu_over_duration_2_cores']:.2f} | {v['frames']} | "
        f"{v['wall_s']:.1f} | {v['wall_over_duration']:.2f} | {v['workers']} | {v['load_avg'][0]}-{v['load_avg'][1]} |"])


def format_table(rows, micro, video, demo) -> str:
    lines = [f"## Execution (targets: path vs rollout <= {TARGET_DEV_MM} mm, off plane <= {TARGET_OFF_PLANE_MM} mm, "
             f"final <= {TARGET_FINAL_MM} mm)", "",
             "| case | starts run | skipped | converged | max final (mm) | max dev vs rollout (mm) | max off plane (mm) | "
             "peak joint speed / limit | slowest convergence (s) | step median (us) | field (us) | FK+J (us) | "
             "DLS (us) | sim (s) | wall (s) | load avg |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['starts']} | {r['skipped']} | {r['converged']} | {r['max_final_mm']:.3f} | {r['max_dev_mm']:.3f} | "
                     f"{r['max_off_plane_mm']:.4f} | {r['peak_joint_ratio']:.2f} | {_num(r['max_time_to_converge_s'], '.1f')} | "
                     f"{r['step_median_us']:.0f} | {r['field_us']:.0f} | {r['fk_jac_us']:.0f} | {r['dls_us']:.0f} | "
                     f"{r['sim_s']:.1f} | {r['wall_s']:.1f} | {r['load_avg'][0]}-{r['load_avg'][1]} |")
    for r in rows:
        lines += [f"- skipped in '{r['case'][:40]}...': {why}" for why in r["skipped_why"]]
    lines += ["", f"## Control step in isolation ({micro['ticks']} steps, GShape skill; target median <= "
                  f"{TARGET_STEP_US:.0f} us)", "",
              "| median (us) | p95 (us) | field eval (us) | FK + Jacobian (us) | twist + DLS + limits (us) | load avg |",
              "|---:|---:|---:|---:|---:|---:|",
              f"| {micro['median_us']:.0f} | {micro['p95_us']:.0f} | {micro['field_us']:.0f} | {micro['fk_jac_us']:.0f} | "
              f"{micro['dls_us']:.0f} | {micro['load_avg']} |"]
    if video:
        lines += ["", video_table(video)]
    if demo:
        lines += ["", f"## `python -m robot_app demo` in a fresh folder (target <= {TARGET_DEMO_S:.0f} s; again with "
                      f"nothing changed <= {TARGET_DEMO_AGAIN_S:.0f} s)", "",
                  f"wall {demo['wall_s']:.0f} s, again {demo['again_wall_s']:.1f} s, exit status {demo['returncode']}, "
                  f"load avg {demo['load_avg'][0]}-{demo['load_avg'][1]}"]
    ok = {"path vs rollout": all(r["max_dev_mm"] <= TARGET_DEV_MM for r in rows),
          "off plane": all(r["max_off_plane_mm"] <= TARGET_OFF_PLANE_MM for r in rows),
          "final error": all(r["max_final_mm"] <= TARGET_FINAL_MM and r["converged"] == r["starts"] for r in rows),
          "control step": micro["median_us"] <= TARGET_STEP_US}
    if video:
        ok["video (CPU on 2 cores)"] = video["cpu_over_duration_2_cores"] <= TARGET_VIDEO_RATIO
    if demo:
        ok["demo"] = demo["wall_s"] <= TARGET_DEMO_S and demo["returncode"] == 0
        ok["demo again"] = demo["again_wall_s"] <= TARGET_DEMO_AGAIN_S
    lines += ["", "targets: " + ", ".join(f"{k} {'met' if v else 'MISSED'}" for k, v in ok.items()),
              f"(2 cores shared with other work: load averages above; machine {os.cpu_count()} CPUs)"]
    return "\n".join(lines)


def main(args):
    import platform

    from robot_app.io.atomic import write_bytes_atomic, write_json_atomic

    from robot_app.io.paths import check_output_dir

    cache, out = check_output_dir(args.cache, "--cache"), check_output_dir(args.out, "--out")
    print(f"preparing {cache} (calibrations, demos, models; trained once)", file=sys.stderr)
    paths = prepare(cache, video_only=args.video_only)
    runs = cache / "runs"
    if args.video_only:
        print("video", file=sys.stderr)
        video = video_case(runs, paths, args.workers)
        table = video_table(video)
        print(table)
        write_json_atomic(out / "video.json", {"video": video, "machine": platform.platform(), "cpus": os.cpu_count()})
        write_bytes_atomic(out / "video.md", (table + "\n").encode())
        print(f"wrote {out / 'video.json'} and {out / 'video.md'}")
        return
    rows = []
    for name, req, push_mode in cases(paths, runs):
        print(f"case: {name}", file=sys.stderr)
        rows.append(run_case(name, req, push_mode)[0])
    print("control step in isolation", file=sys.stderr)
    micro = micro_step(paths)
    video = None
    if not args.no_video:
        print("video", file=sys.stderr)
        video = video_case(runs, paths, args.workers)
    demo = demo_case() if args.demo else None
    table = format_table(rows, micro, video, demo)
    print(table)
    write_json_atomic(out / "results.json", {"cases": rows, "control_step_isolated": micro, "video": video,
                                             "demo": demo, "machine": platform.platform(),
                                             "python": platform.python_version(), "cpus": os.cpu_count()})
    write_bytes_atomic(out / "table.md", (table + "\n").encode())
    print(f"wrote {out / 'results.json'} and {out / 'table.md'}")
