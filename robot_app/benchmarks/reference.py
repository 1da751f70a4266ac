"""What a field without any stability constraint reaches on LASA: the reference for part 3's targets.

``python -m robot_app benchmark reference [--shapes A,B] [--out results/reference]``

The reference field is kernel regression of the demos' own samples with a pull onto them:

    f(x) = sum_i w_i(x) (v_i + gain (x_i - x)) / sum_i w_i(x),
    w_i(x) = exp(-(|x - x_i| - d_min(x))^2 / (2 h^2))

over the `NEIGHBOURS` demo samples nearest to x (d_min: the nearest one's distance). With a
bandwidth h of a fraction of a millimetre it returns the demo velocity at a demo sample
(nearly memorising the demos: no network fits them closer), and the pull keeps a reproduction
on the demo it started on, as the learned fields' funnel does. It is a first-order autonomous
field like the learned ones, so it shares their one limit: one velocity per place, whichever
demo passes there. It has no stability guarantee (no Lyapunov function, no certificate) and is
not offered to `execute`; the benchmark reproduces each demo from its first sample with its own
time step (`robot_app.ds.rollout.reproduce`) and scores it with the metric code of `benchmark
lasa` (`robot_app.ds.metrics.evaluate`; the final distance to the demos' common goal), for a few
bandwidths and gains (`SETTINGS`).
"""

import os
import sys
import time
from pathlib import Path

from dataclasses import dataclass

import numpy as np

from robot_app.ds.data import common_goal
from robot_app.ds.metrics import evaluate, summarise
from robot_app.ds.rollout import reproduce

OUT_DIR = Path("results/reference")
NEIGHBOURS = 32                      # demo samples each evaluation weighs
# (kernel width h in mm, pull onto the demo samples in 1/s): gains about h = 0.5 mm, widths about 3/s
SETTINGS = ((0.5, 0.0), (0.5, 1.0), (0.5, 3.0), (0.5, 10.0), (0.25, 3.0), (1.0, 3.0), (2.0, 3.0))
METRICS = ("sea", "vrmse_demo", "dtw", "frechet", "final_dist")


def kernel_field(x_demo, v_demo, bandwidth: float, gain: float):
    """The reference field of demo samples x_demo (M, d) with velocities v_demo (M, d).

    Parameters
    ----------
    bandwidth : float
        Kernel width h, length units of x_demo.
    gain : float
        Pull onto the weighted demo samples, 1/s.

    Returns
    -------
    callable
        ``(N, d) -> (N, d)`` velocity, units of v_demo.
    """
    from scipy.spatial import cKDTree  # here, not at the top: every command line builds this module's parser

    x_demo, v_demo = np.asarray(x_demo, float), np.asarray(v_demo, float)
    tree = cKDTree(x_demo)
    k = min(NEIGHBOURS, len(x_demo))

    def field(x):
        x = np.asarray(x, float)
        dist, idx = tree.query(x, k=k)
        dist, idx = dist.reshape(len(x), k), idx.reshape(len(x), k)
        w = np.exp(-0.5 * ((dist - dist[:, :1]) / bandwidth) ** 2)  # (N, k), the nearest weighs 1
        target = v_demo[idx] + gain * (x_demo[idx] - x[:, None, :])
        return np.einsum("nk,nkd->nd", w, target) / np.sum(w, axis=1, keepdims=True)

    return field


@dataclass
class ReferenceField:
    """A field as `reproduce` and `evaluate` take a model: ``velocity`` (N, d) -> (N, d) and ``goal`` (d,)."""

    velocity: object
    goal: np.ndarray


def score(trajectories, field) -> dict:
    """Means over the demos of `benchmark lasa`'s SEA, Vrmse at the demo points, DTW, Fréchet and final distance."""
    model = ReferenceField(field, common_goal(trajectories))
    means = summarise(evaluate(model, trajectories, reproduce(model, trajectories)))
    return {k: means[k] for k in METRICS}


