"""Synthetic demonstration strokes for tests (no simulator, no LASA)."""

import numpy as np

from robot_app.ds.data import Trajectory
from robot_app.ds.stability import HORIZON_FACTOR, certificate_box, converge_from

STROKE_MM = 40.0  # size of the synthetic stroke


def synthetic_stroke(n_demos=3, k=300, duration_s=2.0, seed=0, goal=(5.0, -3.0), size=STROKE_MM):
    """Quarter-turn spirals into `goal` with a minimum-jerk speed profile, slightly varied.

    Returns a list of Trajectory with positions (k, 2) in the units of `size` and `goal`.
    """
    rng = np.random.default_rng(seed)
    goal = np.asarray(goal, dtype=float)
    t = np.linspace(0.0, duration_s, k)
    s = t / duration_s
    phase = 10 * s**3 - 15 * s**4 + 6 * s**5  # 0 -> 1
    demos = []
    for _ in range(n_demos):
        r = size * (1 - phase) * (1 + 0.05 * rng.normal())
        theta = 0.5 * np.pi * (1 - phase) + 0.05 * rng.normal()
        x = goal + np.stack([r * np.cos(theta), r * np.sin(theta)], axis=1)
        demos.append(Trajectory(t, x, np.gradient(x, t, axis=0)))
    return demos


GOAL_MM = np.array([120.0, -40.0])  # goal of `arc_stroke`


def arc_demo(radius_mm, phase0_rad, duration_s=2.0, n=200):
    """A quarter-turn spiral into GOAL_MM that starts moving and ends at rest."""
    t = np.linspace(0.0, duration_s, n)
    sigma = 1.0 - (1.0 - t / duration_s) ** 3
    rho = radius_mm * (1.0 - sigma)
    phi = phase0_rad + 0.5 * np.pi * sigma
    x = GOAL_MM + np.c_[rho * np.cos(phi), rho * np.sin(phi)]
    return Trajectory(t_s=t, x=x, x_dot=np.gradient(x, t, axis=0))


def arc_stroke():
    """Three arcs into GOAL_MM (mm), used by the baseline tests."""
    return [arc_demo(40.0, 0.0), arc_demo(36.0, 0.15), arc_demo(44.0, -0.15)]


def assert_reproduces_arc(model, demos, mean_tol_mm: float = 1.0, final_tol_mm: float = 0.5):
    """Each demo's RK4 reproduction (its own time steps) stays near it and ends at GOAL_MM."""
    from robot_app.baselines.check_lasa import rk4_rollout

    for tr in demos:
        xs = rk4_rollout(model.velocity, tr.x[:1], np.diff(tr.t_s))[:, 0]
        assert np.mean(np.linalg.norm(xs - tr.x, axis=1)) < mean_tol_mm
        assert np.linalg.norm(xs[-1] - GOAL_MM) < final_tol_mm


def assert_random_starts_converge(model, demos, seed: int, n_starts: int = 300):
    """Every seeded start in the certificate's box reaches 1 mm of the goal under its integrator."""
    lo, hi = certificate_box(demos)
    starts = np.random.default_rng(seed).uniform(lo, hi, size=(n_starts, 2))
    horizon_s = HORIZON_FACTOR * max(tr.t_s[-1] - tr.t_s[0] for tr in demos)
    assert converge_from(model, starts, 1.0, horizon_s, float(np.max(hi - lo)))["converged_fraction"] == 1.0
