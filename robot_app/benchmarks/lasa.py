"""LASA benchmark: every shape x every method, metrics as in the paper, a Markdown table and grids.

``python -m robot_app benchmark lasa [--shapes A,B] [--preset tuned,paper] [--jobs 2]``

Reproductions start at each demo's first point, use that demo's time step and sample count and
integrate the learned field with classical RK4. Units are LASA's (mm, mm/s).
"""

import json
import math
import sys
import time
from pathlib import Path

DEFAULT_METHODS = ("tuned", "faithful", "paper", "linear", "seds", "clfdm")
OUT_DIR = Path("results/lasa")

# The paper's Table I (mean SEA in mm^2, mean Vrmse in mm/s), quoted for comparison.
PAPER_TABLE = {"SEDS": (8.18e5, 142.9), "CLF-DM": (5.72e5, 71.8), "proposed (paper)": (4.83e5, 62.3)}
PAPER_LENGTH_SCALE = 10.0  # the paper's figures fit lengths x10 with SEA summed per shape
PAPER_ROW = {"seds": "SEDS", "clfdm": "CLF-DM", "tuned": "proposed (paper)", "faithful": "proposed (paper)",
             "paper": "proposed (paper)"}  # which Table I row each of our methods corresponds to

METRIC_KEYS = ("sea", "vrmse_demo", "vrmse_repro", "dtw", "final_dist")
LATENCY_CALLS = 2000  # single-state velocity calls timed per method


def add_parser(suites):
    from robot_app.argtypes import int_at_least

    p = suites.add_parser("lasa", help="all 30 LASA shapes, several methods (see --preset)")
    p.add_argument("--shapes", help="comma-separated shape names (default: all 30)")
    p.add_argument("--preset", "--methods", dest="methods", default=",".join(DEFAULT_METHODS),
                   help=f"comma-separated methods/presets (default: {','.join(DEFAULT_METHODS)})")
    p.add_argument("--jobs", type=int_at_least(1), default=2, help="parallel worker processes (one torch thread each)")
    p.add_argument("--seed", type=int_at_least(0), default=0)
    p.add_argument("--out", default=str(OUT_DIR), help="results folder (default: results/lasa)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a setting of the Lyapunov presets, e.g. --set model.beta=0.2 (repeatable)")
    p.add_argument("--update", action="store_true",
                   help="keep --out's earlier results of other methods and shapes, replacing only the rows run now")
    p.add_argument("--report-only", action="store_true",
                   help="no training: rebuild the table, latencies and figures from --out's results.json and models")
    p.set_defaults(run=main)


def run_job(job):
    """Train one method on one shape, reproduce, measure, certify; save the model. Runs in a worker."""
    import torch

    from robot_app.ds import methods
    from robot_app.ds.lasa import UNITS, load_shape
    from robot_app.ds.metrics import evaluate, summarise
    from robot_app.ds.rollout import reproduce
    from robot_app.ds.stability import certify

    torch.set_num_threads(1)
    method, shape, seed, model_path, overrides = job
    trajectories = load_shape(shape)
    wall = time.perf_counter()
    model = methods.fit(method, trajectories, UNITS, seed=seed, overrides=overrides, progress=False,
                        provenance={"source": f"lasa:{shape}", "preset": method, "seed": seed})
    train_s = time.perf_counter() - wall
    per_demo = evaluate(model, trajectories, reproduce(model, trajectories))
    model.certificate = certify(model, trajectories, seed=seed)
    model.save(model_path)
    return {"method": method, "shape": shape, "train_s": train_s, "per_demo": per_demo,
            **summarise(per_demo), "certificate": model.certificate, "training": model.training}


def main(args):
    from robot_app.ds.lasa import shape_names
    from robot_app.errors import UserError
    from robot_app.io.paths import check_output_dir

    check_output_dir(args.out, "--out")
    shapes = args.shapes.split(",") if args.shapes else shape_names()
    unknown = sorted(set(shapes) - set(shape_names()))
    if unknown:
        raise UserError(f"unknown LASA shapes {unknown}")
    from robot_app.ds.methods import BASELINES, check_method
    from robot_app.learn import check_overrides_finite

    check_overrides_finite(args.set)
    methods = args.methods.split(",")
    for m in methods:  # validate names and overrides before starting any work
        check_method(m, () if m in BASELINES else args.set)
    out = Path(args.out)
    if args.report_only:
        results = _select(_read_results(out), out, methods, shapes)
        _write_outputs(out, results, methods, shapes)
        return 0
    (out / "models").mkdir(parents=True, exist_ok=True)
    jobs = [(m, s, args.seed, str(out / "models" / f"{m}_{s}.pt"), [] if m in BASELINES else args.set)
            for m in methods for s in shapes]
    results = _run_all(jobs, args.jobs)
    if args.update and (out / "results.json").exists():
        results, methods, shapes = _merge(_read_results(out), results)
    _write_outputs(out, results, methods, shapes)
    return 0