def run(shapes, settings=SETTINGS, progress=True) -> list:
    """One row per (shape, bandwidth, gain): the shape's metrics of that reference field."""
    from robot_app.ds.lasa import load_shape

    rows = []
    for i, shape in enumerate(shapes, 1):
        trajectories = load_shape(shape)
        x_demo = np.concatenate([tr.x for tr in trajectories])
        v_demo = np.concatenate([tr.x_dot for tr in trajectories])
        for h, gain in settings:
            rows.append({"shape": shape, "bandwidth_mm": h, "gain_per_s": gain,
                         **score(trajectories, kernel_field(x_demo, v_demo, h, gain))})
        if progress:
            print(f"[{i}/{len(shapes)}] {shape}", file=sys.stderr, flush=True)
    return rows


def means_by_setting(rows) -> list:
    """30-shape (or --shapes) means per (bandwidth, gain), best SEA first."""
    settings = sorted({(r["bandwidth_mm"], r["gain_per_s"]) for r in rows})
    out = []
    for h, gain in settings:
        mine = [r for r in rows if (r["bandwidth_mm"], r["gain_per_s"]) == (h, gain)]
        out.append({"bandwidth_mm": h, "gain_per_s": gain, "shapes": len(mine),
                    **{k: float(np.mean([r[k] for r in mine])) for k in METRICS}})
    return sorted(out, key=lambda m: m["sea"])


def format_table(means, rows) -> str:
    best = means[0]
    lines = ["## Reference: kernel regression of the demos with a pull onto them (no stability constraint)", "",
             "| bandwidth mm | gain 1/s | SEA mm² | Vrmse mm/s | DTW | Fréchet mm | final mm |",
             "|---:|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {m['bandwidth_mm']:g} | {m['gain_per_s']:g} | {m['sea']:.1f} | {m['vrmse_demo']:.2f} | "
              f"{m['dtw']:.0f} | {m['frechet']:.2f} | {m['final_dist']:.2f} |" for m in means]
    lines += ["", f"### Per shape, the best setting (h {best['bandwidth_mm']:g} mm, gain {best['gain_per_s']:g}/s)", "",
              "| shape | SEA mm² | Vrmse mm/s | DTW | best SEA of any setting |", "|---|---:|---:|---:|---:|"]
    best_sea = []
    for shape in dict.fromkeys(r["shape"] for r in rows):
        mine = [r for r in rows if r["shape"] == shape]
        r = next(r for r in mine if (r["bandwidth_mm"], r["gain_per_s"]) == (best["bandwidth_mm"], best["gain_per_s"]))
        best_sea.append(min(m["sea"] for m in mine))
        lines.append(f"| {shape} | {r['sea']:.1f} | {r['vrmse_demo']:.2f} | {r['dtw']:.0f} | {best_sea[-1]:.1f} |")
    lines += ["", f"mean over shapes of each shape's best SEA of any setting (chosen with the answer known): "
                  f"{np.mean(best_sea):.1f} mm²"]
    return "\n".join(lines)


def add_parser(suites):
    p = suites.add_parser("reference", help="an unconstrained kernel-regression field on LASA: what no stability costs")
    p.add_argument("--shapes", help="comma-separated shape names (default: all 30)")
    p.add_argument("--out", default=str(OUT_DIR), help=f"results folder (default: {OUT_DIR})")
    p.set_defaults(run=main)


def main(args):
    import platform

    from robot_app.ds.lasa import chosen_shapes
    from robot_app.io.atomic import write_bytes_atomic, write_json_atomic
    from robot_app.io.paths import check_output_dir

    out = check_output_dir(args.out, "--out")
    shapes = chosen_shapes(args.shapes)
    rows = run(shapes)
    means = means_by_setting(rows)
    table = format_table(means, rows)
    print(table)
    write_json_atomic(out / "results.json", {"means": means, "rows": rows, "neighbours": NEIGHBOURS,
                                             "machine": platform.platform(), "cpus": os.cpu_count(),
                                             "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    write_bytes_atomic(out / "table.md", (table + "\n").encode())
    print(f"wrote {out / 'results.json'} and {out / 'table.md'}")
