"""CLF-DM: WSAQF constraints, Vdot <= -rho against a numerical gradient, the discrete-time
safeguard (explicit steps lower V; the goal is an equilibrium; convergence under the
certificate's integrator), reproduction, files."""

import numpy as np
import pytest
import torch
from numpy.testing import assert_allclose, assert_array_equal

from robot_app.baselines.clfdm import SAFEGUARD_DECREASE_CAP, CLFDM, CLFDMConfig, fit_clfdm
from robot_app.baselines.wsaqf import WSAQF, _torch_gradient
from robot_app.ds.data import Trajectory
from robot_app.ds.stability import converge_from
from robot_app.errors import UserError
from strokes import GOAL_MM, arc_stroke, assert_random_starts_converge, assert_reproduces_arc

FD_STEP_MM = 1e-5
REPRO_MEAN_TOL_MM = 1.0
FINAL_TOL_MM = 0.5


@pytest.fixture(scope="module")
def demos():
    return arc_stroke()


@pytest.fixture(scope="module")
def model(demos):
    return fit_clfdm(demos, CLFDMConfig(n_components=4), seed=0, progress=False)


def random_states(n, seed, half_width_mm=80.0):
    return np.random.default_rng(seed).uniform(GOAL_MM - half_width_mm, GOAL_MM + half_width_mm, size=(n, 2))


def numerical_gradient(f, x, h):
    """Central differences of a scalar field f: (N, d) -> (N,), independent of the analytic gradient."""
    return np.stack([(f(x + h * e) - f(x - h * e)) / (2.0 * h) for e in np.eye(x.shape[1])], axis=1)


def test_wsaqf_satisfies_its_constraints(model):
    V = model.lyapunov
    P_mm = V.P  # units are mm here, the frame the constraints are stated in
    for P in P_mm:
        eig = np.linalg.eigvalsh(0.5 * (P + P.T))
        assert np.all(eig >= model.config.eigenvalue_floor - 1e-12)
        assert_allclose(np.sum(eig), 1.0, rtol=1e-12)
    assert np.all(V.weights > 0.0) and np.isclose(V.weights.sum(), 1.0)
    assert_array_equal(V.mu[0], np.zeros(2))
    assert_allclose(P_mm[0], P_mm[0].T)


def test_energy_is_positive_away_from_the_goal(model):
    x = random_states(2000, 1)
    assert np.all(model.energy(x) > 0.0)
    assert model.energy(model.goal) == 0.0


def test_analytic_gradient_matches_finite_differences_and_torch(model):
    x = random_states(500, 2)
    z = x - model.goal
    _, grad = model.lyapunov.value_and_gradient(z)
    assert_allclose(grad, numerical_gradient(model.energy, x, FD_STEP_MM), rtol=1e-5, atol=1e-6)
    V = model.lyapunov
    grad_t = _torch_gradient(torch.from_numpy(z), torch.from_numpy(V.weights), torch.from_numpy(V.P),
                             torch.from_numpy(V.mu)).numpy()
    assert_allclose(grad, grad_t, rtol=1e-12, atol=1e-12)


def test_corrected_field_decreases_energy_at_rate_rho(model):
    """The paper's continuous-time field meets Vdot <= -rho; the safeguarded field meets
    Vdot <= -min(rho, beta V / h), and the plain regression violates the bound somewhere."""
    x = random_states(3000, 3)
    grad_fd = numerical_gradient(model.energy, x, FD_STEP_MM)
    rho = model.rho(x)
    for v, bound in [(model.continuous_velocity(x), rho), (model.velocity(x), safeguard_rate(model, x))]:
        v_dot = np.sum(grad_fd * v, axis=1)
        tol = 1e-5 * np.linalg.norm(grad_fd, axis=1) * np.linalg.norm(v, axis=1) + 1e-9
        assert np.all(v_dot <= -bound + tol)
    assert np.all(rho[np.linalg.norm(x - model.goal, axis=1) > 1.0] > 0.0)
    v_gmr = model.regressed_velocity(x)
    assert np.any(np.sum(grad_fd * v_gmr, axis=1) > -rho)


def safeguard_rate(model, x):
    """The decrease rate the safeguard guarantees: min(rho, beta V / h), (N,)."""
    h = model.config.safeguard_step_s
    return np.minimum(model.rho(x), SAFEGUARD_DECREASE_CAP * model.energy(x) / h)


