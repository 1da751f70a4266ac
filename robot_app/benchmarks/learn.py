"""Learning-time benchmark: ``learn --lasa SHAPE`` timed as a user runs it, one process per shape.

``python -m robot_app benchmark learn [--shapes A,B] [--preset tuned] [--seed 0] [--out results/learn]``

Targets (learning issue, parts 2 and 3): ``python -m robot_app learn --lasa SHAPE -o m.pt`` (7
demos, default preset) completes in <= 10 s wall, process start to certified model file, as the
median over the 30 shapes on this 2-core machine; ``--preset accurate`` in <= 30 s (each
preset's ``learn_budget_s``). The shapes run one after another (nothing
else of this benchmark runs beside them); each row gives the process's wall and CPU time and
the split `learn` prints (startup, energy, dynamics, certificate, files in place).
"""

import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from robot_app.benchmarks.execute import _load

OUT_DIR = Path("results/learn")
SPLIT_LINE = re.compile(r"^time \(wall s\): (.*?) \(startup")


def target_median_wall_s(preset: str) -> float:
    """The median wall time per shape that `preset` is held to, seconds; a baseline method gets the default's."""
    from robot_app.ds.config import PRESETS, Preset

    return PRESETS.get(preset, Preset)().learn_budget_s


def add_parser(suites):
    from robot_app.argtypes import int_at_least

    p = suites.add_parser("learn", help="learn --lasa SHAPE timed end to end, one process per shape")
    p.add_argument("--shapes", help="comma-separated shape names (default: all 30)")
    p.add_argument("--preset", default="tuned", help="preset or method (default: tuned)")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="training seed (default: 0)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="passed on to learn, e.g. --set train.iterations=500 (repeatable)")
    p.add_argument("--out", default=str(OUT_DIR), help=f"results folder (default: {OUT_DIR})")
    p.set_defaults(run=main)


def parse_split(stdout: str) -> dict:
    """The ``time (wall s): startup 2.5, energy 3.7, ...`` line of `learn` as {name: seconds}."""
    for line in stdout.splitlines():
        m = SPLIT_LINE.match(line)
        if m:
            return {k.strip(): float(v) for k, _, v in (part.strip().rpartition(" ") for part in m.group(1).split(","))}
    return {}


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def time_learn(shape: str, preset: str, seed: int, folder: Path, overrides=()) -> dict:
    """One ``learn --lasa shape`` process: wall and CPU seconds, exit status, split, certificate."""
    model = folder / f"{shape}.pt"
    cmd = [sys.executable, "-m", "robot_app", "learn", "--lasa", shape, "-o", str(model), "--preset", preset,
           "--seed", str(seed), "--quiet", *(a for o in overrides for a in ("--set", o))]
    load0, cpu0, t0 = _load(), _children_cpu_s(), time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall_s, cpu_s = time.perf_counter() - t0, _children_cpu_s() - cpu0
    row = {"shape": shape, "returncode": proc.returncode, "wall_s": wall_s, "cpu_s": cpu_s,
           "split_s": parse_split(proc.stdout), "load_avg": [load0, _load()]}
    if proc.returncode != 0:
        return {**row, "stderr": proc.stderr[-2000:]}
    from robot_app.io.models import load_model_dict

    d = load_model_dict(model)
    return {**row, "certified": bool(d["certificate"]["passed"]),
            "iterations": {k: p["iterations"] for k, p in d["training"].get("phases", {}).items()}}


def format_table(rows, summary: dict, preset: str) -> str:
    """Markdown table of the rows; `preset` is the label (the preset name and its --set overrides)."""
    names = [k for k in ("startup", "energy", "dynamics", "certificate", "files in place")
             if any(k in r["split_s"] for r in rows)]
    lines = [f"## `learn --lasa SHAPE --preset {preset}`, one process per shape "
             f"(target: median wall <= {summary['target_median_wall_s']:.0f} s)", "",
             "| shape | wall s | CPU s | " + " | ".join(names) + " | certified | load avg |",
             "|---|---:|---:|" + "---:|" * len(names) + "---|---|"]
    for r in rows:
        cells = " | ".join(f"{r['split_s'][k]:.1f}" if k in r["split_s"] else "-" for k in names)
        lines.append(f"| {r['shape']} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {cells} | "
                     f"{'yes' if r.get('certified') else 'NO'} | {r['load_avg'][0]}-{r['load_avg'][1]} |")
    lines += ["", f"median wall {summary['median_wall_s']:.1f} s (max {summary['max_wall_s']:.1f} s), "
                  f"median CPU {summary['median_cpu_s']:.1f} s over {summary['shapes']} shapes; "
                  f"{summary['certified']}/{summary['shapes']} certified; target "
                  f"{'met' if summary['target_met'] else 'MISSED'} (machine {os.cpu_count()} CPUs)"]
    return "\n".join(lines)


def summarise(rows, target_s: float) -> dict:
    walls = [r["wall_s"] for r in rows]
    median = statistics.median(walls)
    ok = all(r["returncode"] == 0 for r in rows)
    return {"shapes": len(rows), "median_wall_s": median, "max_wall_s": max(walls),
            "median_cpu_s": statistics.median(r["cpu_s"] for r in rows),
            "certified": sum(bool(r.get("certified")) for r in rows),
            "target_median_wall_s": target_s, "target_met": ok and median <= target_s}


def main(args):
    import platform

    from robot_app.ds.lasa import chosen_shapes
    from robot_app.errors import UserError
    from robot_app.io.atomic import write_bytes_atomic, write_json_atomic
    from robot_app.io.paths import check_output_dir

    out = check_output_dir(args.out, "--out")
    shapes = chosen_shapes(args.shapes)
    rows = []
    with tempfile.TemporaryDirectory(prefix="robot_app_learn_bench_") as tmp:
        for i, shape in enumerate(shapes, 1):
            r = time_learn(shape, args.preset, args.seed, Path(tmp), args.set)
            rows.append(r)
            print(f"[{i}/{len(shapes)}] {shape}: {r['wall_s']:.1f} s wall, exit {r['returncode']}", file=sys.stderr)
            if r["returncode"] != 0:
                raise UserError(f"learn --lasa {shape} failed (exit {r['returncode']}): "
                                f"{r['stderr'].strip().splitlines()[-1:]}")
    summary = summarise(rows, target_median_wall_s(args.preset))
    table = format_table(rows, summary, " ".join([args.preset, *(f"--set {o}" for o in args.set)]))
    print(table)
    write_json_atomic(out / "results.json", {"preset": args.preset, "seed": args.seed, "overrides": args.set,
                                             "rows": rows,
                                             **summary, "machine": platform.platform(),
                                             "python": platform.python_version(), "cpus": os.cpu_count(),
                                             "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    write_bytes_atomic(out / "table.md", (table + "\n").encode())
    print(f"wrote {out / 'results.json'} and {out / 'table.md'}")
