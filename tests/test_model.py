"""Invariants of the Lyapunov DS architecture (paper eq. 11-15), on untrained random weights."""

import numpy as np
import pytest
import torch
from numpy.testing import assert_allclose, assert_array_almost_equal

from robot_app.ds.config import ModelConfig
from robot_app.ds.fastpath import NumpyField
from robot_app.ds.model import LyapunovDS, LyapunovNet
from robot_app.ds.nets import SIGMOID_OVER_ONE_PLUS_SOFTPLUS_MAX

CONFIGS = [
    ModelConfig(),
    ModelConfig(architecture="faithful", center_n=False, blocks=1, smooth_projection=0.0),
    ModelConfig(dynamics="linear"),
    ModelConfig(dim=3, width=16, m1_bias=False, smooth_projection=0.0),
    ModelConfig(n_sine_scale=0.0),
]
IDS = ["invertible", "faithful", "linear", "invertible-3d", "tanh-n"]


def make_net(cfg, seed=0):
    """A net with random, larger-than-init weights, so the checks are not near the identity map."""
    torch.manual_seed(seed)
    net = LyapunovNet(cfg).double()
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(2.0).add_(0.1 * torch.randn_like(p))
    return net


def random_states(d, n=200, seed=1, scale=1.5):
    return torch.tensor(np.random.default_rng(seed).uniform(-scale, scale, (n, d)))


def autograd_jacobian(net, x):
    return torch.func.vmap(torch.func.jacrev(lambda xi: net.transform(xi[None])[0][0]))(x)


@pytest.mark.parametrize("cfg", CONFIGS, ids=IDS)
def test_goal_maps_to_origin_and_energy_positive(cfg):
    net = make_net(cfg)
    y0, _ = net.transform(torch.zeros(1, cfg.dim, dtype=torch.float64))
    assert_allclose(y0.detach().numpy(), 0.0, atol=1e-15)
    v = net.energy(random_states(cfg.dim)).detach().numpy()
    assert np.all(v > 0)


@pytest.mark.parametrize("cfg", CONFIGS, ids=IDS)
def test_analytic_jacobian_matches_autograd_and_finite_differences(cfg):
    net = make_net(cfg)
    x = random_states(cfg.dim, n=30)
    _, jac = net.transform(x)
    assert_allclose(jac.detach().numpy(), autograd_jacobian(net, x).detach().numpy(), atol=1e-12)
    eps = 1e-6
    for k in range(cfg.dim):
        dx = torch.zeros_like(x)
        dx[:, k] = eps
        fd = (net.transform(x + dx)[0] - net.transform(x - dx)[0]) / (2 * eps)
        assert_allclose(jac[:, :, k].detach().numpy(), fd.detach().numpy(), atol=1e-7)


@pytest.mark.parametrize("cfg", CONFIGS[:2] + CONFIGS[3:], ids=IDS[:2] + IDS[3:])
def test_energy_decays_at_least_at_rate_beta(cfg):
    """V_dot = grad V . x_dot <= -beta y^T y, with grad V from autograd (independent of eq. 13)."""
    net = make_net(cfg)
    x = random_states(cfg.dim).requires_grad_(True)
    v = net.energy(x)
    grad = torch.autograd.grad(v.sum(), x)[0]
    x_dot = net(x)
    y, _ = net.transform(x)
    v_dot = torch.sum(grad * x_dot, dim=1).detach().numpy()
    bound = -cfg.beta * torch.sum(y * y, dim=1).detach().numpy()
    assert np.all(v_dot <= bound + 1e-9 * np.abs(bound))


def test_linear_ablation_gives_y_dot_minus_y():
    cfg = ModelConfig(dynamics="linear")
    net = make_net(cfg)
    x = random_states(2)
    y, jac = net.transform(x)
    y_dot = (jac @ net(x)[:, :, None])[:, :, 0]
    assert_allclose(y_dot.detach().numpy(), -y.detach().numpy(), atol=1e-10)


