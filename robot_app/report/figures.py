"""The report's figures (matplotlib, Agg): board overview, time plots, V, step timing, convergence map.

Each ``*_figure`` function takes plain arrays (board metres, seconds) and returns a
matplotlib Figure; `robot_app.report.build` saves them as PNG next to the page.
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

DPI = 110
BOARD_RGB = (0.975, 0.975, 0.96)
DEMO_RGB = (0.45, 0.55, 0.75)
FAIL_RGB = "#d62728"
SKIP_RGB = "#888888"
LINE_MAX_STARTS = 12  # above this many starts, paths are drawn thin and unlabelled
STREAM_POINTS = 60  # per axis: streamlines and level sets
V_LEVELS = 10
TIMING_RANGE_US = (1.0, 1e5)  # the control-step histogram's fixed range (every report alike); outside: end bins, µs
TIMING_BINS = 100
LABEL_OFFSET_PT = 7.0  # start labels sit this far from their marker, points
LABEL_BOX_PT = (9.0, 10.0)  # size of one label character (w) and its height, points
LABEL_RINGS = (1.0, 2.5, 4.0, 5.5)  # label distances tried, in units of LABEL_OFFSET_PT (beyond the first: a leader line)
PLOT_POINTS = 1500  # lines are drawn through at most this many samples per start (the log has one per control tick)


def thin(n: int, most: int = PLOT_POINTS) -> np.ndarray:
    """Indices of at most `most` samples spread evenly over `n` (first and last included)."""
    if n <= most:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, most).round().astype(int))


def spans(t, mask) -> list:
    """(t_from, t_to) of each run of consecutive True samples of `mask` (K,) over times `t` (K,)."""
    edges = np.diff(np.concatenate([[0], np.asarray(mask, dtype=np.int8), [0]]))
    return [(t[a], t[b - 1]) for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1))]


def start_colours(n: int) -> list:
    """One colour per start: tab10 for a few, a continuous map for a grid."""
    if n <= 10:
        return [plt.get_cmap("tab10")(i) for i in range(n)]
    return [plt.get_cmap("turbo")(x) for x in np.linspace(0.05, 0.95, n)]


def _board_axes(ax, board_size_m, demos_board=()):
    w, h = board_size_m
    ax.add_patch(Rectangle((-w / 2, -h / 2), w, h, facecolor=BOARD_RGB, edgecolor="#444444", lw=1.2, zorder=0))
    for d in demos_board:
        ax.plot(d[:, 0], d[:, 1], color=DEMO_RGB, alpha=0.35, lw=2.5, solid_capstyle="round", zorder=1)
    pad = 0.02
    ax.set_xlim(-w / 2 - pad, w / 2 + pad)
    ax.set_ylim(-h / 2 - pad, h / 2 + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("u (m)")
    ax.set_ylabel("v (m)")
    ax.tick_params(labelsize=8)


def _goal(ax, goal):
    ax.plot(goal[0], goal[1], marker="*", color="#111111", ms=14, mec="white", mew=1.0, zorder=6, ls="none",
            label="goal")


def overview_figure(board_size_m, goal, paths, rollouts, starts, converged, pushes, demos_board=()):
    """The board seen from the front: demos faintly, executed paths and rollouts, starts, goal, pushes.

    Parameters
    ----------
    board_size_m : (w, h)
    goal : ndarray (2,)
    paths : list of ndarray (K_s, 2)
        Executed pen paths from the field phase on, board m.
    rollouts : list of ndarray (R_s, 2)
        The field's own RK4 path from each start (dashed).
    starts : ndarray (S, 2)
    converged : list of bool
    pushes : list of list of (from (2,), to (2,))
        Per start, where each push took the pen and left it.
    """
    fig, ax = plt.subplots(figsize=(7.2, 5.9), dpi=DPI)
    _board_axes(ax, board_size_m, demos_board)
    cols = start_colours(len(paths))
    few = len(paths) <= LINE_MAX_STARTS
    for i, (p, r) in enumerate(zip(paths, rollouts)):
        p, r = p[thin(len(p))], r[thin(len(r))]
        ax.plot(r[:, 0], r[:, 1], ls=(0, (3, 2)), color=cols[i], lw=1.0 if few else 0.5, alpha=0.8, zorder=2)
        ax.plot(p[:, 0], p[:, 1], color=cols[i], lw=1.8 if few else 0.8, zorder=3)
        s = starts[i]
        ax.plot(s[0], s[1], "o", color=cols[i], ms=7 if few else 4, mec="black", mew=0.6, zorder=5)
        if not converged[i] and len(p):
            ax.plot(p[-1, 0], p[-1, 1], "x", color=FAIL_RGB, ms=11, mew=2.5, zorder=7)
        for a, b in pushes[i]:
            ax.annotate("", b, a, arrowprops=dict(arrowstyle="-|>", color="#111111", lw=1.6, mutation_scale=14),
                        zorder=8)
    _goal(ax, goal)
    if few and len(paths):
        _label_starts(fig, ax, starts[:len(paths)], goal)
    handles = [plt.Line2D([], [], color="#555555", lw=1.8, label="executed pen path"),
               plt.Line2D([], [], color="#555555", lw=1.0, ls=(0, (3, 2)), label="field rollout (RK4)"),
               plt.Line2D([], [], color="#111111", marker="*", ms=11, ls="none", label="goal")]
    if len(demos_board):
        handles.append(plt.Line2D([], [], color=DEMO_RGB, alpha=0.4, lw=2.5, label="demonstrations"))
    if any(pushes):
        handles.append(plt.Line2D([], [], color="#111111", marker=r"$\rightarrow$", ms=12, ls="none", label="push"))
    if not all(converged):
        handles.append(plt.Line2D([], [], color=FAIL_RGB, marker="x", ms=9, mew=2, ls="none", label="not converged"))
    ax.legend(handles=handles, loc="upper left", fontsize=7.5, framealpha=0.9, bbox_to_anchor=(1.01, 1.0))
    ax.set_title("board overview (facing the board)", fontsize=10)
    fig.tight_layout()
    return fig


def _label_starts(fig, ax, starts, goal) -> None:
    """Number each start (1-based) next to its marker, with no two labels overlapping."""
    fig.canvas.draw()  # fixes the axes' final position (equal aspect) for the transform below
    to_pt = 72.0 / fig.dpi
    pts = ax.transData.transform(np.asarray(starts, dtype=float)) * to_pt
    goal_pt = ax.transData.transform(np.asarray(goal, dtype=float).reshape(1, 2)) * to_pt
    texts = [str(i + 1) for i in range(len(starts))]
    for s, text, (dx, dy) in zip(starts, texts, place_labels(pts, texts, goal_pt)):
        far = np.hypot(dx, dy) > 2 * LABEL_OFFSET_PT + LABEL_BOX_PT[0] * len(text)
        ax.annotate(text, s, xytext=(dx, dy), textcoords="offset points", fontsize=9, weight="bold", ha="left",
                    va="bottom", color="#222222", zorder=7,
                    bbox=dict(boxstyle="square,pad=0.05", fc="white", ec="none", alpha=0.7),
                    arrowprops=dict(arrowstyle="-", lw=0.6, color="#555555", shrinkA=0, shrinkB=3) if far else None)


def thumbnail_figure(board_size_m, goal, paths, starts, converged):
    """A small picture of the board for the index: paths, starts, goal and failures, no text."""
    w, h = board_size_m
    fig = plt.figure(figsize=(2.4, 2.4 * h / w), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.add_patch(Rectangle((-w / 2, -h / 2), w, h, facecolor=BOARD_RGB, edgecolor="#666666", lw=1.5))
    cols = start_colours(len(paths))
    for i, p in enumerate(paths):
        p = p[thin(len(p), 400)]
        ax.plot(p[:, 0], p[:, 1], color=cols[i], lw=1.2 if len(paths) <= LINE_MAX_STARTS else 0.6)
        ax.plot(starts[i][0], starts[i][1], "o", color=cols[i], ms=3.5, mec="black", mew=0.4)
        if not converged[i] and len(p):
            ax.plot(p[-1, 0], p[-1, 1], "x", color=FAIL_RGB, ms=7, mew=2)
    ax.plot(goal[0], goal[1], marker="*", color="#111111", ms=9, mec="white", mew=0.6)
    ax.set_xlim(-w / 2, w / 2)
    ax.set_ylim(-h / 2, h / 2)
    ax.set_axis_off()
    return fig


def time_figure(series_list, goal_tol_m: float, joint_limit_ratio: float):
    """Distance to goal (log), pen speed, height above the plane and joint speed / limit against time."""
    fig, axes = plt.subplots(2, 2, figsize=(9.6, 6.0), dpi=DPI, sharex=True)
    cols = start_colours(len(series_list))
    few = len(series_list) <= LINE_MAX_STARTS
    lw, alpha = (1.2, 0.95) if few else (0.6, 0.6)
    for i, s in enumerate(series_list):
        k = thin(len(s["t_s"]))
        t = s["t_s"][k]
        kw = dict(color=cols[i], lw=lw, alpha=alpha, label=f"{i + 1}" if few else None)
        axes[0, 0].semilogy(t, np.maximum(s["distance_m"][k] * 1e3, 1e-3), **kw)
        axes[0, 1].plot(t, s["speed_m_s"][k] * 1e3, **kw)
        axes[1, 0].plot(t, s["height_m"][k] * 1e3, **kw)
        axes[1, 1].plot(t, s["joint_ratio"][k], **kw)
        for a, b in spans(s["t_s"], s["push"]) if few else ():
            for ax in axes.ravel():
                ax.axvspan(a, b, color=cols[i], alpha=0.12, lw=0)
    axes[0, 0].axhline(goal_tol_m * 1e3, color="#444444", ls=":", lw=1)
    axes[0, 0].set_ylabel("distance to goal (mm)")
    axes[0, 1].set_ylabel("pen speed (mm/s)")
    axes[1, 0].set_ylabel("height above plane (mm)")
    axes[1, 1].axhline(joint_limit_ratio, color=FAIL_RGB, ls=":", lw=1)
    axes[1, 1].set_ylabel("max joint speed / limit")
    axes[1, 1].set_ylim(0, 1.05)
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    for ax in axes[1]:
        ax.set_xlabel("time since the field phase began (s)")
    if few:
        axes[0, 1].legend(title="start", fontsize=7, title_fontsize=7, ncol=2, loc="upper right")
    fig.tight_layout()
    return fig


def energy_figure(energies):
    """V / V(start) along each executed path (log axis), pushes shaded, rises marked."""
    fig, ax = plt.subplots(figsize=(9.6, 3.6), dpi=DPI)
    cols = start_colours(len(energies))
    few = len(energies) <= LINE_MAX_STARTS
    for i, e in enumerate(energies):
        if not len(e["V"]):
            continue
        v = e["V"] / max(e["V"][0], 1e-300)
        k = thin(len(v))
        ax.semilogy(e["t_s"][k], np.maximum(v[k], 1e-12), color=cols[i], lw=1.2 if few else 0.6,
                    label=f"{i + 1}" if few else None)
        for a, b in spans(e["t_s"], e["push"]):
            ax.axvspan(a, b, color="#999999", alpha=0.15, lw=0)
        for r in e["rises"]:
            sel = (e["t_s"] >= r["t_from_s"]) & (e["t_s"] <= r["t_to_s"])
            ax.semilogy(e["t_s"][sel], np.maximum(v[sel], 1e-12), color=FAIL_RGB, lw=3.0, alpha=0.8)
    ax.set_xlabel("time since the field phase began (s)")
    ax.set_ylabel("V / V(start)")
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=8)
    if few:
        ax.legend(title="start", fontsize=7, title_fontsize=7, ncol=2, loc="upper right")
    ax.set_title("Lyapunov function along the executed paths (grey: pushes; red: where V rose)", fontsize=9)
    fig.tight_layout()
    return fig


def _us_label(x, _pos=None) -> str:
    return f"{x:g} µs" if x < 1e3 else f"{x / 1e3:g} ms"


def timing_figure(step_us, field_us, kinematics_us, solve_us):
    """Histogram of the control-step time and its parts (µs, log bins over the fixed `TIMING_RANGE_US`)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    fig, ax = plt.subplots(figsize=(7.2, 3.4), dpi=DPI)
    parts = [("whole step", step_us, "#333333"), ("field", field_us, "#1f77b4"),
             ("FK + Jacobian", kinematics_us, "#2ca02c"), ("DLS solve", solve_us, "#ff7f0e")]
    lo, hi = TIMING_RANGE_US
    if not any(len(v) for _, v, _ in parts):
        ax.text(0.5, 0.5, "no control-step timing in the log", ha="center", transform=ax.transAxes)
        return fig
    bins = np.geomspace(lo, hi, TIMING_BINS + 1)
    outside = 0
    for name, v, c in parts:
        v = np.asarray(v, dtype=float)
        v = v[np.isfinite(v)]
        if not len(v):
            continue
        outside += int(np.sum((v < lo) | (v > hi)))
        ax.hist(np.clip(v, lo, hi * 0.999), bins=bins, histtype="step" if name == "whole step" else "stepfilled",
                color=c, alpha=1.0 if name == "whole step" else 0.45, lw=1.3,
                label=f"{name} (median {np.median(v):.0f} µs)")
    if outside:
        ax.text(0.99, 0.62, f"{outside} value(s) outside {_us_label(lo)}..{_us_label(hi)}\nshown in the end bins",
                ha="right", va="top", transform=ax.transAxes, fontsize=7, color="#555555")
    ax.set_xscale("log")
    ax.set_xlim(lo, hi)
    ax.xaxis.set_major_locator(LogLocator(base=10, numticks=12))
    ax.xaxis.set_major_formatter(FuncFormatter(_us_label))
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("time per control step")
    ax.set_ylabel("ticks")
    ax.legend(fontsize=7.5)
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=8)
    fig.tight_layout()
    return fig


