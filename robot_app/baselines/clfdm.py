"""CLF-DM: Control Lyapunov Function-based Dynamic Movements (Khansari-Zadeh & Billard, RAS 2014).

Three steps, as in the paper:

1. learn a WSAQF Lyapunov function V consistent with the demonstrations (`wsaqf.py`);
2. fit an unconstrained regression of xdot on x: GMR on a joint GMM (scikit-learn EM);
3. at run time correct the regressed velocity minimally so that V decreases fast enough::

       f(x) = f_gmr(x) + u(x),  u = -lambda grad V,  lambda = (Vdot + rho) / |grad V|^2  if Vdot + rho >= 0,
       rho(x) = rho0 (1 - exp(-kappa0 |x - x*|^2)) |grad V(x)|,

   the closed-form solution of ``min |u|^2`` s.t. ``grad V . (f_gmr + u) <= -rho``. After the
   correction ``Vdot <= -rho(x)`` everywhere away from the goal. This ``rho`` is the one in the
   authors' ``DS_stabilizer.m`` (squared norm, times ``|grad V|``, so that ``rho0`` is the least
   speed of descent across the level sets); ``rho0`` and ``kappa0`` are given for millimetres and
   converted to the data's unit.

Discrete-time safeguard (the optional ``dt`` argument of ``DS_stabilizer.m``)
--------------------------------------------------------------------------
The continuous-time bound does not survive explicit integration on LASA. The learned WSAQF's
switching surfaces ``z^T P_l (z - mu_l) = 0`` pass through the goal, and on their active side V
grows like ``w_l |P_l mu_l|^2 d^2`` with the depth d: measured on a 1 mm circle around the goal,
max V / min V is 64 on GShape, 4e5 on Angle, 9e13 on NShape. A step that crosses such a surface
by 0.1 mm raises V by orders of magnitude, and with it the sublevel set the trajectory may roam;
RK4 paths then slide away along the surface or settle on spurious fixed points of the step map.
And since ``grad V(x*) = 0`` the correction vanishes at the goal, where ``f_gmr(x*)`` is not zero
(4-9 mm/s on the LASA shapes checked), so the goal was not an equilibrium of the field.

So `velocity` enforces the decrease over a nominal explicit step ``h`` (``safeguard_step_s``)::

    V(x + h f(x)) <= c(x) = V(x) - min(h rho(x), beta V(x)),      beta = SAFEGUARD_DECREASE_CAP,

(the cap keeps the demand feasible where ``h rho > V``: next to a switching surface ``rho``, which
scales with ``|grad V|``, is large while V is small), changing the continuous-time field ``f_c``
little and cheaply: from ``y = z + h f_c`` a few relaxed projection steps
``y -= (V(y) - c_aim) / |grad V(y)|^2 grad V(y)`` (the gradient at the predicted point is the
normal of the surface being crossed, so motion along the surface survives), then, if still
``V(y) > c``, ``y *= c / V(y)``; ``f = (y - z) / h``. The last step always succeeds because V is
convex with ``V(0) = 0`` (``z^T P_l (z - mu_l)`` is a convex quadratic since ``sym(P_l)`` is
positive definite, and ``max(0, s)^2`` is convex and non-decreasing), so ``V(t y) <= t V(y)``.
Convexity also gives, for every explicit Euler step ``dt <= h``,
``V(x + dt f) <= V(x) - dt min(rho, beta V / h)`` and ``grad V . f <= -min(rho, beta V / h)``;
``f(x*) = 0``; and ``f -> f_c`` as ``h -> 0``. The default ``h = 0.05 s`` is the coarsest step the
project's integrators take with this model (the certificate's RK4 steps no coarser than
`max_integration_step_s`; reproductions step at the demos' sample time, 1.3-8.7 ms on LASA); a
caller stepping more coarsely must raise it. RK4
combines four such velocities from different points and is not covered by the Euler argument;
its behaviour is measured (the certificate). The authors' version instead removes the component
along ``grad V(x)`` (the gradient before the crossing) and shrinks the speed by ``V / V_next`` up
to ten times, without a guarantee; transcribed and run through the certificate (rho0 = 1) it
converged from 16-82% of the starts on six LASA shapes, never better than no safeguard.
"""

