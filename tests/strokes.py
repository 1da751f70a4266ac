"""A small synthetic stroke for the baseline tests: three arcs into one goal, in mm."""

import numpy as np

from robot_app.ds.data import Trajectory

GOAL_MM = np.array([120.0, -40.0])


def arc_demo(radius_mm, phase0_rad, duration_s=2.0, n=200):
    """A quarter-turn spiral into GOAL_MM that starts moving and ends at rest."""
    t = np.linspace(0.0, duration_s, n)
    sigma = 1.0 - (1.0 - t / duration_s) ** 3
    rho = radius_mm * (1.0 - sigma)
    phi = phase0_rad + 0.5 * np.pi * sigma
    x = GOAL_MM + np.c_[rho * np.cos(phi), rho * np.sin(phi)]
    return Trajectory(t_s=t, x=x, x_dot=np.gradient(x, t, axis=0))


def synthetic_stroke():
    return [arc_demo(40.0, 0.0), arc_demo(36.0, 0.15), arc_demo(44.0, -0.15)]
