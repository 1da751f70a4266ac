"""The paper's Lyapunov DS: ``y = g(x)``, ``V = 1/2 y^T y``, ``x_dot = (dy/dx)^-1 y_dot``.

`LyapunovNet` is the torch module in normalised coordinates (goal at 0, data in [-1, 1]);
`LyapunovDS` wraps it with the normalisation, goal and units of the user's data and is what
the rest of the application calls (`velocity`, `energy`, `save`, `load`).

Stage 1 (eq. 15): ``y1 = x + m1(x)``; m1 is a bias-free PReLU MLP, so ``y1(0) = 0``.
Stage 2: ``y = (1 + m2(y1)) * y1`` with ``m2 > 0`` (a softplus output), so ``y = 0`` only
where ``y1 = 0``.

The *invertible* architecture bounds the Lipschitz constants so that ``dy/dx`` is invertible
with positive determinant everywhere (see `jacobian_singular_value_bound`):

- stage 1 composes ``blocks`` residual maps ``x + m1_k(x)`` with ``Lip(m1_k) <= c < 1``;
  each block's Jacobian ``I + dm1_k`` has singular values in ``[1 - c, 1 + c]``;
- stage 2 feeds m2 the squashed ``s = y1 / (1 + |y1|)`` (``|ds/dy1| <= 1 / (1 + |y1|)``) and
  bounds m2's pre-activation network by ``c / kappa`` with
  ``kappa = sup sigmoid(z) / (1 + softplus(z))``, so ``dy/dy1 = D (I + E)`` with D diagonal
  >= 1 and ``|E| <= c``.
Both stages are proper (``|y| >= (1 - c)^blocks |x|``), so by Hadamard's global inverse
function theorem g is a diffeomorphism of R^d with ``g(x) = 0`` only at the goal.

Dynamics (eq. 13): ``y_dot = n(y) - y ReLU(y^T n(y) + beta y^T y) / y^T y`` gives
``V_dot = y^T y_dot <= -beta y^T y``; with ``center_n`` n is replaced by ``n(y) - n(0)``.
With ``smooth_projection = tau > 0`` the ReLU becomes ``tau softplus(. / tau)`` (>= ReLU, so the
bound holds): the radial part of n then always receives a gradient, whereas under the ReLU a
network whose n points outward everywhere is stuck at the slowest allowed decay.
The ablation ``dynamics="linear"`` uses ``y_dot = -y``.
"""

import dataclasses
import math

import numpy as np
import torch
from torch import nn

from robot_app.ds import config as cfgmod
from robot_app.ds.nets import MLP, SIGMOID_OVER_ONE_PLUS_SOFTPLUS_MAX, softplus, with_identity
from robot_app.errors import UserError, file_error

SCHEMA_VERSION = 1
METHOD = "lyapunov"

YY_TINY = 1e-24        # below this y^T y counts as the goal itself (no division)
SIGMA_DAMP = 1e-6      # damp the inverse Jacobian only where its smallest singular value is below this
LAMBDA_MAX = 1e-6      # largest damping (normalised units), reached where dy/dx is singular


def squash(y: torch.Tensor, dy):
    """``s = y / (1 + |y|)`` and its tangents, for y (N, d) and tangents dy (N, d, d) or None."""
    r = torch.sqrt(torch.sum(y * y, dim=1, keepdim=True))
    if dy is None:
        return y / (1 + r), None
    r_safe = torch.where(r > 0, r, 1.0)
    radial = dy @ y[:, :, None]  # (N, d, 1): y . dy for each tangent
    ds = dy / (1 + r[:, :, None]) - radial * (y / (r_safe * (1 + r) ** 2))[:, None, :]
    return y / (1 + r), ds