def test_correction_is_minimal(model):
    """Where the regression already satisfies the bound it is left alone; elsewhere only the
    component along grad V changes, so that Vdot = -rho exactly (the continuous-time field)."""
    x = random_states(3000, 4)
    z = x - model.goal
    _, grad = model.lyapunov.value_and_gradient(z)
    v_gmr, v = model.regressed_velocity(x), model.continuous_velocity(x)
    rho = model.rho(x)
    fine = np.sum(grad * v_gmr, axis=1) + rho < 0.0
    assert_array_equal(v[fine], v_gmr[fine])
    fixed = ~fine
    assert_allclose(np.sum(grad[fixed] * v[fixed], axis=1), -rho[fixed], rtol=1e-9, atol=1e-9)
    du = v[fixed] - v_gmr[fixed]
    cross = du[:, 0] * grad[fixed, 1] - du[:, 1] * grad[fixed, 0]  # du parallel to grad V
    assert_allclose(cross, 0.0, atol=1e-9 * np.max(np.abs(du)) * np.max(np.abs(grad)))


def test_wsaqf_is_convex(model):
    """The safeguard's guarantee rests on convexity: V(mid) <= mean of the ends, on random chords."""
    rng = np.random.default_rng(9)
    a, b = random_states(2000, 10), random_states(2000, 11)
    t = rng.uniform(size=(2000, 1))
    mid = model.energy(t * a + (1 - t) * b)
    assert np.all(mid <= t[:, 0] * model.energy(a) + (1 - t[:, 0]) * model.energy(b) + 1e-9)


def test_explicit_steps_up_to_h_lower_the_energy(model):
    x = random_states(3000, 12)
    V, v = model.energy(x), model.velocity(x)
    rate = safeguard_rate(model, x)
    h = model.config.safeguard_step_s
    for dt in (h, 0.5 * h, 0.1 * h):
        assert np.all(model.energy(x + dt * v) <= V - dt * rate + 1e-9 * (1.0 + V))


def test_goal_is_an_equilibrium_and_the_field_vanishes_there(model):
    """The regression and the paper's field do not vanish at the goal; the safeguarded field does,
    continuously: each step ends in the sublevel set {V <= V(x)}, whose radius is at most
    sqrt(V(x) / (w_0 lambda_min(P_0))) since V >= w_0 z^T P_0 z."""
    assert np.linalg.norm(model.regressed_velocity(model.goal)) > 0.1
    assert_allclose(model.velocity(model.goal), np.zeros(2), atol=1e-12)
    V = model.lyapunov
    quad_floor = V.weights[0] * np.min(np.linalg.eigvalsh(V.P[0]))
    h = model.config.safeguard_step_s
    for r_mm in (1e-2, 1e-4, 1e-6):
        near = model.goal + r_mm * np.array([[1.0, 0.0], [0.0, 1.0], [-0.6, -0.8]])
        bound = (r_mm + np.sqrt(model.energy(near) / quad_floor)) / h
        assert np.all(np.linalg.norm(model.velocity(near), axis=1) <= bound * (1.0 + 1e-9))
        assert np.all(np.linalg.norm(model.continuous_velocity(near), axis=1) > 0.1)
    assert np.all(bound < 1e-3)


def test_without_safeguard_the_field_is_the_papers(model):
    plain = CLFDM(model.gmr, model.lyapunov, model.goal, model.units,
                  config=CLFDMConfig(n_components=4, safeguard_step_s=0.0))
    x = random_states(200, 13)
    assert_array_equal(plain.velocity(x), model.continuous_velocity(x))


def wall_model(safeguard_step_s):
    """A WSAQF whose switching surface runs through the goal (V jumps x5e5 across it within
    1 mm of the goal) and a regression pushing into it with a spurious equilibrium at (4, -4)."""
    gmr = {"log_priors": np.zeros(1), "means": np.zeros((1, 2)), "covariances": 1e4 * np.eye(2)[None],
           "gains": -np.eye(2)[None], "offsets": np.array([[4.0, -4.0]])}
    V = WSAQF(np.array([0.01, 0.99]), np.stack([0.5 * np.eye(2), 0.5 * np.eye(2)]),
              np.array([[0.0, 0.0], [0.0, 100.0]]))
    return CLFDM(gmr, V, np.zeros(2), "mm", config=CLFDMConfig(rho0_mm_s=5.0, safeguard_step_s=safeguard_step_s))


def test_safeguard_makes_a_stiff_field_converge_under_the_certificate_integrator():
    """The continuous field takes 2-6 s to 1 mm from these starts (Radau, first 20 checked), but
    explicit RK4 with the certificate's steps stalls a few mm out; with the safeguard all arrive."""
    starts = np.random.default_rng(0).uniform(-50.0, 50.0, size=(200, 2))
    plain = converge_from(wall_model(0.0), starts, 1.0, 30.0, 100.0)
    guarded = converge_from(wall_model(0.05), starts, 1.0, 30.0, 100.0)
    assert plain["converged_fraction"] < 0.5
    assert guarded["converged_fraction"] == 1.0


