"""The certificate refuses what it cannot vouch for: non-finite errors, non-positive time bounds."""

import copy
import math

import numpy as np
import pytest

from robot_app.ds.config import ModelConfig, Preset, TrainConfig
from robot_app.ds.stability import certify, failed_checks, grid_checks, certificate_box
from robot_app.ds.train import train
from strokes import synthetic_stroke

UNITS = "mm"


def tiny_preset(stride=5):
    # L-BFGS fits the small field in 40 evaluations well enough for every random start to arrive.
    return Preset(ModelConfig(width=8, n_width=16),
                  TrainConfig(warmup_iterations=20, iterations=40, stride=stride, dynamics_optimizer="lbfgs"))


@pytest.fixture(scope="module")
def stroke_and_model():
    demos = synthetic_stroke(n_demos=2, k=100)
    return demos, train(demos, tiny_preset(), UNITS, progress=False)


def test_one_pass_grid_matches_the_separate_calls(stroke_and_model):
    demos, model = stroke_and_model
    lo, hi = certificate_box(demos)
    x = np.random.default_rng(0).uniform(lo, hi, (300, 2))
    q = model.lyapunov_quantities(x)
    np.testing.assert_allclose(q["energy"], model.energy(x), rtol=1e-12)
    np.testing.assert_allclose(q["energy_rate"], model.energy_rate(x), rtol=1e-12)
    np.testing.assert_allclose(q["jacobian_det"], model.jacobian_det(x), rtol=1e-12)
    np.testing.assert_allclose(q["y_norm"], np.linalg.norm(model.transform(x), axis=1), rtol=1e-12)
    grid = grid_checks(model, lo, hi)
    assert grid["convergence_time_bound_proven"] and grid["convergence_time_bound_s"] > 0


def test_certificate_of_a_sound_model_lists_no_failure(stroke_and_model):
    demos, model = stroke_and_model
    cert = certify(model, demos)
    assert cert["failed_checks"] == [] and cert["passed"]
    assert math.isfinite(cert["demo_rms_velocity"]) and math.isfinite(cert["val_rms_velocity"])


def test_nan_validation_error_fails_the_certificate(stroke_and_model):
    # A stride longer than the demos leaves no validation samples: validation error NaN.
    demos, model = stroke_and_model
    unvalidated = train(demos, tiny_preset(stride=250), UNITS, progress=False)
    assert math.isnan(unvalidated.training["val_rms_velocity"])
    # The same sound field, reported with that training's NaN validation error, is refused.
    model = copy.copy(model)
    model.training = {**model.training, "val_rms_velocity": unvalidated.training["val_rms_velocity"]}
    cert = certify(model, demos)
    assert not cert["passed"]
    assert cert["failed_checks"] == ["finite validation error"]


def test_non_positive_time_bound_fails_the_certificate():
    # A stroke far smaller than the 1 mm tolerance: the whole grid lies inside the tolerance
    # sphere, so the proven bound ln(|y|max / |y|tol) / beta is negative.
    demos = synthetic_stroke(n_demos=2, k=100, size=0.05)
    model = train(demos, tiny_preset(), UNITS, progress=False)
    cert = certify(model, demos)
    assert cert["convergence_time_bound_s"] < 0
    assert not cert["passed"]
    assert "positive convergence-time bound" in cert["failed_checks"]


def test_failed_checks_names_each_condition():
    grid = {"v_nonpositive": 0, "vdot_nonnegative": 0, "det_sign_changes": 0, "det_nonfinite": 0,
            "convergence_time_bound_proven": True, "convergence_time_bound_s": 12.0}
    conv = {"not_converged": 0}
    errors = {"demo_rms_velocity": 1.0, "val_rms_velocity": 1.5}
    assert failed_checks(grid, conv, errors, 20.0) == []
    assert failed_checks(grid, conv, errors, 0.0) == ["positive horizon"]
    assert failed_checks(grid, conv, {**errors, "demo_rms_velocity": math.inf}, 20.0) == ["finite demo velocity error"]
    assert failed_checks({**grid, "convergence_time_bound_s": math.nan}, conv, errors, 20.0) == [
        "positive convergence-time bound"]
    # No proof claimed (the faithful network): a NaN bound is no failure; baselines keep no validation set.
    unproven = {**grid, "convergence_time_bound_proven": False, "convergence_time_bound_s": math.nan}
    assert failed_checks(unproven, conv, {"demo_rms_velocity": 1.0}, 20.0) == []
    assert failed_checks({**grid, "vdot_nonnegative": 3}, {"not_converged": 2}, errors, 20.0) == [
        "V_dot < 0", "random starts converge"]


class _LinearField:
    """x_dot = -rate x towards the origin, in mm: |x(t)| = |x0| exp(-rate t)."""

    goal = np.zeros(2)
    units = "mm"

    def __init__(self, rate):
        self.rate = rate

    def velocity(self, x):
        return -self.rate * (np.asarray(x) - self.goal)


@pytest.mark.parametrize("rate", [0.3, 2.0])
def test_times_to_converge_match_the_exponential_decay(rate):
    from robot_app.ds.stability import integrate_starts

    starts = np.random.default_rng(4).uniform(-50.0, 50.0, size=(20, 2))
    tol = 1.0
    _, t_hit = integrate_starts(_LinearField(rate), starts, tol, horizon_s=60.0, box_size=100.0)
    expected = np.maximum(0.0, np.log(np.linalg.norm(starts, axis=1) / tol) / rate)  # 0: started within tol
    # RK4 at these steps is exact to ~1e-5 relative; the crossing is interpolated within a step
    # (linear in the distance), so the error is a small fraction of the 0.1 s step.
    np.testing.assert_allclose(t_hit, expected, atol=0.02)


class _FastSpin:
    """Circles the goal at 10^7 rad/s and never arrives: RK4 steps capped to 2 % of the box shrink to nanoseconds."""

    goal = np.zeros(2)
    units = "mm"

    def velocity(self, x):
        x = np.asarray(x) - self.goal
        return 1e7 * np.stack([-x[:, 1], x[:, 0]], axis=1)


def test_a_start_whose_steps_shrink_to_nothing_is_not_converged_instead_of_running_forever():
    from robot_app.ds.stability import converge_from

    starts = np.random.default_rng(5).uniform(-50.0, 50.0, size=(3, 2))
    # 60 s at ~4e-9 s per step would be ~10^10 steps; the cap ends it after MAX_STEPS
    conv = converge_from(_FastSpin(), starts, 1.0, horizon_s=60.0, box_size=100.0)
    assert conv["converged_fraction"] == 0.0 and conv["not_converged"] == 3 and conv["nonfinite"] == 0
