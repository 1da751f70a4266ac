"""Reproduction accuracy metrics (LASA convention: positions in mm, velocities in mm/s).

- SEA, swept error area (Khansari-Zadeh & Billard 2014, CLF-DM): the sum over k of the area of
  the quadrilateral demo(k), demo(k+1), repro(k+1), repro(k) (shoelace formula, as MATLAB's
  polyarea; 2-D only).
- Vrmse at demo points: RMS over the demo's samples of ``|f(x_demo) - x_dot_demo|``.
- Vrmse along the reproduction: RMS over k of ``|f(x_repro(k)) - x_dot_demo(k)|``.
- DTW distance: the cumulative Euclidean cost of the optimal dynamic-time-warping alignment of
  reproduction and demo (classic symmetric step pattern), in length units.
- Fréchet distance: the discrete Fréchet distance of reproduction and demo (Eiter & Mannila
  1994): the least, over monotone alignments of their samples, of the largest distance between
  aligned samples, in length units (the leash a walker on each path needs).
- Final distance: ``|repro(K) - goal|`` at the demo's horizon.
"""

import numpy as np


def quad_areas(a0, a1, b1, b0) -> np.ndarray:
    """Shoelace areas of the quadrilaterals (a0[k], a1[k], b1[k], b0[k]); each input (K, 2)."""
    pts = np.stack([a0, a1, b1, b0], axis=1)  # (K, 4, 2)
    x, y = pts[..., 0], pts[..., 1]
    return 0.5 * np.abs(np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1))


def swept_error_area(demo, repro) -> float:
    """SEA between a demo and its reproduction, both (K, 2)."""
    demo, repro = np.asarray(demo), np.asarray(repro)
    if demo.shape != repro.shape or demo.shape[1] != 2:
        raise ValueError(f"SEA needs two (K, 2) paths of the same length, got {demo.shape}, {repro.shape}")
    return float(np.sum(quad_areas(demo[:-1], demo[1:], repro[1:], repro[:-1])))


def rms_norm(diff) -> float:
    """sqrt(mean_k |diff_k|^2) for diff (K, d)."""
    return float(np.sqrt(np.mean(np.sum(np.asarray(diff) ** 2, axis=1))))


def _alignment_cost(a, b, combine) -> float:
    """The optimal monotone alignment of paths a (n, d) and b (m, d) under one recursion.

    ``acc[i, j] = combine(cost[i, j], min(acc[i-1, j-1], acc[i-1, j], acc[i, j-1]))`` with the
    Euclidean distance of samples i and j as cost; returns ``acc[n, m]``. Vectorised over
    anti-diagonals: O(n m) memory, O(n + m) Python steps.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    n, m = len(a), len(b)
    cost = np.sqrt(np.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=2))
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for s in range(2, n + m + 1):  # s = i + j in 1-based indices
        i = np.arange(max(1, s - m), min(n, s - 1) + 1)
        j = s - i
        best = np.minimum(np.minimum(acc[i - 1, j - 1], acc[i - 1, j]), acc[i, j - 1])
        acc[i, j] = combine(cost[i - 1, j - 1], best)
    return float(acc[n, m])


def dtw_distance(a, b) -> float:
    """Cumulative Euclidean cost of the optimal DTW alignment of paths a (n, d) and b (m, d)."""
    return _alignment_cost(a, b, np.add)


def frechet_distance(a, b) -> float:
    """Discrete Fréchet distance of paths a (n, d) and b (m, d): the alignment's largest step, minimised."""
    return _alignment_cost(a, b, np.maximum)


def demo_metrics(model, demo, repro) -> dict:
    """All metrics of one demonstration (a Trajectory) and its reproduction (K, d)."""
    v_demo_pts = model.velocity(demo.x)
    v_repro = model.velocity(repro)
    return {
        "sea": swept_error_area(demo.x, repro) if demo.dim == 2 else float("nan"),
        "vrmse_demo": rms_norm(v_demo_pts - demo.x_dot),
        "vrmse_repro": rms_norm(v_repro - demo.x_dot),
        "dtw": dtw_distance(repro, demo.x),
        "frechet": frechet_distance(repro, demo.x),
        "final_dist": float(np.linalg.norm(repro[-1] - model.goal)),
    }


def evaluate(model, trajectories, reproductions) -> list:
    """Per-demo metric dicts for a list of demos and their reproductions."""
    return [demo_metrics(model, tr, rp) for tr, rp in zip(trajectories, reproductions)]


def summarise(per_demo) -> dict:
    """Means over demos of each metric, plus the SEA summed over demos (``sea_sum``)."""
    keys = per_demo[0].keys()
    out = {k: float(np.mean([m[k] for m in per_demo])) for k in keys}
    out["sea_sum"] = float(np.sum([m["sea"] for m in per_demo]))
    return out