def _merge(earlier, new):
    """Rows of `earlier` not rerun in `new`, plus `new`; with the methods and shapes they cover."""
    rerun = {(r["method"], r["shape"]) for r in new}
    results = [r for r in earlier if (r["method"], r["shape"]) not in rerun] + new
    methods = list(dict.fromkeys(r["method"] for r in results))
    methods.sort(key=lambda m: DEFAULT_METHODS.index(m) if m in DEFAULT_METHODS else len(DEFAULT_METHODS))
    shapes = list(dict.fromkeys(r["shape"] for r in results))
    return results, methods, shapes


def _read_results(out: Path) -> list:
    """The per-shape results of an earlier run in `out`."""
    from robot_app.errors import file_error

    path = out / "results.json"
    try:
        return json.loads(path.read_text())["per_shape"]
    except (OSError, ValueError, KeyError) as e:
        raise file_error(path, f"no readable benchmark results ({e})")


def _select(per_shape, out: Path, methods, shapes) -> list:
    """The results of the chosen methods and shapes; an error naming the file if some are missing."""
    from robot_app.errors import file_error

    path = out / "results.json"
    results = [r for r in per_shape if r["method"] in methods and r["shape"] in shapes]
    missing = {(m, s) for m in methods for s in shapes} - {(r["method"], r["shape"]) for r in results}
    if missing:
        raise file_error(path, f"has no results for {sorted(missing)[:3]}{' ...' if len(missing) > 3 else ''}")
    return results


def _run_all(jobs, n_jobs):
    """Run jobs (in worker processes when n_jobs > 1), printing one line per finished shape."""
    start = time.perf_counter()
    results = []
    if n_jobs > 1:
        import multiprocessing as mp
        ctx = mp.get_context("spawn")
        with ctx.Pool(n_jobs) as pool:
            for r in pool.imap_unordered(run_job, jobs):
                results.append(r)
                _progress_line(r, len(results), len(jobs), start)
    else:
        for job in jobs:
            results.append(run_job(job))
            _progress_line(results[-1], len(results), len(jobs), start)
    return results


def _progress_line(r, done, total, start):
    c = r["certificate"]
    print(f"[{done:3d}/{total}] {time.perf_counter() - start:6.0f}s {r['method']:9s} {r['shape']:17s} "
          f"SEA {r['sea']:8.1f} Vrmse {r['vrmse_demo']:6.2f}/{r['vrmse_repro']:6.2f} DTW {r['dtw']:7.0f} "
          f"final {r['final_dist']:5.2f} train {r['train_s']:5.1f}s cert {'ok' if c['passed'] else 'FAIL'} "
          f"({100 * c['converged_fraction']:.1f}%)", file=sys.stderr, flush=True)


def method_means(results, method) -> dict:
    """Means over shapes of one method's per-shape summaries, plus the paper convention."""
    rows = [r for r in results if r["method"] == method]
    mean = {k: sum(r[k] for r in rows) / len(rows) for k in METRIC_KEYS}
    mean["train_s"] = sum(r["train_s"] for r in rows) / len(rows)
    mean["train_s_total"] = sum(r["train_s"] for r in rows)
    mean["sea_sum"] = sum(r["sea_sum"] for r in rows) / len(rows)
    mean["paper_sea"] = PAPER_LENGTH_SCALE**2 * mean["sea_sum"]
    mean["paper_vrmse"] = PAPER_LENGTH_SCALE * mean["vrmse_demo"]
    mean["cert_passed"] = sum(r["certificate"]["passed"] for r in rows)
    mean["converged_min"] = min(r["certificate"]["converged_fraction"] for r in rows)
    mean["vdot_violations"] = sum(r["certificate"]["vdot_nonnegative"] for r in rows)
    mean["det_sign_changes"] = sum(r["certificate"].get("det_sign_changes", 0) for r in rows)
    mean["shapes"] = len(rows)
    return mean


