"""SEDS: Stable Estimator of Dynamical Systems (Khansari-Zadeh & Billard, T-RO 2011).

A Gaussian mixture over (x, xdot) whose regression is, in the goal frame ``z = x - x*``,

    xdot = sum_k h_k(z) A_k z,      A_k + A_k^T negative definite,  b_k = -A_k x*,

so ``V(x) = 0.5 |x - x*|^2`` decreases along every trajectory (``Vdot = sum_k h_k z^T A_k z < 0``)
and the goal is globally asymptotically stable. The joint Gaussian k has mean
``[mu_k; A_k mu_k]`` and covariance ``[[S_k, S_k A_k^T], [A_k S_k, S_xd,k]]``.

Constraints hold by construction: ``A_k = -(B_k B_k^T + eps I) + W_k`` with ``W_k`` skew, so the
symmetric part is ``-(B_k B_k^T + eps I)``; covariances are Cholesky products. The parameters
start from a scikit-learn GMM fit (projected onto the constraint set) and are optimised with
L-BFGS on the MSE of the velocities (the SEDS solver's default objective) or the negative
log-likelihood of the joint model (the paper's other objective). Optimisation runs on data
scaled to unit size (positions by their largest coordinate, velocities likewise); scalar
scalings keep the stability constraint and the model class unchanged.
"""

import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from robot_app.baselines.gmm import (
    as_batch,
    fit_joint_gmm,
    inverse_cholesky,
    mixture_linear_velocity,
    regression_gains,
    stack_demos,
)
from robot_app.baselines.modelfile import read_model_file, write_model_file
from robot_app.baselines.optim import minimize_lbfgs, on_one_thread
from robot_app.ds.metrics import rms_norm
from robot_app.errors import UserError

OBJECTIVES = ("mse", "likelihood")