def test_no_nan_at_and_near_the_goal():
    for cfg in CONFIGS:
        net = make_net(cfg)
        x = torch.tensor([[0.0] * cfg.dim, [1e-14] * cfg.dim, [1e-8] + [0.0] * (cfg.dim - 1)], dtype=torch.float64)
        assert torch.all(torch.isfinite(net(x)))
    # With n(y) - n(0) the field vanishes at the goal (no spiralling limit cycle).
    net = make_net(ModelConfig())
    assert_allclose(net(torch.zeros(1, 2, dtype=torch.float64)).detach().numpy(), 0.0, atol=1e-15)


def test_singular_jacobian_gives_finite_velocity():
    """A faithful g whose residual cancels the identity along one axis at some points."""
    cfg = ModelConfig(architecture="faithful", width=2, depth=2, center_n=False, blocks=1)
    net = LyapunovNet(cfg).double()
    with torch.no_grad():
        first, act, last = net.m1[0].layers
        first.weight.copy_(torch.eye(2))
        act.slope.fill_(1.0)          # PReLU becomes the identity
        last.weight.copy_(torch.tensor([[-1.0, 0.0], [0.0, 0.0]]))  # y1 = (0, x2): singular
    x = torch.tensor([[0.5, 0.5], [0.3, -0.2]], dtype=torch.float64)
    _, jac = net.transform(x)
    assert_allclose(torch.linalg.det(jac).detach().numpy(), 0.0, atol=1e-12)
    assert torch.all(torch.isfinite(net(x)))
    field = NumpyField.from_net(net)
    fast = field.velocity(x.numpy())
    assert np.all(np.isfinite(fast))
    assert_allclose(fast, net(x).detach().numpy(), rtol=1e-9)
    assert_allclose([field.velocity_one(state) for state in x.numpy()], fast, rtol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_invertible_jacobian_has_positive_determinant_and_proven_bound(seed):
    cfg = ModelConfig(width=32)
    net = make_net(cfg, seed)
    x = random_states(2, n=2000, seed=seed, scale=20.0)
    _, jac = net.transform(x)
    sv = torch.linalg.svdvals(jac).detach().numpy()
    bound = net.jacobian_singular_value_bound()
    assert bound > 0
    assert np.all(torch.linalg.det(jac).detach().numpy() > 0)
    assert sv.min() >= bound * (1 - 1e-12)


def test_kappa_bounds_sigmoid_over_one_plus_softplus():
    z = np.linspace(-40, 40, 400001)
    ratio = 1 / (1 + np.exp(-z)) / (1 + np.logaddexp(0, z))
    assert ratio.max() <= SIGMOID_OVER_ONE_PLUS_SOFTPLUS_MAX
    assert ratio.max() > SIGMOID_OVER_ONE_PLUS_SOFTPLUS_MAX - 1e-4


@pytest.mark.parametrize("cfg", CONFIGS, ids=IDS)
def test_numpy_fast_path_matches_autograd_path(cfg):
    net = make_net(cfg)
    x = random_states(cfg.dim, n=64)
    y, _ = net.transform(x)
    reference = torch.linalg.solve(autograd_jacobian(net, x), net.y_dot(y)).detach().numpy()
    fast = NumpyField.from_net(net)
    assert_allclose(fast.velocity(x.numpy()), reference, rtol=1e-9, atol=1e-9)
    assert_allclose(fast.energy(x.numpy()), net.energy(x).detach().numpy(), rtol=1e-12)
    # One state at a time, as a controller calls it (the single-state path).
    one = np.array([fast.velocity_one(state) for state in x.numpy()])
    assert_allclose(one, reference, rtol=1e-9, atol=1e-9)
    y_one, jac_one = fast.transform_one(x.numpy()[0])
    y_ref, jac_ref = fast.transform(x.numpy()[:1])
    assert_allclose(y_one, y_ref[0], rtol=1e-12, atol=1e-12)
    assert_allclose(jac_one, jac_ref[0], rtol=1e-12, atol=1e-12)


def test_physical_units_wrapper_scales_and_shifts():
    net = make_net(ModelConfig())
    goal, scale = np.array([10.0, -5.0]), np.array([40.0, 40.0])
    model = LyapunovDS(net, goal, scale, "mm")
    x = np.array([[30.0, 15.0], [10.0, -5.0]])
    expected = NumpyField.from_net(net).velocity((x - goal) / scale) * scale
    assert_array_almost_equal(model.velocity(x), expected, decimal=12)
    assert_array_almost_equal(model.velocity(x[1:]), [[0.0, 0.0]], decimal=12)
    moved = model.with_goal([0.0, 0.0])
    assert_array_almost_equal(moved.velocity(x - goal), model.velocity(x), decimal=12)


def test_model_file_from_before_the_sine_layer_loads_as_the_tanh_network_it_was(tmp_path):
    from robot_app.ds.model import LATER_FIELDS

    net = make_net(ModelConfig(n_sine_scale=0.0))
    d = LyapunovDS(net, np.zeros(2), np.ones(2), "mm").to_dict()
    for name in LATER_FIELDS:  # as written before these fields existed
        del d["config"][name]
    old = LyapunovDS.from_dict(d)
    assert old.net.cfg.n_sine_scale == 0.0
    x = random_states(2, n=16).numpy()
    assert_array_almost_equal(old.velocity(x), NumpyField.from_net(net).velocity(x), decimal=12)
    d["config"]["no_such_setting"] = 1  # a file from a newer version still says so
    with pytest.raises(Exception, match="another robot_app version"):
        LyapunovDS.from_dict(d)


def test_sine_layer_is_the_default_first_activation_of_n():
    from robot_app.ds.nets import Sine

    torch.manual_seed(0)
    first = LyapunovNet(ModelConfig()).n.layers
    assert isinstance(first[1], Sine) and not isinstance(first[3], Sine)
    assert 1.0 < float(first[0].weight.detach().std()) < 2.0  # drawn N(0, 1.5^2), not torch's default init


@pytest.mark.parametrize("scale", [0.2, 5.0])  # below the bound (identity) and above it (scaled)
def test_bounded_weight_gradient_by_hand_matches_autograd(scale):
    from robot_app.ds.nets import BoundedByEstimate

    gen = torch.Generator().manual_seed(11)
    w = (scale * torch.randn((6, 4), generator=gen, dtype=torch.float64)).requires_grad_()
    u = torch.nn.functional.normalize(torch.randn(6, generator=gen, dtype=torch.float64), dim=0)
    v = torch.nn.functional.normalize(torch.randn(4, generator=gen, dtype=torch.float64), dim=0)
    u, v = torch.sign(u @ w.detach() @ v) * u, v  # an estimate with u^T W v > 0, as power iteration gives
    probe = torch.randn((6, 4), generator=gen, dtype=torch.float64)
    ours = BoundedByEstimate.apply(w, u, v, 0.9)
    reference = w * torch.clamp(0.9 / (u @ w @ v), max=1.0)
    assert_allclose(ours.detach().numpy(), reference.detach().numpy(), rtol=1e-14)
    (g_ours,) = torch.autograd.grad(torch.sum(torch.sin(ours) * probe), w)
    (g_ref,) = torch.autograd.grad(torch.sum(torch.sin(reference) * probe), w)
    assert_allclose(g_ours.numpy(), g_ref.numpy(), rtol=1e-12, atol=1e-14)
    assert bool(0.9 / (u @ w.detach() @ v) < 1.0) == (scale > 1)


@pytest.mark.parametrize("dtype, atol", [(torch.float64, 1e-15), (torch.float32, 3e-7)])
def test_sigmoid_tanh_matches_torch_tanh_and_its_gradient(dtype, atol):
    from robot_app.ds.nets import SigmoidTanh

    x = torch.cat([torch.linspace(-30.0, 30.0, 2001, dtype=dtype), torch.tensor([0.0, 1e-8, -1e-8], dtype=dtype)])
    x = x.requires_grad_()
    probe = torch.randn(x.shape, generator=torch.Generator().manual_seed(3), dtype=dtype)
    ours, reference = SigmoidTanh.apply(x), torch.tanh(x)
    assert_allclose(ours.detach().numpy(), reference.detach().numpy(), rtol=0, atol=atol)
    (g_ours,) = torch.autograd.grad(torch.sum(ours * probe), x)
    (g_ref,) = torch.autograd.grad(torch.sum(reference * probe), x)
    assert_allclose(g_ours.numpy(), g_ref.numpy(), rtol=0, atol=4 * atol)
