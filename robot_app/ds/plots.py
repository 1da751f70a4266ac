"""Figures in the style of the paper's Fig. 2: the field with demos and reproductions, and y-space."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from robot_app.io.atomic import write_png_atomic  # noqa: E402

GRID_POINTS = 120  # per axis, for streamlines and level sets


def field_box(trajectories, margin: float = 0.25):
    """Square box (lo (2,), hi (2,)) around the demos, enlarged by `margin` of its size."""
    pts = np.concatenate([tr.x for tr in trajectories])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo).max() * (1 + 2 * margin)
    return centre - half, centre + half


def draw_field(ax, model, trajectories, reproductions, title: str = ""):
    """Streamlines of the field, Lyapunov level sets, demos (white dots), reproductions (red)."""
    lo, hi = field_box(trajectories)
    xs, ys = np.linspace(lo[0], hi[0], GRID_POINTS), np.linspace(lo[1], hi[1], GRID_POINTS)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    vel = model.velocity(pts)
    speed = np.linalg.norm(vel, axis=1).reshape(gx.shape)
    ax.set_facecolor("black")
    ax.streamplot(xs, ys, vel[:, 0].reshape(gx.shape), vel[:, 1].reshape(gx.shape), color=speed,
                  cmap="inferno", density=1.2, linewidth=0.6, arrowsize=0.6)
    energy = model.energy(pts).reshape(gx.shape)
    levels = np.quantile(energy, np.linspace(0.02, 0.9, 9))
    ax.contour(gx, gy, energy, levels=np.unique(levels), colors="cyan", linewidths=0.5, alpha=0.6)
    for tr in trajectories:
        ax.plot(tr.x[::8, 0], tr.x[::8, 1], ".", color="white", ms=1.5)
    for rp in reproductions:
        ax.plot(rp[:, 0], rp[:, 1], "-", color="red", lw=1.2)
    ax.plot(*model.goal, "o", color="white", ms=4, mec="black")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=8)


def draw_y_space(ax, model, reproductions):
    """Reproductions mapped through y = g(x), start points as solid dots (normalised units)."""
    for rp in reproductions:
        y = model.transform(rp)
        ax.plot(y[:, 0], y[:, 1], "-", lw=1.0)
        ax.plot(y[0, 0], y[0, 1], "o", ms=3, color="black")
    ax.plot(0, 0, "+", color="black")
    ax.set_aspect("equal")
    ax.set_title("y = g(x)", fontsize=8)
    ax.tick_params(labelsize=6)


def save_model_figure(path, model, trajectories, reproductions, title: str) -> None:
    """The field (dark) and, for the Lyapunov DS, the y-space trajectories (white); 2-D only."""
    y_space = hasattr(model, "transform")
    fig, axes = plt.subplots(1, 2 if y_space else 1, figsize=(8 if y_space else 4, 4), dpi=120, squeeze=False)
    draw_field(axes[0, 0], model, trajectories, reproductions, title)
    if y_space:
        draw_y_space(axes[0, 1], model, reproductions)
    fig.tight_layout()
    write_png_atomic(path, fig)
