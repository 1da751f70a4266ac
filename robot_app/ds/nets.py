"""Small MLPs that carry their input Jacobian forward (forward-mode differentiation).

Every layer maps a pair ``(h, t)``: the value ``h`` (N, features) and its tangents ``t``
(N, d, features), ``t[n, k] = dh[n] / dx_k`` with respect to the d inputs of the whole model.
Value and Jacobian come out of one pass at about (1 + d) times the cost of the value alone,
far cheaper than autograd Jacobians, and the pass stays differentiable for training.

Lipschitz-bounded layers divide by their weight's spectral norm. Training estimates it by
power iteration with persistent vectors (`power_iteration`, one matrix-vector pair per
optimiser step, as ``torch.nn.utils.spectral_norm`` does) instead of an exact SVD per layer
per step; `exact_spectral_norms` switches back to the exact norm, which the saved model and its
certificate use.
"""

import math

import torch
from torch import nn
from torch.nn import functional as F

# sup_z sigmoid(z) / (1 + softplus(z)), attained near z = 0.764 (checked by tests/test_model.py).
# Bounds how strongly stage 2 of the invertible g can perturb its own Jacobian.
SIGMOID_OVER_ONE_PLUS_SOFTPLUS_MAX = 0.31785

_SOFTPLUS_THRESHOLD = 50.0  # above this softplus(z) == z to double precision
POWER_ITERATION_START = 30  # power-iteration steps when a layer's estimate starts (then one per call)


def with_identity(x: torch.Tensor):
    """(N, d) values -> the pair (x, identity tangents (N, d, d))."""
    n, d = x.shape
    return x, torch.eye(d, dtype=x.dtype).expand(n, d, d)


def softplus(z: torch.Tensor) -> torch.Tensor:
    return F.softplus(z, beta=1.0, threshold=_SOFTPLUS_THRESHOLD)


def spectral_norm(w: torch.Tensor) -> torch.Tensor:
    """Largest singular value of a matrix (exact, differentiable)."""
    return torch.linalg.matrix_norm(w, ord=2)


class BoundedByEstimate(torch.autograd.Function):
    """``W * min(1, c / (u^T W v))`` for fixed singular-vector estimates u, v, with its gradient by hand.

    Where the bound is active, ``dL/dW = f (G - (<G, W> / sigma) u v^T)`` with
    ``sigma = u^T W v``, ``f = c / sigma`` and G the gradient at the output; elsewhere G.
    Autograd would record five operations (two products, a division, a clamp, a product) and
    replay about ten, per bounded layer per step; `tests/test_model.py` checks the two agree.
    """

    @staticmethod
    def forward(ctx, w, u, v, c):
        sigma = torch.dot(u, w @ v)
        factor = c / sigma
        ctx.active = bool(factor < 1.0)
        if not ctx.active:
            return w.clone()
        ctx.save_for_backward(w, u, v, sigma)
        ctx.c = c
        return w * factor

    @staticmethod
    def backward(ctx, grad):
        if not ctx.active:
            return grad, None, None, None
        w, u, v, sigma = ctx.saved_tensors
        projected = torch.addr(grad, u, v, alpha=-float(torch.sum(grad * w) / sigma))
        return projected * (ctx.c / sigma), None, None, None


class Dense(nn.Module):
    """Linear layer on a value/tangent pair, optionally with a bound on its spectral norm.

    With ``lipschitz=c`` the applied weight is ``V * min(1, c / ||V||_2)``, so the layer is
    c-Lipschitz whatever the raw parameters ``V`` are.
    """

    def __init__(self, n_in: int, n_out: int, bias: bool, lipschitz: float | None = None):
        super().__init__()
        bound = 1.0 / math.sqrt(n_in)
        self.weight = nn.Parameter(torch.empty(n_out, n_in).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n_out).uniform_(-bound, bound)) if bias else None
        self.lipschitz = lipschitz
        # Left and right singular-vector estimates (power iteration); None: exact norm.
        self.register_buffer("u", None, persistent=False)
        self.register_buffer("v", None, persistent=False)

    def norm(self) -> torch.Tensor:
        """The spectral norm the layer divides by: exact, or ``u^T W v`` while estimating."""
        if self.u is None:
            return spectral_norm(self.weight)
        return self.u @ self.weight @ self.v

    def effective_weight(self) -> torch.Tensor:
        if self.lipschitz is None:
            return self.weight
        if self.u is not None:  # estimating: the same map with a three-operation backward pass
            return BoundedByEstimate.apply(self.weight, self.u, self.v, self.lipschitz)
        return self.weight * torch.clamp(self.lipschitz / self.norm(), max=1.0)

    def power_step(self) -> None:
        """Refine (or start, from a fixed vector) the singular-vector estimates of the weight."""
        with torch.no_grad():
            w = self.weight
            steps = 1
            if self.u is None:
                self.u = torch.ones(w.shape[0], dtype=w.dtype) / math.sqrt(w.shape[0])
                steps = POWER_ITERATION_START
            for _ in range(steps):
                self.v = F.normalize(w.T @ self.u, dim=0)
                self.u = F.normalize(w @ self.v, dim=0)

    def forward(self, pair):
        h, t = pair
        w_t = self.effective_weight().T
        a = h @ w_t if self.bias is None else torch.addmm(self.bias, h, w_t)
        return a, None if t is None else t @ w_t