import time
from dataclasses import asdict, dataclass

import numpy as np

from robot_app.baselines.gmm import (
    as_batch,
    fit_joint_gmm,
    inverse_cholesky,
    mixture_linear_velocity,
    regression_gains,
    stack_demos,
)
from robot_app.baselines.modelfile import read_model_file, write_model_file
from robot_app.baselines.optim import on_one_thread
from robot_app.baselines.wsaqf import WSAQF, learn_wsaqf
from robot_app.ds.metrics import rms_norm
from robot_app.errors import UserError

MM_PER_UNIT = {"mm": 1.0, "cm": 10.0, "m": 1000.0}

SAFEGUARD_DECREASE_CAP = 0.1  # beta: the safeguard asks at most this fraction of V per step h
SAFEGUARD_AIM = 0.1           # projection steps aim this fraction of the asked decrease below c
SAFEGUARD_PROJECTIONS = 10    # relaxed projection steps before the radial fallback


def mm_per_unit(units: str) -> float:
    """Millimetres in one length unit (``"mm"``, ``"cm"`` or ``"m"``)."""
    if units not in MM_PER_UNIT:
        raise UserError(f"unknown length unit {units!r}; CLF-DM supports {sorted(MM_PER_UNIT)}")
    return MM_PER_UNIT[units]


