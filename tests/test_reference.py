"""`benchmark reference`: the unconstrained kernel-regression field, on synthetic demos and one LASA shape."""

import json
import subprocess
import sys

import numpy as np
from numpy.testing import assert_array_almost_equal

from robot_app.benchmarks.reference import SETTINGS, kernel_field, means_by_setting
from robot_app.ds.rollout import rollout

SPACING_MM = 1.0   # demo sample spacing of the synthetic line
SPEED_MM_S = 20.0  # its constant speed


def line_demo(n=200):
    """A demo along the x axis at constant speed: samples (n, 2) and velocities (n, 2)."""
    x = np.stack([np.arange(n) * SPACING_MM, np.zeros(n)], axis=1)
    return x, np.tile([SPEED_MM_S, 0.0], (n, 1))


def test_field_returns_the_demo_velocity_at_its_samples():
    x, v = line_demo()
    rng = np.random.default_rng(0)
    v_noisy = v + rng.normal(0.0, 1.0, v.shape)
    field = kernel_field(x, v_noisy, bandwidth=0.05 * SPACING_MM, gain=3.0)
    assert_array_almost_equal(field(x), v_noisy, decimal=6)  # a narrow kernel memorises the samples


def test_pull_brings_an_offset_start_back_onto_the_demo_at_the_gain():
    x, v = line_demo()
    gain = 3.0
    field = kernel_field(x, v, bandwidth=0.5, gain=gain)
    offset_mm, dt_s, steps = 2.0, 0.01, 100
    path = rollout(field, np.array([[10.0, offset_mm]]), dt_s, steps + 1)[0]
    # across the line the field is -gain * offset: the offset decays as exp(-gain t)
    assert_array_almost_equal(path[:, 1], offset_mm * np.exp(-gain * dt_s * np.arange(steps + 1)), decimal=3)
    # along it the reproduction moves at the demo's speed
    assert abs((path[-1, 0] - path[0, 0]) / (dt_s * steps) - SPEED_MM_S) < 0.5


def test_means_are_ordered_best_sea_first():
    rows = [{"shape": s, "bandwidth_mm": h, "gain_per_s": g, "sea": sea, "vrmse_demo": 1.0, "dtw": 2.0, "frechet": 1.5,
             "final_dist": 0.5} for s, h, g, sea in [("A", 1, 0, 10.0), ("B", 1, 0, 30.0), ("A", 2, 3, 5.0),
                                                     ("B", 2, 3, 15.0)]]
    means = means_by_setting(rows)
    assert [(m["bandwidth_mm"], m["gain_per_s"], m["sea"]) for m in means] == [(2, 3, 10.0), (1, 0, 20.0)]


def test_benchmark_reference_scores_every_setting_on_a_shape(tmp_path):
    out = tmp_path / "ref"
    proc = subprocess.run([sys.executable, "-m", "robot_app", "benchmark", "reference", "--shapes", "Line",
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    r = json.loads((out / "results.json").read_text())
    assert sorted((m["bandwidth_mm"], m["gain_per_s"]) for m in r["means"]) == sorted(SETTINGS)
    assert all(np.isfinite(m[k]) and m[k] >= 0 for m in r["means"] for k in ("sea", "vrmse_demo", "dtw", "frechet"))
    assert "| Line |" in (out / "table.md").read_text()
