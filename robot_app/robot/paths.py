"""Small path tools of execution: minimum-jerk moves, field rollouts to convergence, path distance.

Pure numpy + scipy; the field rollout is `robot_app.ds.rollout.rollout` (RK4).
"""

import numpy as np
from scipy.spatial import cKDTree

from robot_app.ds.rollout import rollout

ROLLOUT_CHUNK_S = 1.0  # the rollout is integrated in chunks of this length until every start converged


def min_jerk(p0, p1, duration_s: float, t_s: float):
    """Position (3,) and velocity (3,) at `t_s` of a minimum-jerk move from p0 to p1 (held after)."""
    p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
    tau = min(max(t_s / duration_s, 0.0), 1.0)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration_s if tau < 1.0 else 0.0
    return p0 + s * (p1 - p0), ds * (p1 - p0)


def min_jerk_duration(distance_m: float, peak_speed_m_s: float, min_s: float) -> float:
    """Duration of a minimum-jerk move of `distance_m` whose peak speed is `peak_speed_m_s`."""
    return max(1.875 * distance_m / peak_speed_m_s, min_s)


def rollout_to_goal(field, x0, goal, dt_s: float, t_max_s: float, tol: float) -> list:
    """RK4 rollouts of ``field`` from starts (S, 2) until within `tol` of `goal` or `t_max_s`.

    Integrated in chunks of `ROLLOUT_CHUNK_S`; a start that has converged is not integrated
    further (one slow start does not keep the others running to the horizon).

    Returns a list of S arrays (K_s, 2), each cut at its first sample within `tol` of the goal
    (inclusive) or at the horizon.
    """
    x0 = np.asarray(x0, dtype=float)
    steps = max(1, int(round(ROLLOUT_CHUNK_S / dt_s)))
    chunks, x, t = [[p[None]] for p in x0], x0.copy(), 0.0
    active = np.arange(len(x0))
    while active.size and t < t_max_s - 1e-12:
        n = min(steps, int(round((t_max_s - t) / dt_s)))
        if n < 1:
            break
        path = rollout(field, x[active], dt_s, n + 1)[:, 1:]
        for j, i in enumerate(active):
            chunks[i].append(path[j])
        x[active], t = path[:, -1], t + n * dt_s
        active = active[np.linalg.norm(x[active] - goal, axis=1) > tol]
    out = []
    for c in chunks:
        p = np.concatenate(c)
        inside = np.nonzero(np.linalg.norm(p - goal, axis=1) <= tol)[0]
        out.append(p[: inside[0] + 1] if len(inside) else p)
    return out


def densify(polyline, spacing: float) -> np.ndarray:
    """Points (M, d) along a polyline (K, d) no farther apart than `spacing` (vertices kept)."""
    P = np.asarray(polyline, dtype=float)
    if len(P) < 2:
        return P
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    n = np.maximum(1, np.ceil(seg / spacing).astype(int))
    parts = [P[i] + (P[i + 1] - P[i]) * (np.arange(n[i])[:, None] / n[i]) for i in range(len(seg))]
    return np.vstack(parts + [P[-1:]])


def decimate(polyline, spacing: float) -> np.ndarray:
    """Vertices of a polyline (K, d) at least `spacing` apart along it, first and last kept, (M, d)."""
    P = np.asarray(polyline, dtype=float)
    if len(P) < 3:
        return P
    keep, last = [0], P[0]
    for k in range(1, len(P) - 1):
        if np.linalg.norm(P[k] - last) >= spacing:
            keep.append(k)
            last = P[k]
    keep.append(len(P) - 1)
    return P[keep]


def path_distance(points, polyline, spacing: float = 2e-5) -> np.ndarray:
    """Distance (N,) of each point (N, d) to a polyline (K, d), overestimated by at most spacing / 2.

    The polyline is sampled every `spacing` and the nearest sample found with a k-d tree.
    """
    tree = cKDTree(densify(polyline, spacing))
    return tree.query(np.asarray(points, dtype=float))[0]


def path_deviation(a, b, spacing: float = 2e-5) -> float:
    """Largest distance between two paths (polylines), both directions (a Hausdorff distance)."""
    return float(max(path_distance(a, b, spacing).max(), path_distance(b, a, spacing).max()))
