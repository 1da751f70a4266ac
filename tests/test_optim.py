"""FlatAdamW against torch.optim.AdamW with clip_grad_norm_ (two implementations of one update)."""

import math

import numpy as np
import pytest
import torch
from numpy.testing import assert_array_almost_equal

from robot_app.ds.optim import FlatAdamW, flat_gradient

MAX_NORM = 1.0


def _params(seed):
    gen = torch.Generator().manual_seed(seed)
    return [torch.nn.Parameter(torch.randn(shape, generator=gen, dtype=torch.float64))
            for shape in [(5, 3), (3,), (2, 5)]]


def _loss(params, target_scale):
    # a smooth non-quadratic loss whose gradient norm starts above MAX_NORM (so clipping acts)
    return sum(target_scale * torch.sum(torch.cos(p) * p ** 2) for p in params)


@pytest.mark.parametrize("weight_decay", [0.0, 0.05])
def test_flat_adamw_matches_torch_adamw_with_clipping(weight_decay):
    ours, theirs = _params(3), _params(3)
    flat = FlatAdamW(ours, lr=1e-2, weight_decay=weight_decay)
    reference = torch.optim.AdamW(theirs, lr=1e-2, weight_decay=weight_decay)
    clipped = 0
    for step in range(40):
        lr = 1e-2 * (1 - step / 80)  # a schedule, as training sets it
        flat.lr = lr
        for group in reference.param_groups:
            group["lr"] = lr
        for p in ours:
            p.grad = None
        _loss(ours, 3.0).backward()
        assert flat.step(flat_gradient(ours), MAX_NORM)
        reference.zero_grad()
        _loss(theirs, 3.0).backward()
        clipped += float(torch.nn.utils.clip_grad_norm_(theirs, MAX_NORM)) > MAX_NORM
        reference.step()
    assert clipped > 10
    for a, b in zip(ours, theirs):
        assert_array_almost_equal(a.detach().numpy(), b.detach().numpy(), decimal=12)


def test_params_become_views_of_one_vector_with_their_values():
    params = _params(0)
    before = [p.detach().clone() for p in params]
    opt = FlatAdamW(params, lr=1e-3)
    assert opt.flat.numel() == sum(p.numel() for p in params)
    for p, b in zip(params, before):
        assert_array_almost_equal(p.detach().numpy(), b.numpy())
    with torch.no_grad():
        params[1].copy_(torch.zeros(3, dtype=torch.float64))  # load_state_dict writes like this
    assert_array_almost_equal(opt.flat[15:18].numpy(), np.zeros(3))


def test_non_finite_gradient_is_refused_and_nothing_moves():
    params = _params(1)
    opt = FlatAdamW(params, lr=1e-2)
    before = opt.flat.clone()
    grad = torch.ones_like(opt.flat)
    grad[4] = math.nan
    assert not opt.step(grad, MAX_NORM)
    assert opt.steps == 0
    assert torch.equal(opt.flat, before)


def test_a_parameter_without_gradient_counts_as_zero():
    params = _params(2)
    FlatAdamW(params, lr=1e-2)
    torch.sum(params[0] ** 2).backward()
    grad = flat_gradient(params)
    assert_array_almost_equal(grad[:15].numpy(), 2 * params[0].detach().numpy().ravel())
    assert torch.all(grad[15:] == 0)
