"""The `show` mode: a PNG of a skill's recorded strokes on the board and a text summary."""

from pathlib import Path

import numpy as np

from robot_app.errors import file_error
from robot_app.io import demos as demoio
from robot_app.io.paths import check_output_file


def summarize(folder):
    """Per-demo rows and the folder's meta: ``(rows, meta)``; partial demos included."""
    folder = Path(folder)
    meta, files = demoio.open_demo_folder(folder, include_partial=True)
    if not files:
        raise file_error(folder, "contains no demo_NNN.npz files")
    rate = meta["sample_rate_hz"]
    sources = {e.get("file"): e.get("source", "?") for e in meta.get("episodes", [])}
    rows = []
    for f in files:
        a = demoio.read_demo(f, rate)
        guide = a.get("guide_board_m")
        rows.append({
            "file": f.name, "arrays": a, "source": sources.get(f.name, "?"), "partial": "_partial" in f.name,
            "samples": len(a["t_s"]), "duration_s": float(a["t_s"][-1] - a["t_s"][0]),
            "max_off_plane_mm": float(np.abs(a["w_board_m"]).max() * 1e3) if "w_board_m" in a else None,
            "max_lag_mm": float(np.linalg.norm(a["p_board_m"] - guide, axis=1).max() * 1e3) if guide is not None else None,
        })
    return rows, meta


def summary_text(folder, rows, meta) -> str:
    """Human-readable table of the demos."""
    complete = [r for r in rows if not r["partial"]]
    lines = [f"{folder}: skill {meta.get('skill', '?')}, {len(complete)} complete + {len(rows) - len(complete)} "
             f"partial episode(s), {sum(r['samples'] for r in rows)} samples, "
             f"{sum(r['duration_s'] for r in rows):.2f} s at {meta['sample_rate_hz']:g} Hz",
             f"{'file':<24} {'source':<22} {'samples':>7} {'dur_s':>6} {'off_plane_mm':>12} {'hand_lag_mm':>11}"]
    for r in rows:
        off = f"{r['max_off_plane_mm']:.4f}" if r["max_off_plane_mm"] is not None else "-"
        lag = f"{r['max_lag_mm']:.3f}" if r["max_lag_mm"] is not None else "-"
        lines.append(f"{r['file']:<24} {r['source']:<22} {r['samples']:>7} {r['duration_s']:>6.2f} {off:>12} {lag:>11}")
    return "\n".join(lines)


def plot_demos(rows, meta, out_png) -> None:
    """Recorded strokes (solid) over their guides (dashed) on the board outline."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from robot_app.io.atomic import write_png_atomic

    size = meta.get("calibration", {}).get("size_m")
    fig, ax = plt.subplots(figsize=(7, 6))
    if size:
        w, h = size
        ax.add_patch(plt.Rectangle((-w / 2, -h / 2), w, h, fill=False, color="0.5", lw=1.5))
    colors = plt.cm.tab10(np.linspace(0, 1, 10))
    for i, r in enumerate(rows):
        a, c = r["arrays"], colors[i % 10]
        ax.plot(*a["p_board_m"].T, "-", color=c, lw=2.0, label=f"{r['file']}" + (" (partial)" if r["partial"] else ""))
        if "guide_board_m" in a:
            ax.plot(*a["guide_board_m"].T, "--", color="k", lw=0.7, dashes=(3, 3))
        ax.plot(*a["p_board_m"][0], "o", color=c, ms=4)
    goals = [r["arrays"]["p_board_m"][-1] for r in rows if not r["partial"]]
    if goals:
        ax.plot(*np.mean(goals, axis=0), "k*", ms=12, label="mean end point")
    ax.set_aspect("equal")
    ax.set_xlabel("u (m)")
    ax.set_ylabel("v (m)")
    ax.set_title(f"{meta.get('skill', '')}: recorded (solid) vs guide (dashed)")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    write_png_atomic(out_png, fig, dpi=120)


def show(folder, out_png=None) -> str:
    """Write the PNG (default ``<folder>/strokes.png``) and return the summary text."""
    if not Path(folder).is_dir():  # before the default PNG path inside it is checked (a wrong -o error)
        raise file_error(folder, "demo folder not found")
    out_png = check_output_file(out_png if out_png else Path(folder) / demoio.FIGURE_NAME, (".png",), "-o")
    rows, meta = summarize(folder)
    plot_demos(rows, meta, out_png)
    return summary_text(folder, rows, meta) + f"\nwrote {out_png}"