def single_state_latency_us(model, state, calls: int = LATENCY_CALLS) -> float:
    """Median wall time of ``model.velocity`` on one state (1, d), microseconds."""
    model.velocity(state)
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        model.velocity(state)
        times.append(time.perf_counter() - t0)
    return 1e6 * sorted(times)[len(times) // 2]


def _latencies(results, methods, model_dir) -> dict:
    """Single-state velocity latency of each method, on its first shape's model, in this process."""
    from robot_app.ds import load_model
    from robot_app.ds.lasa import load_shape

    out = {}
    for m in methods:
        r = next(r for r in results if r["method"] == m)
        state = load_shape(r["shape"])[0].x[:1]
        out[m] = single_state_latency_us(load_model(model_dir / f"{m}_{r['shape']}.pt"), state)
    return out


def _write_outputs(out: Path, results, methods, shapes):
    from robot_app.io.atomic import write_bytes_atomic, write_json_atomic

    results.sort(key=lambda r: (methods.index(r["method"]), shapes.index(r["shape"])))
    means = {m: method_means(results, m) for m in methods}
    for m, us in _latencies(results, methods, out / "models").items():
        means[m]["velocity_us"] = us
    write_json_atomic(out / "results.json", {"means": means, "per_shape": results})
    table = markdown_report(results, means, methods)
    write_bytes_atomic(out / "README.md", table.encode())
    print(summary_table(means, methods))
    for m in methods:
        path = out / f"grid_{m}.png"
        _grid_figure(path, [r for r in results if r["method"] == m], out / "models")
        print(f"wrote {path}")
    print(f"wrote {out / 'README.md'} and {out / 'results.json'}")


def summary_table(means, methods) -> str:
    head = ("| method | SEA/demo mm² | SEA sum mm² | Vrmse demo mm/s | Vrmse repro mm/s | DTW mm | final mm | "
            "train s | cert ok | min conv % | velocity µs | paper conv. SEA | paper conv. Vrmse | paper's Table I |")
    sep = "|" + "---|" * 14
    rows = [head, sep]
    for m in methods:
        a = means[m]
        rows.append(f"| {m} | {a['sea']:.1f} | {a['sea_sum']:.0f} | {a['vrmse_demo']:.2f} | {a['vrmse_repro']:.2f} | "
                    f"{a['dtw']:.0f} | {a['final_dist']:.3f} | {a['train_s']:.1f} | {a['cert_passed']}/{a['shapes']} | "
                    f"{100 * a['converged_min']:.1f} | {a.get('velocity_us', math.nan):.0f} | {a['paper_sea']:.3g} | "
                    f"{a['paper_vrmse']:.1f} | {_paper_cell(m)} |")
    return "\n".join(rows)


def _paper_cell(method: str) -> str:
    row = PAPER_ROW.get(method)
    if row is None:
        return "-"
    sea, vrmse = PAPER_TABLE[row]
    return f"{sea:.3g} / {vrmse}"


def markdown_report(results, means, methods) -> str:
    parts = [
        "# LASA benchmark",
        "",
        "Generated by `python -m robot_app benchmark lasa`. Reproductions start at each demo's first "
        "point and integrate the learned field with RK4 at that demo's time step for its sample count. "
        "Units: mm, mm/s. SEA per demo is the mean over demos of the swept error area; SEA sum is "
        "summed over a shape's demos. Vrmse demo: RMS of |f(x_demo) - x_dot_demo| over demo points; "
        "Vrmse repro: RMS of |f(x_repro(k)) - x_dot_demo(k)| along the reproduction. DTW: cumulative "
        "Euclidean cost of the optimal alignment. Certificate: see `robot_app/ds/stability.py`.",
        "",
        "## Means over shapes",
        "",
        summary_table(means, methods),
        "",
        "## The paper's Table I (quoted, not measured here)",
        "",
        "| method | mean SEA (mm²) | mean Vrmse (mm/s) |",
        "|---|---|---|",
        *[f"| {k} | {v[0]:.3g} | {v[1]} |" for k, v in PAPER_TABLE.items()],
        "",
        "Comparability: in LASA's raw units a field that never moves scores about 920 mm² SEA per demo "
        "and about 22 mm/s Vrmse, and the largest speed in the data is about 71 mm/s, so the paper's "
        "figures are consistent with lengths scaled x10 and SEA summed over a shape's demos. The columns "
        "'paper conv.' print our means in that convention (SEA sum x 100, Vrmse x 10); the protocols "
        "still differ in unknown details, so read them as orders of magnitude.",
        "",
    ]
    for m in methods:
        parts += [f"## {m}", "", "| shape | SEA/demo | Vrmse demo | Vrmse repro | DTW | final | train s | iters | "
                  "cert | conv % | V_dot>=0 | det sign chg | det min | max V_dot/V |", "|" + "---|" * 14]
        for r in (r for r in results if r["method"] == m):
            c = r["certificate"]
            parts.append(
                f"| {r['shape']} | {r['sea']:.1f} | {r['vrmse_demo']:.2f} | {r['vrmse_repro']:.2f} | {r['dtw']:.0f} | "
                f"{r['final_dist']:.2f} | {r['train_s']:.1f} | {r['training'].get('iterations', '-')} | "
                f"{'ok' if c['passed'] else 'FAIL'} | {100 * c['converged_fraction']:.1f} | {c['vdot_nonnegative']} | "
                f"{c.get('det_sign_changes', '-')} | {c.get('det_min', math.nan):.3g} | {c['vdot_over_v_max']:.3g} |")
        parts.append("")
    return "\n".join(parts)


def _grid_figure(path, results, model_dir):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from robot_app.ds import load_model
    from robot_app.ds.lasa import load_shape
    from robot_app.ds.plots import draw_field
    from robot_app.ds.rollout import reproduce
    from robot_app.io.atomic import write_png_atomic

    n = len(results)
    cols = min(6, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.2 * cols, 2.2 * rows), dpi=110, squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    for ax, r in zip(axes.ravel(), results):
        model = load_model(model_dir / f"{r['method']}_{r['shape']}.pt")
        trajectories = load_shape(r["shape"])
        draw_field(ax, model, trajectories, reproduce(model, trajectories), f"{r['shape']} SEA {r['sea']:.0f}")
    fig.tight_layout()
    write_png_atomic(path, fig)
