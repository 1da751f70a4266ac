"""SEDS: stability constraints, reproduction of a synthetic stroke, convergence, model files."""

import numpy as np
import pytest
import torch
from numpy.testing import assert_allclose, assert_array_equal

from robot_app.baselines import check_lasa
from robot_app.baselines.seds import SEDS, SEDSConfig, fit_seds, seds_velocity_torch
from robot_app.errors import UserError
from strokes import GOAL_MM, arc_stroke, assert_random_starts_converge, assert_reproduces_arc

MARGIN_PER_S = SEDSConfig().stability_margin_per_s
REPRO_MEAN_TOL_MM = 1.0  # mean distance of a reproduction to its 40 mm demo
FINAL_TOL_MM = 0.5


@pytest.fixture(scope="module")
def demos():
    return arc_stroke()


@pytest.fixture(scope="module")
def model(demos):
    return fit_seds(demos, SEDSConfig(n_components=4, stability_margin_per_s=MARGIN_PER_S), seed=0,
                    progress=False)


def test_fitted_matrices_have_negative_definite_symmetric_parts(model):
    for A in model.A:
        eig = np.linalg.eigvalsh(A + A.T)
        assert np.all(eig <= -2.0 * MARGIN_PER_S * (1.0 - 1e-9))
    assert model.training["max_symmetric_eigenvalue_per_s"] < 0.0


def test_quadratic_energy_decays_at_the_margin_rate(model):
    """d/dt 0.5 |x - x*|^2 <= -margin |x - x*|^2: |x - x*| shrinks at least like exp(-margin t)."""
    x = np.random.default_rng(1).uniform(GOAL_MM - 80.0, GOAL_MM + 80.0, size=(2000, 2))
    z = x - model.goal
    v_dot = np.sum(z * model.velocity(x), axis=1)
    assert np.all(v_dot <= -MARGIN_PER_S * np.sum(z * z, axis=1) * (1.0 - 1e-9))
    assert_allclose(model.energy(x), 0.5 * np.sum((x - GOAL_MM) ** 2, axis=1), rtol=1e-9)


def test_goal_is_the_mean_end_point_and_an_equilibrium(model, demos):
    assert_allclose(model.goal, np.mean([tr.x[-1] for tr in demos], axis=0))
    assert_allclose(model.velocity(model.goal), np.zeros(2), atol=1e-12)


def test_numpy_field_matches_the_torch_training_twin(model):
    x = np.random.default_rng(2).uniform(GOAL_MM - 60.0, GOAL_MM + 60.0, size=(500, 2))
    z = torch.from_numpy(x - model.goal)
    v_t = seds_velocity_torch(z, torch.from_numpy(model.log_priors), torch.from_numpy(model.means),
                              torch.from_numpy(model.covariances), torch.from_numpy(model.A)).numpy()
    assert_allclose(model.velocity(x), v_t, rtol=1e-10, atol=1e-10)


def test_single_state_and_far_states(model):
    x = np.array([[GOAL_MM[0] + 30.0, GOAL_MM[1] - 5.0], [1e5, -1e5]])
    batch = model.velocity(x)
    assert_allclose(model.velocity(x[0]), batch[0])
    assert model.velocity(x[0]).shape == (2,)
    assert np.all(np.isfinite(batch))


def test_reproduces_the_synthetic_stroke(model, demos):
    assert_reproduces_arc(model, demos, REPRO_MEAN_TOL_MM, FINAL_TOL_MM)


def test_random_starts_converge_under_the_certificate_integrator(model, demos):
    assert_random_starts_converge(model, demos, seed=3)


def test_likelihood_objective_is_stable_and_fits(demos):
    m = fit_seds(demos, SEDSConfig(n_components=4, objective="likelihood", max_iterations=200), progress=False)
    assert np.all(m.symmetric_eigenvalues() < 0.0)
    assert m.training["objective"] < m.training["objective_initial"]
    assert check_lasa.velocity_rmse(m, demos) < 0.2 * np.max([np.abs(tr.x_dot).max() for tr in demos])


def test_same_seed_same_model(demos, model):
    again = fit_seds(demos, SEDSConfig(n_components=4, stability_margin_per_s=MARGIN_PER_S), seed=0,
                     progress=False)
    assert_array_equal(again.A, model.A)


def test_save_load_round_trip(model, tmp_path):
    path = tmp_path / "seds.pt"
    model.save(path)
    payload = torch.load(path, weights_only=True)
    assert payload["method"] == "seds" and payload["schema"] == 1 and payload["certificate"] is None
    loaded = SEDS.load(path)
    x = np.random.default_rng(4).uniform(GOAL_MM - 50.0, GOAL_MM + 50.0, size=(100, 2))
    assert_array_equal(loaded.velocity(x), model.velocity(x))
    assert loaded.training == model.training and loaded.units == "mm"
    assert loaded.config == model.config


def _assert_one_line_error(path, match):
    with pytest.raises(UserError, match=match) as info:
        SEDS.load(path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message


def test_bad_files_give_one_line_errors(model, tmp_path):
    _assert_one_line_error(tmp_path / "missing.pt", "no such model file")
    text = tmp_path / "notes.pt"
    text.write_text("not a model\n")
    _assert_one_line_error(text, "not a readable model file")
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    _assert_one_line_error(foreign, "not a robot_app model file")
    path = tmp_path / "seds.pt"
    model.save(path)
    payload = torch.load(path, weights_only=True)
    for name, change, match in [
        ("future.pt", {"schema": 99}, "schema 99 is not supported"),
        ("clfdm.pt", {"method": "clfdm"}, "is a 'clfdm' model, not 'seds'"),
        ("noparams.pt", {"params": {}}, "parameter 'log_priors' is missing"),
    ]:
        torch.save(dict(payload, **change), tmp_path / name)
        _assert_one_line_error(tmp_path / name, match)
    nan = dict(payload, params=dict(payload["params"], A=payload["params"]["A"] * float("nan")))
    torch.save(nan, tmp_path / "nan.pt")
    _assert_one_line_error(tmp_path / "nan.pt", "NaN")


def test_config_and_input_validation(model):
    with pytest.raises(UserError, match="objective"):
        SEDSConfig(objective="angle")
    with pytest.raises(UserError, match="n_components"):
        SEDSConfig(n_components=0)
    with pytest.raises(UserError, match="state has shape"):
        model.velocity(np.zeros((4, 3)))
    with pytest.raises(UserError, match="no demonstrations"):
        fit_seds([], progress=False)