def solve_damped(jac: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """``J^-1 b``, or ``(J^T J + lambda^2 I)^-1 J^T b`` where J is nearly singular.

    Damping starts where the smallest singular value of J falls below `SIGMA_DAMP` and grows to
    `LAMBDA_MAX` at a singular J, so the result is finite everywhere; elsewhere the plain solve
    keeps full accuracy (the damped form would square J's condition number).
    jac (N, d, d), rhs (N, d) -> (N, d).
    """
    jt = jac.transpose(1, 2)
    jtj = jt @ jac
    with torch.no_grad():  # a numerical safeguard, not part of the model: no gradient through it
        # (eigvalsh's gradient is infinite where J^T J has equal eigenvalues, e.g. J conformal)
        sigma_min_sq = torch.linalg.eigvalsh(jtj)[:, :1, None]
        lam_sq = LAMBDA_MAX**2 * torch.clamp(1.0 - sigma_min_sq / SIGMA_DAMP**2, min=0.0)
    damped = lam_sq > 0
    eye = torch.eye(jac.shape[1], dtype=jac.dtype)
    plain = torch.linalg.solve(torch.where(damped, eye, jac), rhs[:, :, None])
    regularised = torch.linalg.solve(jtj + lam_sq * eye, jt @ rhs[:, :, None])
    return torch.where(damped, regularised, plain)[:, :, 0]


def safe_ratio(num: torch.Tensor, den: torch.Tensor) -> torch.Tensor:
    """num / den where den > YY_TINY, else 0 (no NaN at the goal)."""
    ok = den > YY_TINY
    return torch.where(ok, num / torch.where(ok, den, 1.0), 0.0)


# ModelConfig fields added after model files were written, with the value that reproduces those files
LATER_FIELDS = {"n_sine_scale": 0.0}


class LyapunovNet(nn.Module):
    """The DS in normalised coordinates. All tensors are (N, d)."""

    def __init__(self, cfg: cfgmod.ModelConfig):
        super().__init__()
        self.cfg = cfg
        d, w, depth = cfg.dim, cfg.width, cfg.depth
        sizes = [d] + [w] * (depth - 1) + [d]
        invertible = cfg.architecture == "invertible"
        n_blocks = cfg.blocks if invertible else 1
        self.m1 = nn.ModuleList(
            MLP(sizes, "prelu", hidden_bias=invertible and cfg.m1_bias, last_bias=False,
                lipschitz=cfg.lipschitz if invertible else None)
            for _ in range(n_blocks)
        )
        self.m2 = MLP(sizes, "softplus", hidden_bias=True, last_bias=False,
                      lipschitz=cfg.lipschitz / SIGMOID_OVER_ONE_PLUS_SOFTPLUS_MAX if invertible else None)
        n_sizes = [d] + [cfg.n_width] * (cfg.n_depth - 1) + [d]
        self.n = None
        if cfg.dynamics == "learned":
            sine = cfg.n_sine_scale > 0
            self.n = MLP(n_sizes, cfg.n_activation, hidden_bias=True, last_bias=True,
                         first_activation="sin" if sine else None)
            if sine:  # Fourier-feature first layer: frequencies N(0, scale^2), phases U(-pi, pi)
                first = self.n.layers[0]
                with torch.no_grad():
                    first.weight.normal_(0.0, cfg.n_sine_scale)
                    first.bias.uniform_(-math.pi, math.pi)

    @property
    def invertible(self) -> bool:
        return self.cfg.architecture == "invertible"

    def transform(self, x: torch.Tensor, jacobian: bool = True):
        """y = g(x) (N, d) and its Jacobian dy/dx (N, d, d), J[n, i, k] = dy_i / dx_k.

        With ``jacobian=False`` only y is computed (the Jacobian comes back as None).
        """
        y1, dy1 = with_identity(x) if jacobian else (x, None)
        centred = self.cfg.m1_bias and self.invertible
        if centred:  # a zero row rides along, so m1_k(0) comes from the same pass: y1(0) = 0
            y1 = torch.cat([y1, torch.zeros_like(y1[:1])])
            dy1 = None if dy1 is None else torch.cat([dy1, dy1[:1]])
        for block in self.m1:
            h, dh = block((y1, dy1))
            if centred:
                h = h - h[-1:]
            y1, dy1 = y1 + h, None if dy1 is None else dy1 + dh
        if centred:
            y1, dy1 = y1[:-1], None if dy1 is None else dy1[:-1]
        z, dz = self.m2(squash(y1, dy1) if self.invertible else (y1, dy1))
        m2 = softplus(z)
        y = (1 + m2) * y1
        if dy1 is None:
            return y, None
        dy = (1 + m2)[:, None, :] * dy1 + y1[:, None, :] * (torch.sigmoid(z)[:, None, :] * dz)
        return y, dy.transpose(1, 2)

    def y_dot(self, y: torch.Tensor) -> torch.Tensor:
        """Eq. (13) (or -y for the linear ablation)."""
        if self.n is None:
            return -y
        if self.cfg.center_n:  # n(y) - n(0), n(0) from the same pass
            n = self.n((torch.cat([y, torch.zeros_like(y[:1])]), None))[0]
            n = n[:-1] - n[-1:]
        else:
            n = self.n((y, None))[0]
        yy = torch.sum(y * y, dim=1)
        excess = safe_ratio(torch.sum(y * n, dim=1), yy) + self.cfg.beta  # 1/s
        tau = self.cfg.smooth_projection
        cut = torch.relu(excess) if tau == 0 else tau * nn.functional.softplus(excess / tau)
        return n - y * cut[:, None]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x_dot = (dy/dx)^-1 y_dot(g(x)), (N, d) -> (N, d)."""
        return self.field(x)[0]

    def field(self, x: torch.Tensor):
        """x_dot (N, d) together with y (N, d) and dy/dx (N, d, d) from the same pass."""
        y, jac = self.transform(x)
        return solve_damped(jac, self.y_dot(y)), y, jac

    def energy(self, x: torch.Tensor) -> torch.Tensor:
        y, _ = self.transform(x, jacobian=False)
        return 0.5 * torch.sum(y * y, dim=1)

    def jacobian_singular_value_bound(self) -> float:
        """Provable lower bound on the singular values of dy/dx over all of R^d (0 if none).

        ``(1 - c)^blocks`` for stage 1 times ``1 - kappa * Lip(z)`` for stage 2, from the
        spectral norms of the weights actually applied (not from the configured bound).
        """
        if not self.invertible:
            return 0.0
        with torch.no_grad():
            bound = 1.0
            for block in self.m1:
                lip = _lipschitz_upper(block)
                bound *= max(0.0, 1.0 - lip)
            bound *= max(0.0, 1.0 - SIGMOID_OVER_ONE_PLUS_SOFTPLUS_MAX * _lipschitz_upper(self.m2))
        return bound


def _lipschitz_upper(mlp: MLP) -> float:
    """Product of the layers' spectral norms times the activations' slope bounds."""
    lip = 1.0
    for layer in mlp.layers:
        if hasattr(layer, "effective_weight"):
            lip *= float(torch.linalg.matrix_norm(layer.effective_weight(), ord=2))
        elif hasattr(layer, "effective_slope"):
            lip *= max(1.0, float(layer.effective_slope().abs().max()))
    return lip


class LyapunovDS:
    """A trained Lyapunov DS in the user's physical units.

    Attributes
    ----------
    goal : ndarray, shape (d,)
        The attractor, physical units.
    scale : ndarray, shape (d,)
        Normalisation: ``x_n = (x - goal) / scale``.
    units : str
        Length unit of x (e.g. "mm" for LASA, "m" on the board); velocities are units/s.
    training, certificate, provenance : dict
        Training summary, stability certificate (`robot_app.ds.stability`), data origin.
    """

    method = METHOD

    def __init__(self, net: LyapunovNet, goal, scale, units: str,
                 training=None, certificate=None, provenance=None):
        self.net = net.eval()
        self.goal = np.asarray(goal, dtype=float)
        self.scale = np.asarray(scale, dtype=float)
        self.units = units
        self.training = dict(training or {})
        self.certificate = certificate
        self.provenance = dict(provenance or {})
        self._fast = None

    @property
    def dim(self) -> int:
        return self.goal.shape[0]

    @property
    def fast(self):
        """NumPy evaluator of the trained weights (built on first use)."""
        if self._fast is None:
            from robot_app.ds.fastpath import NumpyField
            self._fast = NumpyField.from_net(self.net)
        return self._fast

    def _normalise(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise UserError(f"state has shape {x.shape}, this model expects (N, {self.dim})")
        return (x - self.goal) / self.scale

    def velocity(self, x) -> np.ndarray:
        """Field velocity (N, d) in units/s at states x (N, d) in units."""
        x_n = self._normalise(x)
        if x_n.shape[0] == 1:  # one state, as a controller asks: the low-overhead path
            return (self.fast.velocity_one(x_n[0]) * self.scale)[None]
        return self.fast.velocity(x_n) * self.scale

    def batch_velocity(self, x) -> np.ndarray:
        """`velocity` without the compiled kernel for small batches (what the certificate integrates:
        its few small batches gain less than the kernel's first load in a process costs)."""
        return self.fast.velocity(self._normalise(x), compiled=False) * self.scale

    def energy(self, x) -> np.ndarray:
        """Lyapunov function V(x) (N,), dimensionless (computed in normalised coordinates)."""
        return self.fast.energy(self._normalise(x))

    def transform(self, x) -> np.ndarray:
        """The learned y = g(x) (N, d) in normalised coordinates."""
        return self.fast.transform(self._normalise(x))[0]

    def energy_rate(self, x) -> np.ndarray:
        """V_dot = grad V . f at x (N,), per second, from the analytic Jacobian."""
        return self.fast.energy_rate(self._normalise(x))

    def jacobian_det(self, x) -> np.ndarray:
        """det(dy/dx) (N,) in normalised coordinates."""
        return np.linalg.det(self.fast.transform(self._normalise(x))[1])

    def lyapunov_quantities(self, x) -> dict:
        """V, V_dot, |y| and det(dy/dx) at x (N, d), each (N,), from one pass of g (the certificate's grid)."""
        return self.fast.lyapunov_quantities(self._normalise(x))

    # ----------------------------------------------------------------------------- files
    def to_dict(self) -> dict:
        return {
            "schema": SCHEMA_VERSION,
            "method": METHOD,
            "config": cfgmod.to_dict(self.net.cfg),
            "state_dict": {k: v.detach().clone() for k, v in self.net.state_dict().items()},
            "goal": torch.tensor(self.goal),
            "scale": torch.tensor(self.scale),
            "units": self.units,
            "training": self.training,
            "certificate": self.certificate,
            "provenance": self.provenance,
        }

    def save(self, path) -> None:
        """Write the model atomically as a ``.pt`` that ``torch.load(weights_only=True)`` opens."""
        from robot_app.io.models import save_model_dict
        save_model_dict(path, self.to_dict())

    @classmethod
    def from_dict(cls, d: dict, path="model") -> "LyapunovDS":
        if d.get("method") != METHOD:
            raise file_error(path, f"is a '{d.get('method')}' model, not '{METHOD}'")
        known = {f.name for f in dataclasses.fields(cfgmod.ModelConfig)}
        if isinstance(d.get("config"), dict):
            d = {**d, "config": {**LATER_FIELDS, **d["config"]}}
        if not isinstance(d.get("config"), dict) or set(d["config"]) != known:
            raise file_error(path, "written by another robot_app version (its model settings differ from this "
                                   "version's); retrain it with `python -m robot_app learn`")
        try:
            mcfg = cfgmod.from_dict(cfgmod.ModelConfig, dict(d["config"]))
            net = LyapunovNet(mcfg).double()
            net.load_state_dict(d["state_dict"])
            goal = d["goal"].double().numpy()
            scale = d["scale"].double().numpy()
        except (KeyError, RuntimeError, TypeError, AttributeError, UserError) as e:
            raise file_error(path, f"not a valid {METHOD} model ({type(e).__name__}: {str(e).splitlines()[0]})")
        if goal.shape != (mcfg.dim,) or scale.shape != (mcfg.dim,) or np.any(scale <= 0):
            raise file_error(path, "goal or scale do not match the model dimension")
        return cls(net, goal, scale, d.get("units", ""), d.get("training"), d.get("certificate"),
                   d.get("provenance"))

    @classmethod
    def load(cls, path) -> "LyapunovDS":
        from robot_app.io.models import load_model_dict
        return cls.from_dict(load_model_dict(path), path)

    def with_goal(self, goal) -> "LyapunovDS":
        """The same field translated so that its attractor is `goal` (d,)."""
        goal = np.asarray(goal, dtype=float)
        if goal.shape != self.goal.shape:
            raise UserError(f"goal has shape {goal.shape}, this model expects ({self.dim},)")
        moved = LyapunovDS(self.net, goal, self.scale, self.units, self.training,
                           self.certificate, self.provenance)
        moved._fast = self._fast
        return moved