class PReLU(nn.Module):
    """Channel-wise PReLU on a value/tangent pair; slopes clamped to [-1, 1] when bounded."""

    def __init__(self, width: int, bounded: bool):
        super().__init__()
        self.slope = nn.Parameter(torch.full((width,), 0.25))
        self.bounded = bounded

    def effective_slope(self) -> torch.Tensor:
        return self.slope.clamp(-1.0, 1.0) if self.bounded else self.slope

    def forward(self, pair):
        h, t = pair
        if t is None:  # values only (the energy phase): torch's fused kernel
            return F.prelu(h, self.effective_slope()), None
        factor = torch.where(h > 0, 1.0, self.effective_slope())
        return h * factor, t * factor[:, None, :]


class Softplus(nn.Module):
    """Softplus on a value/tangent pair (its derivative is the logistic sigmoid)."""

    def forward(self, pair):
        h, t = pair
        return softplus(h), None if t is None else torch.sigmoid(h)[:, None, :] * t


class SigmoidTanh(torch.autograd.Function):
    """``tanh(x) = 2 sigmoid(2x) - 1`` with the backward pass ``g (1 - tanh^2)`` from the output.

    The same function as ``torch.tanh`` (within 2e-7 in float32, 4e-16 in float64), faster in
    this CPU build of torch: forward and backward of a (2100, 64) tensor took 680 us against
    960 us for ``torch.tanh`` and its ``tanh_backward`` (measured; the dynamics phase runs two
    such layers per step). `tests/test_model.py` checks value and gradient against torch's.
    """

    @staticmethod
    def forward(ctx, x):
        v = torch.sigmoid(2.0 * x).mul_(2.0).sub_(1.0)
        ctx.save_for_backward(v)
        return v

    @staticmethod
    def backward(ctx, grad):
        (v,) = ctx.saved_tensors
        return torch.addcmul(grad, grad * v, v, value=-1.0)


class Tanh(nn.Module):
    """tanh on a value/tangent pair."""

    def forward(self, pair):
        h, t = pair
        v = SigmoidTanh.apply(h)
        return v, None if t is None else (1 - v * v)[:, None, :] * t


class Sine(nn.Module):
    """sin on a value/tangent pair (n's first activation with ``model.n_sine_scale > 0``)."""

    def forward(self, pair):
        h, t = pair
        return torch.sin(h), None if t is None else torch.cos(h)[:, None, :] * t


ACTIVATIONS = {"softplus": Softplus, "tanh": Tanh, "sin": Sine}


class MLP(nn.Module):
    """``depth`` dense layers with an activation between them (none after the last).

    Parameters
    ----------
    sizes : list of int
        Layer sizes from input to output, length depth + 1.
    activation : {"prelu", "softplus", "tanh", "sin"}
    hidden_bias : bool
        Bias in every layer but the last.
    last_bias : bool
        Bias in the last layer.
    lipschitz : float, optional
        Bound on the whole network's Lipschitz constant, split evenly over its layers
        (activations are 1-Lipschitz: softplus and tanh always, PReLU with clamped slopes).
    first_activation : str, optional
        The activation after the first layer instead of `activation` (n's sine layer).
    """

    def __init__(self, sizes, activation: str, hidden_bias: bool, last_bias: bool,
                 lipschitz: float | None = None, first_activation: str | None = None):
        super().__init__()
        n_layers = len(sizes) - 1
        per_layer = None if lipschitz is None else lipschitz ** (1.0 / n_layers)
        layers = []
        for i in range(n_layers):
            last = i == n_layers - 1
            layers.append(Dense(sizes[i], sizes[i + 1], last_bias if last else hidden_bias, per_layer))
            if not last:
                act = first_activation if i == 0 and first_activation else activation
                layers.append(PReLU(sizes[i + 1], bounded=lipschitz is not None)
                              if act == "prelu" else ACTIVATIONS[act]())
        self.layers = nn.Sequential(*layers)

    def forward(self, pair):
        """(value (N, in), tangents (N, d, in) or None) -> (value (N, out), tangents or None)."""
        return self.layers(pair)


def _bounded_layers(module: nn.Module):
    return [m for m in module.modules() if isinstance(m, Dense) and m.lipschitz is not None]


def power_iteration(module: nn.Module) -> None:
    """One power-iteration step on every Lipschitz-bounded layer (call once per optimiser step)."""
    for layer in _bounded_layers(module):
        layer.power_step()


def exact_spectral_norms(module: nn.Module) -> None:
    """Back to exact spectral norms in every bounded layer (for the saved model and its proof)."""
    for layer in _bounded_layers(module):
        layer.u = layer.v = None
