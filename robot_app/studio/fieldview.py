"""The learned field drawn for the board: streamlines and the Lyapunov function's level sets.

One transparent PNG over the board and a margin around it (`OVERLAY_MARGIN_M`), in board
metres with the model's goal where its placement put it. Moving the goal translates the
whole field (`robot_app.robot.field.Placement`), so the page shows a retargeted field by
shifting the same image.
"""

import io

import numpy as np

OVERLAY_MARGIN_M = 0.15  # the image covers the board and this much around it, so a moved goal keeps it drawn, m
OVERLAY_PX_PER_M = 1000.0  # image resolution, px per board metre
STREAM_GRID = 60  # velocity samples per axis for the streamlines
LEVEL_GRID = 120  # energy samples per axis for the level sets
LEVEL_COUNT = 8  # level sets drawn (quantiles of V over the board)
STREAM_RGB = "#6f86c6"
LEVEL_RGB = "#d08a2c"


def overlay_extent(board_size_m, goal_board_m) -> tuple:
    """(u0, u1, v0, v1) m: the board grown by `OVERLAY_MARGIN_M` (the page shifts it with the goal)."""
    w, h = np.asarray(board_size_m, dtype=float) / 2 + OVERLAY_MARGIN_M
    return (-w, w, -h, h)


def field_overlay_png(field, board_size_m) -> tuple:
    """Streamlines of `field` (a `BoardField`) and level sets of its model's V, as PNG bytes.

    Returns
    -------
    png : bytes
        RGBA image, transparent where nothing is drawn.
    extent : tuple (u0, u1, v0, v1)
        Board metres the image spans, at the field's current goal.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    u0, u1, v0, v1 = extent = overlay_extent(board_size_m, field.goal_board_m)
    width_px, height_px = int(round((u1 - u0) * OVERLAY_PX_PER_M)), int(round((v1 - v0) * OVERLAY_PX_PER_M))
    fig = plt.figure(figsize=(width_px / 100, height_px / 100), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.set_axis_off()
    su, sv = np.meshgrid(np.linspace(u0, u1, STREAM_GRID), np.linspace(v0, v1, STREAM_GRID))
    vel = field.velocity(np.column_stack([su.ravel(), sv.ravel()])).reshape(su.shape + (2,))
    ax.streamplot(su, sv, vel[..., 0], vel[..., 1], color=STREAM_RGB, density=1.6, linewidth=0.9, arrowsize=0.9)
    model = field.model
    if hasattr(model, "energy"):
        lu, lv = np.meshgrid(np.linspace(u0, u1, LEVEL_GRID), np.linspace(v0, v1, LEVEL_GRID))
        pts = np.column_stack([lu.ravel(), lv.ravel()])
        energy = np.asarray(model.energy(field.placement.to_model(pts)), dtype=float).reshape(lu.shape)
        w, h = np.asarray(board_size_m, dtype=float) / 2
        on_board = (np.abs(lu) <= w) & (np.abs(lv) <= h)
        levels = np.unique(np.quantile(energy[on_board], np.linspace(0.03, 0.85, LEVEL_COUNT)))
        ax.contour(lu, lv, energy, levels=levels, colors=LEVEL_RGB, linewidths=1.2, alpha=0.8)
    ax.set_xlim(u0, u1)
    ax.set_ylim(v0, v1)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", transparent=True, dpi=100)
    plt.close(fig)
    return buf.getvalue(), extent