@dataclass
class SEDSConfig:
    """SEDS hyper-parameters. Defaults follow demo_SEDS.m of the authors' SEDS package (v1.95)."""

    # Number of Gaussian components K (demo_SEDS.m: K = 6).
    n_components: int = 6
    # "mse" (mean squared velocity error, SEDS_Solver's default) or "likelihood".
    objective: str = "mse"
    # L-BFGS iterations at most (demo_SEDS.m: options.max_iter = 500).
    max_iterations: int = 500
    # Stop when an iteration lowers the objective by less than this, relatively (options.tol_stopping).
    tolerance: float = 1e-10
    # Strictness of the stability constraint, 1/s: every A_k + A_k^T <= -2 * margin * I, so that
    # |x - x*| decays at least like exp(-margin t) (the paper asks only for negative definiteness).
    # The optimiser drives eigenvalues to the bound: with 1e-3/s (a 1000 s time constant) 8 LASA
    # shapes had starts still creeping towards the goal after 30 s although stable; 0.05/s (20 s)
    # reached it from all of them at -1.1..+0.9 mm/s Vrmse (results/baselines/check_lasa.md). Still
    # no finite-time proof: from 250 mm, reaching 1 mm is guaranteed by ln(250) / margin = 110 s.
    stability_margin_per_s: float = 0.05
    # Added to each position covariance, in normalised units (options.tol_mat_bias).
    covariance_floor: float = 1e-6
    # Covariance regularisation of the initial scikit-learn GMM fit, normalised units.
    gmm_reg_covar: float = 1e-6

    def __post_init__(self):
        if not (isinstance(self.n_components, int) and self.n_components >= 1):
            raise UserError(f"SEDS n_components must be a positive integer, got {self.n_components!r}")
        if self.objective not in OBJECTIVES:
            raise UserError(f"SEDS objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 1):
            raise UserError(f"SEDS max_iterations must be a positive integer, got {self.max_iterations!r}")
        for name in ("tolerance", "stability_margin_per_s", "covariance_floor", "gmm_reg_covar"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise UserError(f"SEDS {name} must be a positive number, got {value!r}")


# ----------------------------------------------------------------------------------------------
# Parametrisation (torch, normalised units)


def _tril(m, k=0):
    return torch.tril(m, diagonal=k)


def stable_matrices(B, C, eps):
    """``A = -(B B^T + eps I) + (tril(C,-1) - tril(C,-1)^T)``, (K, d, d) each: A + A^T < 0."""
    d = B.shape[-1]
    lower = _tril(C, -1)
    return -(B @ B.transpose(1, 2) + eps * torch.eye(d, dtype=B.dtype)) + lower - lower.transpose(1, 2)


def _matvec(M, v):
    """``M_k v_nk`` for M (K, d, d) and v (N, K, d) or (N, 1, d) -> (N, K, d)."""
    return torch.einsum("kij,nkj->nki", M, v.expand(-1, M.shape[0], -1))


def _covariances(L_raw, floor):
    L = _tril(L_raw)
    d = L.shape[-1]
    return L @ L.transpose(1, 2) + floor * torch.eye(d, dtype=L.dtype)


def _log_gauss(z, means, cov):
    """log N(z_n; mean_{nk or k}, cov_k) for z (N, d) or residuals; returns (N, K)."""
    chol = torch.linalg.cholesky(cov)
    eye = torch.eye(cov.shape[-1], dtype=cov.dtype).expand_as(cov)
    inv_chol = torch.linalg.solve_triangular(chol, eye, upper=False)
    diff = z[:, None, :] - means if means.ndim == 3 else z[:, None, :] - means[None]
    y = _matvec(inv_chol, diff)
    log_det_half = torch.log(torch.diagonal(chol, dim1=1, dim2=2)).sum(1)
    d = cov.shape[-1]
    return -0.5 * (y * y).sum(2) - log_det_half[None] - 0.5 * d * np.log(2 * np.pi)


def _unpack(theta, config, eps):
    log_priors = torch.log_softmax(theta["logits"], 0)
    cov_x = _covariances(theta["L_x"], config.covariance_floor)
    A = stable_matrices(theta["B"], theta["C"], eps)
    return log_priors, theta["means"], cov_x, A


def seds_velocity_torch(z, log_priors, means, cov_x, A):
    """Torch twin of the run-time regression: ``sum_k h_k(z) A_k z``, (N, d) -> (N, d)."""
    log_w = log_priors[None] + _log_gauss(z, means, cov_x)
    h = torch.softmax(log_w, 1)
    return (h[:, :, None] * _matvec(A, z[:, None, :])).sum(1)


def _mse_objective(theta, z, z_dot, config, eps):
    log_priors, means, cov_x, A = _unpack(theta, config, eps)
    err = seds_velocity_torch(z, log_priors, means, cov_x, A) - z_dot
    return 0.5 * (err * err).sum(1).mean()


def _nll_objective(theta, z, z_dot, config, eps):
    """-mean log p(z, zdot); p factorises per component as N(z; mu, S) N(zdot; A z, S_cond)."""
    log_priors, means, cov_x, A = _unpack(theta, config, eps)
    cov_cond = _covariances(theta["L_cond"], config.covariance_floor)
    predicted = _matvec(A, z[:, None, :])  # (N, K, d)
    log_joint = log_priors[None] + _log_gauss(z, means, cov_x) + _log_gauss(z_dot, predicted, cov_cond)
    return -torch.logsumexp(log_joint, 1).mean()


def initial_parameters(z_n, z_dot_n, config, seed, eps):
    """Parameters from a joint GMM fit, projected so that ``A_k + A_k^T <= -2 eps I``."""
    d = z_n.shape[1]
    weights, mu, cov = fit_joint_gmm(np.hstack([z_n, z_dot_n]), config.n_components, seed, config.gmm_reg_covar)
    cov_xx, cov_dx, cov_dd = cov[:, :d, :d], cov[:, d:, :d], cov[:, d:, d:]
    A_gmm = regression_gains(cov, d)  # S_dx S_xx^-1
    sym = 0.5 * (A_gmm + A_gmm.transpose(0, 2, 1))
    lam, vec = np.linalg.eigh(sym)
    lam = np.minimum(lam, -2.0 * eps)
    B = vec * np.sqrt(-lam - eps)[:, None, :]
    skew = 0.5 * (A_gmm - A_gmm.transpose(0, 2, 1))
    theta = {
        "logits": np.log(weights),
        "means": mu[:, :d],
        "L_x": np.linalg.cholesky(cov_xx),
        "B": B,
        "C": np.tril(skew, -1),
    }
    if config.objective == "likelihood":
        cond = cov_dd - cov_dx @ A_gmm.transpose(0, 2, 1)  # S_dd - S_dx S_xx^-1 S_xd
        theta["L_cond"] = np.linalg.cholesky(0.5 * (cond + cond.transpose(0, 2, 1)))
    return theta


# ----------------------------------------------------------------------------------------------
# The model


class SEDS:
    """A fitted SEDS model in physical units (see the module docstring).

    Parameters
    ----------
    log_priors : ndarray (K,)
    means : ndarray (K, d)
        Component centres relative to the goal.
    covariances : ndarray (K, d, d)
        Position covariances.
    A : ndarray (K, d, d)
        System matrices, 1/s, with negative definite symmetric parts.
    goal : ndarray (d,)
    units : str
        Length unit of positions (velocities are units/s).
    """

    method = "seds"
    _PARAM_NDIM = {"log_priors": 1, "means": 2, "covariances": 3, "A": 3}

    def __init__(self, log_priors, means, covariances, A, goal, units, config=None, training=None,
                 certificate=None, provenance=None):
        self.log_priors = np.asarray(log_priors, dtype=float)
        self.means = np.asarray(means, dtype=float)
        self.covariances = np.asarray(covariances, dtype=float)
        self.A = np.asarray(A, dtype=float)
        self.goal = np.asarray(goal, dtype=float)
        self.units = units
        self.config = config if config is not None else SEDSConfig()
        self.training = training or {}
        self.certificate = certificate
        self.provenance = provenance or {}
        self._inv_chol = inverse_cholesky(self.covariances)
        self._offsets = np.zeros_like(self.means)

    @property
    def dim(self) -> int:
        return self.goal.shape[0]

    def velocity(self, x):
        """Velocity (units/s) at positions ``x`` (N, d) -> (N, d), or (d,) -> (d,)."""
        batch, single = as_batch(x, self.dim)
        v = mixture_linear_velocity(batch - self.goal, self.log_priors, self.means, self._inv_chol,
                                    self.A, self._offsets)
        return v[0] if single else v

    def energy(self, x):
        """SEDS's Lyapunov function ``0.5 |x - x*|^2`` (units^2): (N, d) -> (N,), (d,) -> ()."""
        batch, single = as_batch(x, self.dim)
        e = 0.5 * np.sum((batch - self.goal) ** 2, axis=1)
        return e[0] if single else e

    def symmetric_eigenvalues(self):
        """Eigenvalues of ``A_k + A_k^T`` (1/s), (K, d): all negative for a stable model."""
        return np.linalg.eigvalsh(self.A + self.A.transpose(0, 2, 1))

    def save(self, path):
        write_model_file(
            path, method=self.method, config=asdict(self.config),
            params={"log_priors": self.log_priors, "means": self.means, "covariances": self.covariances,
                    "A": self.A},
            goal=self.goal, units=self.units, training=self.training, certificate=self.certificate,
            provenance=self.provenance,
        )

    @classmethod
    def load(cls, path, payload=None):
        """Open a model file; `payload`: its contents if already read (`load_model_dict`)."""
        payload = read_model_file(path, method=cls.method, param_shapes=cls._PARAM_NDIM, payload=payload)
        p = payload["params"]
        try:
            config = SEDSConfig(**payload["config"])
            model = cls(p["log_priors"], p["means"], p["covariances"], p["A"], payload["goal"], payload["units"],
                        config=config, training=payload["training"], certificate=payload.get("certificate"),
                        provenance=payload["provenance"])
        except (TypeError, ValueError, UserError, np.linalg.LinAlgError) as e:
            raise UserError(f"{path}: inconsistent SEDS model file ({type(e).__name__})") from None
        _check_shapes(path, model)
        return model


def _check_shapes(path, model):
    K, d = model.means.shape
    ok = (model.log_priors.shape == (K,) and model.covariances.shape == (K, d, d)
          and model.A.shape == (K, d, d) and model.goal.shape == (d,))
    if not ok:
        raise UserError(f"{path}: SEDS parameter shapes disagree")


@on_one_thread
def fit_seds(trajectories, config: SEDSConfig | None = None, seed: int = 0, units: str = "mm",
             progress: bool = True) -> SEDS:
    """Fit SEDS to demonstrations.

    Parameters
    ----------
    trajectories : list of Trajectory
        Demonstrations in physical units; their mean end point becomes the goal.
    config : SEDSConfig, optional
    seed : int
        Seeds the initial GMM (k-means) fit; the rest is deterministic.
    units : str
        Length unit of the data, stored with the model.
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    SEDS
    """
    config = config or SEDSConfig()
    trajectories = list(trajectories)
    start = time.perf_counter()
    data = stack_demos(trajectories)
    time_scale_s = data.length_scale / data.speed_scale
    z_n, z_dot_n = data.z / data.length_scale, data.z_dot / data.speed_scale
    eps = config.stability_margin_per_s * time_scale_s
    theta0 = initial_parameters(z_n, z_dot_n, config, seed, eps)

    z_t, z_dot_t = torch.from_numpy(z_n), torch.from_numpy(z_dot_n)
    loss = _mse_objective if config.objective == "mse" else _nll_objective
    theta, info = minimize_lbfgs(lambda th: loss(th, z_t, z_dot_t, config, eps), theta0,
                                 max_iterations=config.max_iterations, tolerance=config.tolerance,
                                 progress=progress, desc=f"SEDS ({config.objective})")
    with torch.no_grad():
        log_priors, means, cov_x, A = _unpack({k: torch.from_numpy(v) for k, v in theta.items()}, config, eps)
    model = SEDS(log_priors.numpy(), means.numpy() * data.length_scale, cov_x.numpy() * data.length_scale ** 2,
                 A.numpy() / time_scale_s, data.goal, units, config=config)
    v_err = model.velocity(data.z + data.goal) - data.z_dot
    model.training = {
        "seconds": time.perf_counter() - start,
        "iterations": info["iterations"],
        "function_evaluations": info["function_evaluations"],
        "objective_name": config.objective,
        "objective": info["objective"],
        "objective_initial": info["objective_initial"],
        "optimizer_message": info["message"],
        "components": config.n_components,
        "samples": int(data.z.shape[0]),
        "rms_velocity_error": rms_norm(v_err),
        "max_symmetric_eigenvalue_per_s": float(model.symmetric_eigenvalues().max()),
    }
    model.provenance = {"seed": int(seed), "demos": len(trajectories), "samples": int(data.z.shape[0])}
    return model
