"""WSAQF: the weighted sum of asymmetric quadratic functions of CLF-DM (Khansari-Zadeh & Billard 2014).

In the goal frame ``z = x - x*``::

    V(z) = w_0 z^T P_0 z + sum_{l=1..L} w_l beta_l(z) (z^T P_l (z - mu_l))^2,
    beta_l(z) = 1 if z^T P_l (z - mu_l) >= 0 else 0,

with the symmetric part of every ``P_l`` positive definite, so ``V(0) = 0`` and ``V > 0``
elsewhere. The weights ``w_l`` (``Priors`` in the authors' code) are positive and sum to one.

Learning (the paper's step 1, objective and constraints as in the authors' ``learnEnergy.m``):
minimise over the demo samples ``sum_i J_i`` with ``c_i = grad V . xdot / (|grad V| |xdot|)``,
``J_i = c_i^2`` where ``grad V . xdot > 0`` (a violation) and ``-w c_i^2`` otherwise, subject to
eigenvalues of ``sym(P_l)`` >= ``eigenvalue_floor`` and their sum = 1. The constraints hold by
construction: ``sym(P_l) = floor I + (1 - d floor) M_l M_l^T / tr(M_l M_l^T)`` plus a free skew
part for ``l >= 1`` (the skew part of ``P_0`` does not change V). The authors' code works on LASA
in millimetres; the learner does the same (the quartic and quadratic terms scale differently,
so the length unit matters) and the caller converts units.
"""

from dataclasses import dataclass

import numpy as np
import torch

from robot_app.baselines.optim import minimize_lbfgs


@dataclass(frozen=True)
class WSAQF:
    """A WSAQF in the goal frame; positions in the model's length unit.

    Attributes
    ----------
    weights : ndarray (L+1,)
        Positive component weights summing to one.
    P : ndarray (L+1, d, d)
        Component matrices; ``P[0]`` is symmetric.
    mu : ndarray (L+1, d)
        Component centres; ``mu[0] = 0``.
    """

    weights: np.ndarray
    P: np.ndarray
    mu: np.ndarray

    def value_and_gradient(self, z):
        """V (N,) and dV/dz (N, d) at goal-frame positions z (N, d)."""
        return wsaqf_value_and_gradient(z, self.weights, self.P, self.mu)

    def scaled(self, length_factor):
        """The same function with positions measured in a unit ``length_factor`` times larger.

        If ``z_new = z_old / length_factor``, then ``V_new(z_new) = V_old(z_old)``.
        """
        f = float(length_factor)
        return WSAQF(self.weights, self.P * f ** 2, self.mu / f)


def wsaqf_value_and_gradient(z, weights, P, mu):
    """NumPy evaluation of V and grad V; see the module docstring. z (N, d) -> (N,), (N, d)."""
    P0 = P[0]
    V = weights[0] * np.sum((z @ P0) * z, axis=1)
    grad = weights[0] * z @ (P0 + P0.T).T
    for l in range(1, P.shape[0]):
        Pl = P[l]
        diff = z - mu[l]
        s = np.maximum(np.sum((z @ Pl) * diff, axis=1), 0.0)  # beta_l * z^T P_l (z - mu_l)
        V = V + weights[l] * s * s
        grad = grad + (2.0 * weights[l] * s)[:, None] * (diff @ Pl.T + z @ Pl)
    return V, grad


def _torch_gradient(z, weights, P, mu):
    grad = weights[0] * z @ (P[0] + P[0].T).T
    for l in range(1, P.shape[0]):
        diff = z - mu[l]
        s = torch.clamp(((z @ P[l]) * diff).sum(1), min=0.0)
        grad = grad + (2.0 * weights[l] * s)[:, None] * (diff @ P[l].T + z @ P[l])
    return grad


def _torch_matrices(theta, floor):
    M = theta["M"]
    d = M.shape[-1]
    MM = M @ M.transpose(1, 2)
    trace = torch.diagonal(MM, dim1=1, dim2=2).sum(1)
    sym = floor * torch.eye(d, dtype=M.dtype) + (1.0 - d * floor) * MM / trace[:, None, None]
    lower = torch.tril(theta["C"], -1)
    skew = lower - lower.transpose(1, 2)
    skew = torch.cat([torch.zeros_like(skew[:1]), skew[1:]])
    return sym + skew


def _unpack(theta, floor, length_scale, optimize_priors):
    L1 = theta["M"].shape[0]
    if optimize_priors:
        weights = torch.softmax(theta["logits"], 0)
    else:
        weights = torch.full((L1,), 1.0 / L1, dtype=torch.float64)
    P = _torch_matrices(theta, floor)
    mu = torch.cat([torch.zeros((1, theta["M"].shape[-1]), dtype=torch.float64), theta["m"] * length_scale])
    return weights, P, mu


def direction_objective(grad, z_dot, w):
    """The authors' objective: sum of cos^2 on violations minus w cos^2 on agreements (torch)."""
    dot = (grad * z_dot).sum(1)
    denom = torch.linalg.norm(grad, dim=1) * torch.linalg.norm(z_dot, dim=1)
    safe = torch.where(denom > 0, denom, torch.ones_like(denom))
    c = torch.where(denom > 0, dot / safe, torch.zeros_like(dot))
    return torch.where(dot > 0, c * c, -w * c * c).sum()


def learn_wsaqf(z, z_dot, *, n_asymmetric, w, eigenvalue_floor, optimize_priors, max_iterations, tolerance,
                seed, progress):
    """Fit a WSAQF to goal-frame samples z, z_dot (N, d) (step 1 of CLF-DM).

    ``mu_l`` start at seeded Gaussian draws with the data's per-axis spread (the random
    initial guess of the authors' demo; identical starts would stay identical under the
    symmetric objective), ``P_l`` at ``I / d``, weights uniform.

    Returns
    -------
    WSAQF, dict (optimiser info plus ``violation_fraction``: share of samples with Vdot > 0)
    """
    d = z.shape[1]
    length_scale = float(np.max(np.abs(z)))
    rng = np.random.default_rng(seed)
    L1 = n_asymmetric + 1
    theta0 = {
        "M": np.tile(np.eye(d), (L1, 1, 1)),
        "C": np.zeros((L1, d, d)),
        "m": rng.standard_normal((n_asymmetric, d)) * np.std(z, axis=0) / length_scale,
    }
    if optimize_priors:
        theta0["logits"] = np.zeros(L1)
    z_t, z_dot_t = torch.from_numpy(z), torch.from_numpy(z_dot)

    def objective(theta):
        weights, P, mu = _unpack(theta, eigenvalue_floor, length_scale, optimize_priors)
        return direction_objective(_torch_gradient(z_t, weights, P, mu), z_dot_t, w)

    theta, info = minimize_lbfgs(objective, theta0, max_iterations=max_iterations, tolerance=tolerance,
                                 progress=progress, desc="CLF-DM Lyapunov")
    with torch.no_grad():
        weights, P, mu = _unpack({k: torch.from_numpy(v) for k, v in theta.items()}, eigenvalue_floor,
                                 length_scale, optimize_priors)
    V = WSAQF(weights.numpy(), P.numpy(), mu.numpy())
    _, grad = V.value_and_gradient(z)
    info["violation_fraction"] = float(np.mean(np.sum(grad * z_dot, axis=1) > 0))
    return V, info