@dataclass
class CLFDMConfig:
    """CLF-DM hyper-parameters. Defaults follow the authors' demo_CLFDM.m (CLFDM package 1.0)."""

    # Gaussian components of the GMR (no LASA value found in the package; same K as SEDS's demo).
    n_components: int = 6
    # Asymmetric quadratic components L of the WSAQF (demo_CLFDM.m: 2 for 'w', 1 for 'Sshape').
    n_asymmetric: int = 2
    # Weight of the reward for agreeing samples against the violation penalty (Vxf0.w = 1e-4).
    w: float = 1e-4
    # Lower bound on the eigenvalues of sym(P_l), whose sum is fixed to 1 (options.tol_mat_bias = 0.1).
    eigenvalue_floor: float = 0.1
    # Learn the WSAQF component weights (options.optimizePriors = true in demo_CLFDM.m).
    optimize_priors: bool = True
    # L-BFGS iterations at most for the WSAQF (options.max_iter = 500).
    max_iterations: int = 500
    # Stop when an iteration lowers the objective by less than this, relatively (options.tol_stopping).
    tolerance: float = 1e-10
    # Least descent speed across the level sets of V far from the goal, mm/s. The authors use 1;
    # that guarantees convergence but not in finite time, and on LASA the learned V's level sets
    # reach far beyond the data: from some starts of the certificate the field (also under an
    # implicit solver) crossed them at ~1 mm/s, out to 200 mm from the goal, for longer than the
    # certificate's horizon (10x the demo duration). Measured with the safeguard, all 30 shapes:
    # 1 -> 27 pass, 3 -> 29 (LShape 97.1%), 5 -> 30, mean Vrmse at the demo points 5.47, 5.55, 5.75.
    rho0_mm_s: float = 5.0
    # How fast that bound switches on with distance to the goal, 1/mm^2 (kappa0 = 0.1).
    kappa0_per_mm2: float = 0.1
    # Covariance regularisation of the GMR's GMM, in normalised (unit-size) data units.
    gmm_reg_covar: float = 1e-6
    # Nominal explicit step h of the discrete-time safeguard, s (DS_stabilizer's dt); 0 = off (the
    # paper's continuous-time field). See the module docstring for what it guarantees.
    safeguard_step_s: float = 0.05

    def __post_init__(self):
        for name in ("n_components", "max_iterations"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise UserError(f"CLF-DM {name} must be a positive integer, got {value!r}")
        if not (isinstance(self.n_asymmetric, int) and self.n_asymmetric >= 0):
            raise UserError(f"CLF-DM n_asymmetric must be a non-negative integer, got {self.n_asymmetric!r}")
        for name in ("w", "tolerance", "rho0_mm_s", "kappa0_per_mm2", "gmm_reg_covar"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise UserError(f"CLF-DM {name} must be a positive number, got {value!r}")
        if not 0 < self.eigenvalue_floor < 1:
            raise UserError(f"CLF-DM eigenvalue_floor must be in (0, 1), got {self.eigenvalue_floor!r}")
        if not (np.isfinite(self.safeguard_step_s) and self.safeguard_step_s >= 0):
            raise UserError(f"CLF-DM safeguard_step_s must be a non-negative number, got {self.safeguard_step_s!r}")
        if not isinstance(self.optimize_priors, bool):
            raise UserError(f"CLF-DM optimize_priors must be true or false, got {self.optimize_priors!r}")


def gmr_parameters(z, z_dot, n_components, seed, reg_covar):
    """Fit a joint GMM on unit-size data and return the GMR as a mixture of affine maps.

    Returns
    -------
    dict with ``log_priors`` (K,), ``means`` (K, d), ``covariances`` (K, d, d) of the positions
    (goal frame, physical units) and ``gains`` (K, d, d, 1/s), ``offsets`` (K, d, units/s) such
    that ``xdot = sum_k h_k(z) (gains_k z + offsets_k)``.
    """
    d = z.shape[1]
    ls, vs = float(np.max(np.abs(z))), float(np.max(np.abs(z_dot)))
    weights, mu, cov = fit_joint_gmm(np.hstack([z / ls, z_dot / vs]), n_components, seed, reg_covar)
    cov_xx = cov[:, :d, :d]
    gains_n = regression_gains(cov, d)
    offsets_n = mu[:, d:] - np.einsum("kij,kj->ki", gains_n, mu[:, :d])
    return {
        "log_priors": np.log(weights),
        "means": mu[:, :d] * ls,
        "covariances": cov_xx * ls ** 2,
        "gains": gains_n * vs / ls,
        "offsets": offsets_n * vs,
    }


def clf_correction(v, grad, rho):
    """The paper's minimal correction: ``v - lambda grad`` with ``grad . v_new = -rho`` where violated.

    v, grad (N, d) and rho (N,); where ``grad = 0`` (the goal) v is returned unchanged.
    """
    grad_sq = np.sum(grad * grad, axis=1)
    excess = np.sum(grad * v, axis=1) + rho  # Vdot + rho
    active = (excess >= 0.0) & (grad_sq > 0.0)
    lam = np.where(active, excess / np.where(active, grad_sq, 1.0), 0.0)
    return v - lam[:, None] * grad


def discrete_safeguard(z, v, V, rho, h, value_and_gradient):
    """Change velocities v so that the explicit step of length h lowers V enough (module docstring).

    Parameters
    ----------
    z : ndarray (N, d)
        Positions in the goal frame.
    v : ndarray (N, d)
        Continuous-time corrected velocities.
    V, rho : ndarray (N,)
        V(z) and rho(z).
    h : float
        Nominal step, s.
    value_and_gradient : callable
        z (M, d) -> V (M,), grad V (M, d) of a convex V with V(0) = 0.

    Returns
    -------
    ndarray (N, d) with ``V(z + h v_new) <= V - min(h rho, beta V)``.
    """
    decrease = np.minimum(h * rho, SAFEGUARD_DECREASE_CAP * V)
    target = V - decrease
    aim = target - SAFEGUARD_AIM * decrease
    y = z + h * v
    for _ in range(SAFEGUARD_PROJECTIONS):
        V_y, grad_y = value_and_gradient(y)
        over = V_y > target
        if not over.any():
            break
        g = grad_y[over]
        y[over] -= ((V_y[over] - aim[over]) / np.maximum(np.sum(g * g, axis=1), 1e-300))[:, None] * g
    else:  # projections used up: scale what is still too high (V(t y) <= t V(y), V convex, V(0) = 0)
        V_y, _ = value_and_gradient(y)
        over = V_y > target
        y[over] *= (target[over] / V_y[over])[:, None]
    return (y - z) / h


class CLFDM:
    """A fitted CLF-DM model in physical units (see the module docstring).

    Parameters
    ----------
    gmr : dict
        As returned by `gmr_parameters`.
    lyapunov : WSAQF
        In the goal frame, in the model's length unit.
    goal : ndarray (d,)
    units : str
        ``"mm"``, ``"cm"`` or ``"m"``.
    config : CLFDMConfig
    """

    method = "clfdm"
    _PARAM_NDIM = {"log_priors": 1, "means": 2, "covariances": 3, "gains": 3, "offsets": 2,
                   "V_weights": 1, "V_P": 3, "V_mu": 2}

    def __init__(self, gmr, lyapunov, goal, units, config=None, training=None, certificate=None,
                 provenance=None):
        self.gmr = {k: np.asarray(v, dtype=float) for k, v in gmr.items()}
        self.lyapunov = lyapunov
        self.goal = np.asarray(goal, dtype=float)
        self.units = units
        self.config = config if config is not None else CLFDMConfig()
        self.training = training or {}
        self.certificate = certificate
        self.provenance = provenance or {}
        scale = mm_per_unit(units)
        self.rho0 = self.config.rho0_mm_s / scale  # units/s
        self.kappa0 = self.config.kappa0_per_mm2 * scale ** 2  # 1/units^2
        self._inv_chol = inverse_cholesky(self.gmr["covariances"])

    @property
    def max_integration_step_s(self) -> float | None:
        """The coarsest explicit step its safeguard covers (the certificate steps no coarser); None: off."""
        return self.config.safeguard_step_s or None

    @property
    def dim(self) -> int:
        return self.goal.shape[0]

    def regressed_velocity(self, x):
        """The uncorrected GMR velocity (step 2), (N, d) -> (N, d)."""
        batch, single = as_batch(x, self.dim)
        v = self._gmr(batch - self.goal)
        return v[0] if single else v

    def _gmr(self, z):
        g = self.gmr
        return mixture_linear_velocity(z, g["log_priors"], g["means"], self._inv_chol, g["gains"], g["offsets"])

    def _rho(self, z, grad):
        return self.rho0 * (1.0 - np.exp(-self.kappa0 * np.sum(z * z, axis=1))) * np.linalg.norm(grad, axis=1)

    def rho(self, x):
        """The required decrease rate rho(x) (V units/s), (N, d) -> (N,)."""
        batch, single = as_batch(x, self.dim)
        z = batch - self.goal
        _, grad = self.lyapunov.value_and_gradient(z)
        r = self._rho(z, grad)
        return r[0] if single else r

    def continuous_velocity(self, x):
        """The paper's corrected velocity (units/s), ``Vdot <= -rho``: (N, d) -> (N, d) or (d,) -> (d,)."""
        batch, single = as_batch(x, self.dim)
        z = batch - self.goal
        _, grad = self.lyapunov.value_and_gradient(z)
        v = clf_correction(self._gmr(z), grad, self._rho(z, grad))
        return v[0] if single else v

    def velocity(self, x):
        """Velocity (units/s) with the discrete-time safeguard: (N, d) -> (N, d) or (d,) -> (d,).

        ``V(x + dt f) <= V(x) - dt min(rho, beta V / h)`` for explicit steps ``dt <= h``; equal to
        `continuous_velocity` when ``safeguard_step_s`` is 0.
        """
        batch, single = as_batch(x, self.dim)
        z = batch - self.goal
        V, grad = self.lyapunov.value_and_gradient(z)
        rho = self._rho(z, grad)
        v = clf_correction(self._gmr(z), grad, rho)
        h = self.config.safeguard_step_s
        if h > 0:
            v = discrete_safeguard(z, v, V, rho, h, self.lyapunov.value_and_gradient)
        return v[0] if single else v

    def energy(self, x):
        """The learned WSAQF V(x - x*) >= 0: (N, d) -> (N,), (d,) -> ().

        Values are those of the function as learned in millimetres, whatever ``units`` is.
        """
        batch, single = as_batch(x, self.dim)
        V, _ = self.lyapunov.value_and_gradient(batch - self.goal)
        return V[0] if single else V

    def save(self, path):
        params = dict(self.gmr, V_weights=self.lyapunov.weights, V_P=self.lyapunov.P, V_mu=self.lyapunov.mu)
        write_model_file(path, method=self.method, config=asdict(self.config), params=params, goal=self.goal,
                         units=self.units, training=self.training, certificate=self.certificate,
                         provenance=self.provenance)

    @classmethod
    def load(cls, path, payload=None):
        """Open a model file; `payload`: its contents if already read (`load_model_dict`)."""
        payload = read_model_file(path, method=cls.method, param_shapes=cls._PARAM_NDIM, payload=payload)
        p = payload["params"]
        try:
            config = CLFDMConfig(**payload["config"])
            gmr = {k: p[k] for k in ("log_priors", "means", "covariances", "gains", "offsets")}
            model = cls(gmr, WSAQF(p["V_weights"], p["V_P"], p["V_mu"]), payload["goal"], payload["units"],
                        config=config, training=payload["training"], certificate=payload.get("certificate"),
                        provenance=payload["provenance"])
        except (TypeError, ValueError, UserError, np.linalg.LinAlgError) as e:
            raise UserError(f"{path}: inconsistent CLF-DM model file ({type(e).__name__})") from None
        _check_shapes(path, model)
        return model


def _check_shapes(path, model):
    g, V = model.gmr, model.lyapunov
    K, d = g["means"].shape
    L1 = V.weights.shape[0]
    ok = (g["log_priors"].shape == (K,) and g["covariances"].shape == (K, d, d) and g["gains"].shape == (K, d, d)
          and g["offsets"].shape == (K, d) and V.P.shape == (L1, d, d) and V.mu.shape == (L1, d)
          and model.goal.shape == (d,))
    if not ok:
        raise UserError(f"{path}: CLF-DM parameter shapes disagree")


@on_one_thread
def fit_clfdm(trajectories, config: CLFDMConfig | None = None, seed: int = 0, units: str = "mm",
              progress: bool = True) -> CLFDM:
    """Fit CLF-DM to demonstrations.

    Parameters
    ----------
    trajectories : list of Trajectory
        Demonstrations in physical units; their mean end point becomes the goal.
    config : CLFDMConfig, optional
    seed : int
        Seeds the GMM's k-means initialisation and the WSAQF's initial centres.
    units : str
        Length unit of the data (``"mm"``, ``"cm"``, ``"m"``): the WSAQF is learned in mm, and
        rho0/kappa0 are converted, so that the authors' LASA settings apply to any unit.
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    CLFDM
    """
    config = config or CLFDMConfig()
    trajectories = list(trajectories)
    scale = mm_per_unit(units)
    start = time.perf_counter()
    data = stack_demos(trajectories)
    if data.dim * config.eigenvalue_floor >= 1.0:
        raise UserError(f"CLF-DM eigenvalue_floor {config.eigenvalue_floor} is infeasible in {data.dim} "
                        f"dimensions (the eigenvalues of each P_l sum to 1)")
    t0 = time.perf_counter()
    V_mm, info = learn_wsaqf(data.z * scale, data.z_dot * scale, n_asymmetric=config.n_asymmetric, w=config.w,
                             eigenvalue_floor=config.eigenvalue_floor, optimize_priors=config.optimize_priors,
                             max_iterations=config.max_iterations, tolerance=config.tolerance, seed=seed,
                             progress=progress)
    t1 = time.perf_counter()
    gmr = gmr_parameters(data.z, data.z_dot, config.n_components, seed, config.gmm_reg_covar)
    t2 = time.perf_counter()
    model = CLFDM(gmr, V_mm.scaled(scale), data.goal, units, config=config)
    x = data.z + data.goal
    gmr_err = model.regressed_velocity(x) - data.z_dot
    continuous_err = model.continuous_velocity(x) - data.z_dot
    err = model.velocity(x) - data.z_dot
    model.training = {
        "seconds": time.perf_counter() - start,
        "seconds_lyapunov": t1 - t0,
        "seconds_gmr": t2 - t1,
        "iterations": info["iterations"],
        "function_evaluations": info["function_evaluations"],
        "objective_name": "wsaqf_direction",
        "objective": info["objective"],
        "objective_initial": info["objective_initial"],
        "optimizer_message": info["message"],
        "components": config.n_components,
        "asymmetric_components": config.n_asymmetric,
        "samples": int(data.z.shape[0]),
        "violation_fraction": info["violation_fraction"],
        "rms_velocity_error_gmr": rms_norm(gmr_err),
        "rms_velocity_error_continuous": rms_norm(continuous_err),
        "rms_velocity_error": rms_norm(err),
    }
    model.provenance = {"seed": int(seed), "demos": len(trajectories), "samples": int(data.z.shape[0])}
    return model
