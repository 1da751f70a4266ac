"""Gaussian mixtures over positions and the mixture-of-linear-systems regression built on them.

SEDS and the GMR inside CLF-DM both predict a velocity as a responsibility-weighted sum of
affine maps of the position relative to the goal ``z = x - x*``::

    xdot(z) = sum_k h_k(z) (G_k z + c_k),   h_k(z) = pi_k N(z; mu_k, S_k) / sum_j pi_j N(z; mu_j, S_j)

(SEDS: ``G_k = A_k`` and ``c_k = 0``; GMR: ``G_k = S_xdx,k S_x,k^-1`` and
``c_k = mu_xd,k - G_k mu_x,k``). This module evaluates that regression in NumPy (the run-time
path), fits the initial joint GMM with scikit-learn, and stacks demonstrations into arrays.
"""

from dataclasses import dataclass

import numpy as np
from sklearn.mixture import GaussianMixture

from robot_app.ds.data import check_same_dim, common_goal
from robot_app.errors import UserError

EM_MAX_ITERATIONS = 1000  # scikit-learn's default of 100 stops short on smooth demonstration data


@dataclass(frozen=True)
class DemoArrays:
    """All demonstration samples, in the goal frame, physical units.

    Attributes
    ----------
    goal : ndarray, shape (d,)
        The common attractor x* (mean of the demos' last points).
    z : ndarray, shape (N, d)
        Positions relative to the goal, ``x - x*``.
    z_dot : ndarray, shape (N, d)
        Velocities (units/s).
    length_scale : float
        Largest absolute coordinate of ``z`` (units); used to normalise for optimisation.
    speed_scale : float
        Largest absolute coordinate of ``z_dot`` (units/s).
    """

    goal: np.ndarray
    z: np.ndarray
    z_dot: np.ndarray
    length_scale: float
    speed_scale: float

    @property
    def dim(self) -> int:
        return self.z.shape[1]


def stack_demos(trajectories) -> DemoArrays:
    """Concatenate a list of `Trajectory` into goal-frame arrays with normalisation scales."""
    trajectories = list(trajectories)
    check_same_dim(trajectories)
    goal = common_goal(trajectories)
    z = np.concatenate([tr.x for tr in trajectories]) - goal
    z_dot = np.concatenate([tr.x_dot for tr in trajectories])
    length_scale = float(np.max(np.abs(z)))
    speed_scale = float(np.max(np.abs(z_dot)))
    if length_scale <= 0.0 or speed_scale <= 0.0:
        raise UserError("demonstrations do not move (all positions at the goal or all velocities zero)")
    return DemoArrays(goal=goal, z=z, z_dot=z_dot, length_scale=length_scale, speed_scale=speed_scale)


def fit_joint_gmm(data: np.ndarray, n_components: int, seed: int, reg_covar: float):
    """Fit a full-covariance GMM to rows of ``data`` (N, D) with EM (scikit-learn, k-means init).

    Returns
    -------
    weights (K,), means (K, D), covariances (K, D, D)
    """
    if data.shape[0] < 2 * n_components:
        raise UserError(
            f"{data.shape[0]} demonstration samples are too few for {n_components} Gaussian components"
        )
    gmm = GaussianMixture(
        n_components=n_components, covariance_type="full", reg_covar=reg_covar, max_iter=EM_MAX_ITERATIONS,
        random_state=seed,
    )
    gmm.fit(data)
    return gmm.weights_.copy(), gmm.means_.copy(), gmm.covariances_.copy()


def regression_gains(cov: np.ndarray, d: int) -> np.ndarray:
    """GMR gains ``S_dx S_xx^-1`` (K, d, d) of joint covariances (K, 2d, 2d) over (x, xdot)."""
    cov_xx, cov_dx = cov[:, :d, :d], cov[:, d:, :d]
    return np.linalg.solve(cov_xx, cov_dx.transpose(0, 2, 1)).transpose(0, 2, 1)


def inverse_cholesky(cov: np.ndarray) -> np.ndarray:
    """Inverse of the lower Cholesky factor of each covariance, (K, d, d) -> (K, d, d).

    With ``R = L^-1`` and ``L L^T = S``, the Mahalanobis distance is ``|R (z - mu)|^2``.
    """
    chol = np.linalg.cholesky(cov)
    eye = np.broadcast_to(np.eye(cov.shape[-1]), cov.shape)
    return np.linalg.solve(chol, eye)


def log_responsibilities(z, log_priors, means, inv_chol):
    """Log of the normalised mixture weights h_k(z), (N, d) -> (K, N) (component-major).

    ``log_priors`` (K,), ``means`` (K, d), ``inv_chol`` (K, d, d) as from `inverse_cholesky`.
    The Gaussian normalisation constant common to all components is dropped; log-sum-exp keeps
    the weights finite however far ``z`` is from every component.
    """
    y = (z[None, :, :] - means[:, None, :]) @ inv_chol.transpose(0, 2, 1)  # (K, N, d)
    log_det_half = -np.sum(np.log(np.diagonal(inv_chol, axis1=1, axis2=2)), axis=1)  # (K,)
    log_w = (log_priors - log_det_half)[:, None] - 0.5 * np.sum(y * y, axis=2)
    top = log_w.max(axis=0)
    return log_w - (top + np.log(np.sum(np.exp(log_w - top), axis=0)))


def mixture_linear_velocity(z, log_priors, means, inv_chol, gains, offsets):
    """``sum_k h_k(z) (G_k z + c_k)`` for positions ``z`` (N, d) -> velocities (N, d).

    ``gains`` (K, d, d) and ``offsets`` (K, d); the other arguments as in `log_responsibilities`.
    """
    h = np.exp(log_responsibilities(z, log_priors, means, inv_chol))  # (K, N)
    v = z @ gains.transpose(0, 2, 1) + offsets[:, None, :]  # (K, N, d)
    return np.sum(h[:, :, None] * v, axis=0)


def as_batch(x, dim: int):
    """Accept (d,) or (N, d); return a float (N, d) array and whether the input was one state."""
    x = np.asarray(x, dtype=float)
    single = x.ndim == 1
    batch = x[None, :] if single else x
    if batch.ndim != 2 or batch.shape[1] != dim:
        raise UserError(f"state has shape {x.shape}, expected ({dim},) or (N, {dim})")
    return batch, single
