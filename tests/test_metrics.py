"""Metrics on hand-computable cases, and RK4 on a linear system with a known solution."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from robot_app.ds.data import Trajectory
from robot_app.ds.metrics import demo_metrics, dtw_distance, frechet_distance, rms_norm, swept_error_area
from robot_app.ds.rollout import reproduce, rollout


def test_sea_of_parallel_segments_is_length_times_offset():
    s = np.linspace(0.0, 10.0, 51)
    demo = np.stack([s, np.zeros_like(s)], axis=1)
    repro = demo + [0.0, 0.5]
    assert swept_error_area(demo, repro) == pytest.approx(10.0 * 0.5)


def test_sea_of_identical_paths_is_zero_and_symmetric():
    rng = np.random.default_rng(0)
    a, b = np.cumsum(rng.normal(size=(40, 2)), axis=0), np.cumsum(rng.normal(size=(40, 2)), axis=0)
    assert swept_error_area(a, a) == 0.0
    assert swept_error_area(a, b) == pytest.approx(swept_error_area(b, a))


def test_sea_of_a_triangle_wedge():
    # Demo along x, reproduction fanning out linearly: area of the triangle 0.5 * L * H.
    s = np.linspace(0.0, 4.0, 101)
    demo = np.stack([s, 0 * s], axis=1)
    repro = np.stack([s, 0.25 * s], axis=1)
    assert swept_error_area(demo, repro) == pytest.approx(0.5 * 4.0 * 1.0)


def test_dtw_of_time_shifted_copies_is_small_and_of_offset_paths_exact():
    s = np.linspace(0, 1, 30)
    a = np.stack([s, 0 * s], axis=1)
    # A pure re-timing (repeated samples) aligns perfectly.
    b = np.concatenate([a[:1], a[:1], a])
    assert dtw_distance(a, b) == pytest.approx(0.0)
    # A constant offset of 0.1 costs 0.1 per aligned pair, at least n pairs.
    assert dtw_distance(a, a + [0.0, 0.1]) == pytest.approx(0.1 * len(a))


def test_dtw_matches_a_plain_double_loop():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(13, 2)), rng.normal(size=(9, 2))
    acc = np.full((14, 10), np.inf)
    acc[0, 0] = 0
    for i in range(1, 14):
        for j in range(1, 10):
            c = np.linalg.norm(a[i - 1] - b[j - 1])
            acc[i, j] = c + min(acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1])
    assert dtw_distance(a, b) == pytest.approx(acc[13, 9])


def test_frechet_of_retimed_copies_is_zero_and_of_offset_paths_the_offset():
    s = np.linspace(0, 1, 30)
    a = np.stack([s, 0 * s], axis=1)
    assert frechet_distance(a, np.concatenate([a[:1], a[:1], a])) == pytest.approx(0.0)
    assert frechet_distance(a, a + [0.0, 0.1]) == pytest.approx(0.1)
    # A detour of height 0.5 midway: the leash must reach its top from the straight path.
    bump = a.copy()
    bump[15, 1] = 0.5
    assert frechet_distance(a, bump) == pytest.approx(0.5)


def test_frechet_matches_a_plain_double_loop():
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(13, 2)), rng.normal(size=(9, 2))
    acc = np.full((14, 10), np.inf)
    acc[0, 0] = 0
    for i in range(1, 14):
        for j in range(1, 10):
            c = np.linalg.norm(a[i - 1] - b[j - 1])
            acc[i, j] = max(c, min(acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1]))
    assert frechet_distance(a, b) == pytest.approx(acc[13, 9])
    assert frechet_distance(a, b) == pytest.approx(frechet_distance(b, a))


def test_rms_norm():
    assert rms_norm([[3.0, 4.0], [0.0, 0.0]]) == pytest.approx(np.sqrt(12.5))


def test_rk4_rollout_of_linear_decay_is_fourth_order():
    rate = 1.3
    x0 = np.array([[2.0, -1.0], [0.5, 0.5]])
    out = rollout(lambda x: -rate * x, x0, np.array([0.01, 0.02]), 101)
    assert out.shape == (2, 101, 2)
    assert_allclose(out[0, -1], x0[0] * np.exp(-rate * 1.0), rtol=1e-9)
    # Halving the step divides the global error by 2^4.
    exact = x0[1] * np.exp(-rate * 2.0)
    err = [np.abs(rollout(lambda x: -rate * x, x0[1:], dt, n)[0, -1] - exact).max()
           for dt, n in ((0.04, 51), (0.02, 101))]
    assert 15.0 < err[0] / err[1] < 17.0


class _Linear:
    """A field x_dot = -x with the model interface."""

    goal = np.zeros(2)

    def velocity(self, x):
        return -np.asarray(x)


def test_demo_metrics_of_an_exact_model_are_zero():
    t = np.linspace(0, 3, 301)
    x = np.stack([np.exp(-t) * 2.0, np.exp(-t) * -1.0], axis=1)
    demo = Trajectory(t, x, -x)
    repro = reproduce(_Linear(), [demo])[0]
    m = demo_metrics(_Linear(), demo, repro)
    assert m["sea"] < 1e-6
    assert m["vrmse_demo"] == pytest.approx(0.0, abs=1e-12)
    assert m["vrmse_repro"] < 1e-6
    assert m["dtw"] < 1e-5
    assert m["frechet"] < 1e-6
    assert m["final_dist"] == pytest.approx(np.linalg.norm(x[-1]), rel=1e-6)