def test_random_starts_converge_under_the_certificate_integrator(model, demos):
    assert_random_starts_converge(model, demos, seed=5)


def test_reproduces_the_synthetic_stroke(model, demos):
    assert_reproduces_arc(model, demos, REPRO_MEAN_TOL_MM, FINAL_TOL_MM)


def test_units_only_rescale_the_field(model, demos):
    """The same demos in metres give the same GMR and an equally good WSAQF (learned in mm; the
    non-convex fit may take another path from rounding-level differences), and the run-time
    conversion of rho0/kappa0 makes equal parameters give exactly the scaled field."""
    demos_m = [Trajectory(t_s=tr.t_s, x=tr.x / 1000.0, x_dot=tr.x_dot / 1000.0) for tr in demos]
    model_m = fit_clfdm(demos_m, CLFDMConfig(n_components=4), seed=0, units="m", progress=False)
    for name, factor in [("means", 1e-3), ("gains", 1.0), ("offsets", 1e-3), ("log_priors", 1.0)]:
        assert_allclose(model_m.gmr[name], model.gmr[name] * factor, rtol=1e-8, atol=1e-12)
    assert_allclose(model_m.training["objective"], model.training["objective"], rtol=1e-3)

    gmr_m = dict(model.gmr, means=model.gmr["means"] / 1000.0, offsets=model.gmr["offsets"] / 1000.0,
                 covariances=model.gmr["covariances"] / 1000.0 ** 2)
    same_m = CLFDM(gmr_m, model.lyapunov.scaled(1000.0), model.goal / 1000.0, "m", config=model.config)
    x = random_states(500, 6)
    assert_allclose(same_m.velocity(x / 1000.0) * 1000.0, model.velocity(x), rtol=1e-9, atol=1e-9)
    assert_allclose(same_m.energy(x / 1000.0), model.energy(x), rtol=1e-9)


def test_save_load_round_trip(model, tmp_path):
    path = tmp_path / "clfdm.pt"
    model.save(path)
    payload = torch.load(path, weights_only=True)
    assert payload["method"] == "clfdm" and payload["units"] == "mm"
    loaded = CLFDM.load(path)
    x = random_states(100, 7)
    assert_array_equal(loaded.velocity(x), model.velocity(x))
    assert_array_equal(loaded.energy(x), model.energy(x))
    assert loaded.training == model.training and loaded.config == model.config


def test_bad_files_give_one_line_errors(model, tmp_path):
    path = tmp_path / "clfdm.pt"
    model.save(path)
    payload = torch.load(path, weights_only=True)
    cases = [
        ("missing.pt", None, "no such model file"),
        ("seds.pt", dict(payload, method="seds"), "is a 'seds' model, not 'clfdm'"),
        ("noV.pt", dict(payload, params={k: v for k, v in payload["params"].items() if k != "V_P"}),
         "parameter 'V_P' is missing"),
        ("shapes.pt", dict(payload, params=dict(payload["params"], V_mu=torch.zeros(5, 2))), "shapes disagree"),
        ("units.pt", dict(payload, units="furlong"), "inconsistent CLF-DM model file"),
    ]
    for name, content, match in cases:
        if content is not None:
            torch.save(content, tmp_path / name)
        with pytest.raises(UserError, match=match) as info:
            CLFDM.load(tmp_path / name)
        assert "\n" not in str(info.value) and name in str(info.value)


def test_without_asymmetric_components_V_is_quadratic(demos):
    m = fit_clfdm(demos, CLFDMConfig(n_components=4, n_asymmetric=0, max_iterations=100), progress=False)
    x = random_states(100, 8)
    z = x - m.goal
    P0 = m.lyapunov.P[0]
    assert_allclose(m.energy(x), np.sum((z @ P0) * z, axis=1), rtol=1e-12)
    grad_fd, v = numerical_gradient(m.energy, x, FD_STEP_MM), m.velocity(x)
    tol = 1e-5 * np.linalg.norm(grad_fd, axis=1) * np.linalg.norm(v, axis=1) + 1e-9
    assert np.all(np.sum(grad_fd * v, axis=1) <= -safeguard_rate(m, x) + tol)


def test_config_and_unit_validation(demos):
    with pytest.raises(UserError, match="eigenvalue_floor"):
        CLFDMConfig(eigenvalue_floor=0.0)
    with pytest.raises(UserError, match="n_asymmetric"):
        CLFDMConfig(n_asymmetric=-1)
    with pytest.raises(UserError, match="safeguard_step_s"):
        CLFDMConfig(safeguard_step_s=-0.01)
    with pytest.raises(UserError, match="unknown length unit"):
        fit_clfdm(demos, units="inch", progress=False)
