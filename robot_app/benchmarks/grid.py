"""Convergence-map benchmark: ``execute --grid N`` timed as a user runs it.

``python -m robot_app benchmark grid [--n 10] [--workers 2] [--executor process|ray] [--cache DIR] [--out results/grid]``

Target (review issue): ``--grid 10`` on a LASA skill recorded through the robot in <= 3 min on
this 2-core machine, the whole command from process start to its last file. The skill, its
model and the calibration are the execution benchmark's (`robot_app.benchmarks.execute`,
made once in the cache). The command runs as a subprocess; its own ``summary.json`` gives
the counts and the CPU seconds.
"""

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from robot_app.benchmarks.execute import CACHE_DIR, _load, prepare

OUT_DIR = Path("results/grid")
TARGET_WALL_S = 180.0


def add_parser(suites):
    from robot_app.argtypes import int_at_least

    p = suites.add_parser("grid", help="execute --grid N timed end to end (the convergence map)")
    p.add_argument("--n", type=int_at_least(1), default=10, help="grid size N (default: 10)")
    p.add_argument("--workers", type=int_at_least(1), default=2, help="simulation processes (default: 2)")
    p.add_argument("--executor", choices=("process", "ray"), default="process", help="where the starts run")
    p.add_argument("--cache", default=str(CACHE_DIR), help=f"skill, model, calibration (default: {CACHE_DIR})")
    p.add_argument("--out", default=str(OUT_DIR), help=f"results folder (default: {OUT_DIR})")
    p.set_defaults(run=main)


def time_grid(paths, n: int, workers: int, executor: str) -> dict:
    """Run ``execute --grid n`` in a fresh runs folder; wall time, exit status and the summary's figures."""
    with tempfile.TemporaryDirectory(prefix="robot_app_grid_bench_") as runs:
        cmd = [sys.executable, "-m", "robot_app", "execute", str(paths["gshape"]), "--grid", str(n),
               "--calibration", str(paths["calibration"]), "--runs-dir", runs, "--name", "grid",
               "--workers", str(workers), "--executor", executor, "--quiet"]
        load0, t0 = _load(), time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall_s = time.perf_counter() - t0
        if proc.returncode != 0:
            return {"returncode": proc.returncode, "wall_s": wall_s, "stderr": proc.stderr[-2000:]}
        s = json.loads((Path(runs) / "grid" / "summary.json").read_text())
    t_conv = sorted(st["time_to_converge_s"] for st in s["starts"] if st["converged"])
    return {"returncode": 0, "wall_s": wall_s, "n": n, "workers": workers, "executor": executor,
            "grid": s["grid"], "simulated_s": s.get("simulated_s"), "control_hz": s["config"]["control_hz"],
            "time_to_converge_median_s": t_conv[len(t_conv) // 2] if t_conv else None,
            "time_to_converge_max_s": t_conv[-1] if t_conv else None,
            "max_deviation_from_rollout_mm": max(st["max_deviation_from_rollout_mm"] for st in s["starts"]),
            "load_avg": [load0, _load()]}


def format_table(r) -> str:
    lines = [f"## `execute --grid {r['n']}` on the GShape skill (target: whole command <= {TARGET_WALL_S:.0f} s)", "",
             "| executor | workers | control (Hz) | executed | converged | skipped | grid wall (s) | whole command (s) | "
             "CPU-s in simulation | t conv median / max (s) | max dev vs rollout (mm) | load avg |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---|"]
    g = r["grid"]
    lines.append(f"| {r['executor']} | {r['workers']} | {r['control_hz']:g} | {g['executed']} | {g['converged']} | "
                 f"{g['skipped']} | {g['wall_s']:.1f} | {r['wall_s']:.1f} | {g['cpu_s_workers']:.1f} | "
                 f"{r['time_to_converge_median_s']:.1f} / {r['time_to_converge_max_s']:.1f} | "
                 f"{r['max_deviation_from_rollout_mm']:.3f} | {r['load_avg'][0]}-{r['load_avg'][1]} |")
    met = r["wall_s"] <= TARGET_WALL_S and g["converged"] == g["executed"]
    lines += ["", f"target: {'met' if met else 'MISSED'} (machine {os.cpu_count()} CPUs)"]
    return "\n".join(lines)


def main(args):
    import platform

    from robot_app.errors import UserError
    from robot_app.io.atomic import write_bytes_atomic, write_json_atomic
    from robot_app.io.paths import check_output_dir

    cache, out = check_output_dir(args.cache, "--cache"), check_output_dir(args.out, "--out")
    print(f"preparing {cache} (calibrations, demos, models; trained once)", file=sys.stderr)
    paths = prepare(cache)
    print(f"execute --grid {args.n} --workers {args.workers} --executor {args.executor}", file=sys.stderr)
    r = time_grid(paths, args.n, args.workers, args.executor)
    if r["returncode"] != 0:
        raise UserError(f"execute --grid {args.n} failed (exit {r['returncode']}): {r['stderr'].strip().splitlines()[-1:]}")
    table = format_table(r)
    print(table)
    write_json_atomic(out / "results.json", {**r, "machine": platform.platform(), "python": platform.python_version(),
                                             "cpus": os.cpu_count()})
    write_bytes_atomic(out / "table.md", (table + "\n").encode())
    print(f"wrote {out / 'results.json'} and {out / 'table.md'}")