def _plain_log_ticks(axis) -> None:
    """Ticks of a log axis at 1, 2 and 5 times the powers of ten, labelled as plain numbers (no crowded minors)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullLocator

    axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(FuncFormatter(lambda y, _pos=None: f"{y:.3g}"))
    axis.set_minor_locator(NullLocator())


def training_figure(train_log: dict):
    """Training and validation loss against iteration, one panel per training phase (log axis)."""
    phases = list(train_log)
    fig, axes = plt.subplots(1, max(len(phases), 1), figsize=(4.6 * max(len(phases), 1), 3.2), dpi=DPI, squeeze=False)
    for ax, ph in zip(axes[0], phases):
        d = train_log[ph]
        for key, style in (("train_loss", dict(color="#1f77b4", label="training")),
                           ("val_loss", dict(color="#ff7f0e", ls="--", label="validation"))):
            ok = np.isfinite(d[key]) & (d[key] > 0)
            if ok.any():
                ax.semilogy(d["iteration"][ok], d[key][ok], lw=1.3, **style)
        ax.set_title(f"{ph} phase", fontsize=9)
        _plain_log_ticks(ax.yaxis)
        ax.set_xlabel("iteration")
        ax.set_ylabel("loss")
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
        ax.legend(fontsize=7.5)
    fig.tight_layout()
    return fig


def _boxes_overlap(a, b) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def place_labels(points_pt, texts, obstacles_pt=(), offset_pt: float = LABEL_OFFSET_PT, box_pt=LABEL_BOX_PT) -> list:
    """Offsets (dx, dy) in points of each label's lower-left corner, so that no two labels overlap.

    Greedy: each label (in order) takes the first free place around its point, trying eight
    directions at the distance `offset_pt`, then on rings `LABEL_RINGS` times farther (drawn
    with a leader line); free means clear of the labels placed so far and of every point in
    `points_pt` and `obstacles_pt` (N, 2). If no place is free, the one overlapping least.

    Parameters
    ----------
    points_pt : ndarray (S, 2)
        Label anchors in display points (y up).
    texts : list of str
    box_pt : (w, h)
        One character's width and the label's height, points.
    """
    cw, h = box_pt
    marks = np.vstack([np.asarray(points_pt, dtype=float).reshape(-1, 2),
                       np.asarray(obstacles_pt, dtype=float).reshape(-1, 2)])
    r = 4.0  # a marker's half size, points
    mark_boxes = [(x - r, y - r, x + r, y + r) for x, y in marks]
    dirs = [(1, 1), (1, -1), (-1, 1), (-1, -1), (1, 0), (-1, 0), (0, 1), (0, -1)]
    placed, out = [], []
    for (x, y), text in zip(np.asarray(points_pt, dtype=float).reshape(-1, 2), texts):
        w = cw * len(text)
        best, best_hits = None, None
        for ring in LABEL_RINGS:
            d = offset_pt * ring
            for dx, dy in dirs:
                ox = d * dx - (w if dx < 0 else w / 2 if dx == 0 else 0)
                oy = d * dy - (h if dy < 0 else h / 2 if dy == 0 else 0)
                box = (x + ox, y + oy, x + ox + w, y + oy + h)
                hits = sum(_boxes_overlap(box, b) for b in placed + mark_boxes)
                if best_hits is None or hits < best_hits:
                    best, best_hits = (ox, oy, box), hits
                if hits == 0:
                    break
            if best_hits == 0:
                break
        placed.append(best[2])
        out.append((best[0], best[1]))
    return out


def field_background(ax, field_velocity, energy, board_size_m):
    """Streamlines of a board field and level sets of V over the board (callables of (N, 2) board m)."""
    w, h = board_size_m
    u, v = np.meshgrid(np.linspace(-w / 2, w / 2, STREAM_POINTS), np.linspace(-h / 2, h / 2, STREAM_POINTS))
    pts = np.column_stack([u.ravel(), v.ravel()])
    vel = field_velocity(pts).reshape(u.shape + (2,))
    ax.streamplot(u, v, vel[..., 0], vel[..., 1], color="#9a9a9a", density=1.3, linewidth=0.6, arrowsize=0.6,
                  zorder=1)
    if energy is not None:
        E = energy(pts).reshape(u.shape)
        levels = np.unique(np.quantile(E, np.linspace(0.02, 0.9, V_LEVELS)))
        ax.contour(u, v, E, levels=levels, colors="#4a7bd0", linewidths=0.7, alpha=0.7, zorder=2)


def grid_map_figure(board_size_m, goal, field_velocity, energy, starts, t_converge_s, converged, skipped,
                    demos_board=()):
    """The convergence map: grid starts coloured by time to converge over streamlines and V level sets.

    Parameters
    ----------
    field_velocity, energy : callable or None
        Board points (N, 2) m -> velocities (N, 2) m/s / V (N,); None draws the board only.
    starts : ndarray (S, 2)
        Executed grid starts; `t_converge_s` (S,) NaN where not converged; `converged` (S,) bool.
    skipped : ndarray (Q, 2)
        Grid starts that failed the reach checks before moving.
    """
    fig, ax = plt.subplots(figsize=(7.6, 5.9), dpi=DPI)
    _board_axes(ax, board_size_m, demos_board)
    if field_velocity is not None:
        field_background(ax, field_velocity, energy, board_size_m)
    conv = np.asarray(converged, dtype=bool)
    t = np.asarray(t_converge_s, dtype=float)
    starts = np.asarray(starts, dtype=float).reshape(-1, 2)
    if conv.any():
        sc = ax.scatter(starts[conv, 0], starts[conv, 1], c=t[conv], cmap="viridis", s=70, edgecolors="black",
                        linewidths=0.6, zorder=5)
        cb = fig.colorbar(sc, ax=ax, shrink=0.8, pad=0.02)
        cb.set_label("time to converge (s)")
    if (~conv).any():
        ax.scatter(starts[~conv, 0], starts[~conv, 1], marker="X", c=FAIL_RGB, s=90, edgecolors="black",
                   linewidths=0.6, zorder=6, label=f"not converged ({int((~conv).sum())})")
    skipped = np.asarray(skipped, dtype=float).reshape(-1, 2)
    if len(skipped):
        ax.scatter(skipped[:, 0], skipped[:, 1], marker="s", facecolors="none", edgecolors=SKIP_RGB, s=45,
                   linewidths=1.2, zorder=4, label=f"skipped: unreachable or path off the board ({len(skipped)})")
    _goal(ax, goal)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.11), fontsize=7.5, ncol=2, framealpha=0.9)
    ax.set_title(f"convergence map: {len(starts)} executed starts, {len(skipped)} skipped", fontsize=10)
    fig.tight_layout()
    return fig
