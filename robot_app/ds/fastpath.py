"""NumPy evaluation of a trained `LyapunovNet` with its analytic Jacobian.

The same mathematics as `robot_app.ds.model` on frozen float64 weights, with value and
tangents stacked in one array (N, 1 + d, features) so each layer is one matrix product,
without torch's per-call overhead: this is what the rollouts call. A single state (what a
controller asks for at every tick) takes `NumpyField.velocity_one`, the same steps on a (1 + d,
features) stack compiled by Numba (`robot_app.ds.kernel`), since at that size NumPy's call
overhead is the whole cost. `tests/test_model.py` checks both against torch autograd.
"""

import numpy as np
from scipy.special import expit

from robot_app.ds.model import LAMBDA_MAX, SIGMA_DAMP, YY_TINY
from robot_app.ds.nets import Dense, PReLU, Sine, Softplus, Tanh

KERNEL_ROWS_MAX = 12  # velocity() of at most this many states runs the compiled kernel (measured crossover)


def _softplus(z):
    return np.maximum(z, 0.0) + np.log1p(np.exp(-np.abs(z)))


def _freeze(mlp) -> list:
    """Torch MLP -> list of ("dense", W, b) / ("prelu", slope) / ("softplus",) with numpy arrays."""
    frozen = []
    for layer in mlp.layers:
        if isinstance(layer, Dense):
            w = layer.effective_weight().detach().double().numpy()
            b = None if layer.bias is None else layer.bias.detach().double().numpy()
            frozen.append(("dense", np.ascontiguousarray(w.T), b))
        elif isinstance(layer, PReLU):
            frozen.append(("prelu", layer.effective_slope().detach().double().numpy()))
        elif isinstance(layer, Softplus):
            frozen.append(("softplus",))
        elif isinstance(layer, Tanh):
            frozen.append(("tanh",))
        elif isinstance(layer, Sine):
            frozen.append(("sin",))
        else:
            raise TypeError(f"unsupported layer {type(layer).__name__}")
    return frozen


def _dense(h, w, b):
    """h (..., 1 + d, in) @ w (in, out); the bias goes to the value row.

    A stack of states is flattened into one matrix product (a batched matmul would loop).
    """
    out = h @ w if h.ndim == 2 else (h.reshape(-1, h.shape[-1]) @ w).reshape(*h.shape[:-1], w.shape[1])
    if b is not None:
        out[..., 0, :] += b
    return out


def run_stack(layers, h):
    """Apply frozen layers to a stack h (..., 1 + d, in): row 0 the value, rows 1.. its tangents.

    One state is h (1 + d, in), N states (N, 1 + d, in). Activations work in place on the
    output of the dense layer before them (every MLP starts with one), never on `h` itself.
    """
    for layer in layers:
        kind = layer[0]
        if kind == "dense":
            h = _dense(h, layer[1], layer[2])
        elif kind == "prelu":  # positively homogeneous: value and tangents share the factor
            h = h * np.where(h[..., :1, :] > 0, 1.0, layer[1])
        elif kind == "softplus":
            h[..., 1:, :] *= expit(h[..., :1, :])
            h[..., 0, :] = np.logaddexp(0.0, h[..., 0, :])
        elif kind == "sin":
            h[..., 1:, :] *= np.cos(h[..., :1, :])
            h[..., :1, :] = np.sin(h[..., :1, :])
        else:
            t = np.tanh(h[..., :1, :])
            h[..., 1:, :] *= 1.0 - t * t
            h[..., :1, :] = t
    return h


def run_value(layers, h):
    """Apply frozen layers to values only, h (N, in)."""
    for layer in layers:
        kind = layer[0]
        if kind == "dense":
            h = h @ layer[1]
            if layer[2] is not None:
                h = h + layer[2]
        elif kind == "prelu":
            h = h * np.where(h > 0, 1.0, layer[1])
        elif kind == "softplus":
            h = _softplus(h)
        elif kind == "sin":
            h = np.sin(h)
        else:
            h = np.tanh(h)
    return h


def _squash(h):
    """s = y / (1 + |y|) on a stack (N, 1 + d, d)."""
    y, dy = h[:, 0], h[:, 1:]
    r = np.sqrt(np.sum(y * y, axis=1))[:, None]
    out = np.empty_like(h)
    out[:, 0] = y / (1 + r)
    radial = dy @ y[:, :, None]
    out[:, 1:] = dy / (1 + r[:, :, None]) - radial * (y / (np.where(r > 0, r, 1.0) * (1 + r) ** 2))[:, None, :]
    return out


def solve_damped(jac, rhs):
    """NumPy twin of `robot_app.ds.model.solve_damped`: jac (N, d, d), rhs (N, d) -> (N, d).

    In 2-D the undamped rows use the closed-form inverse (what a per-tick caller needs).
    """
    if jac.shape[1] == 2:
        a, b, c, d = jac[:, 0, 0], jac[:, 0, 1], jac[:, 1, 0], jac[:, 1, 1]
        det = a * d - b * c
        frob = a * a + b * b + c * c + d * d
        sigma_min_sq = 0.5 * (frob - np.sqrt(np.maximum(frob * frob - 4 * det * det, 0.0)))
        if np.all(sigma_min_sq >= SIGMA_DAMP**2):
            r0, r1 = rhs[:, 0], rhs[:, 1]
            return np.stack([d * r0 - b * r1, a * r1 - c * r0], axis=1) / det[:, None]
    return _solve_damped_general(jac, rhs)


def _solve_damped_general(jac, rhs):
    jt = np.swapaxes(jac, 1, 2)
    jtj = jt @ jac
    sigma_min_sq = np.linalg.eigvalsh(jtj)[:, :1, None]
    lam_sq = LAMBDA_MAX**2 * np.clip(1.0 - sigma_min_sq / SIGMA_DAMP**2, 0.0, None)
    damped = lam_sq > 0
    eye = np.eye(jac.shape[1])
    out = np.linalg.solve(np.where(damped, eye, jac), rhs[:, :, None])
    if damped.any():
        out = np.where(damped, np.linalg.solve(jtj + lam_sq * eye, jt @ rhs[:, :, None]), out)
    return out[:, :, 0]


class NumpyField:
    """Frozen weights of a `LyapunovNet`; every method takes normalised states (N, d)."""

    def __init__(self, m1, m2, n, invertible: bool, center_n: bool, beta: float, smooth_projection: float):
        self.m1, self.m2, self.n = m1, m2, n
        # m1_k(0) (zero for bias-free blocks), subtracted so that y1(0) = 0
        self.m1_offsets = [run_value(block, np.zeros((1, m1[0][0][1].shape[0])))[0] for block in m1]
        self.invertible = invertible
        self.beta = beta
        self.smooth_projection = smooth_projection
        self.n0 = None
        if n is not None and center_n:
            dim = m1[0][0][1].shape[0]
            self.n0 = run_value(n, np.zeros((1, dim)))
        self._kernel_args = None  # built on the first single-state call

    @classmethod
    def from_net(cls, net) -> "NumpyField":
        cfg = net.cfg
        return cls(
            [_freeze(b) for b in net.m1], _freeze(net.m2),
            None if net.n is None else _freeze(net.n),
            net.invertible, cfg.center_n, cfg.beta, cfg.smooth_projection,
        )

    def transform(self, x):
        """y (N, d) and dy/dx (N, d, d)."""
        n, d = x.shape
        h = np.empty((n, 1 + d, d))
        h[:, 0] = x
        h[:, 1:] = np.eye(d)
        for block, offset in zip(self.m1, self.m1_offsets):
            h = h + run_stack(block, h)
            h[:, 0] -= offset
        z = run_stack(self.m2, _squash(h) if self.invertible else h)
        scale = 1 + _softplus(z[:, :1])             # (N, 1, d): 1 + m2
        dm2 = expit(z[:, :1]) * z[:, 1:]            # (N, d, d): tangents of m2
        y = scale[:, 0] * h[:, 0]
        dy = scale * h[:, 1:] + h[:, :1] * dm2      # dy[n, k, i] = dy_i / dx_k
        return y, np.swapaxes(dy, 1, 2)

    def _kernel(self) -> tuple:
        """The weights packed for the compiled single-state kernel (`robot_app.ds.kernel`), built once."""
        if self._kernel_args is None:
            from robot_app.ds.kernel import pack

            params, table, ranges = pack(self.m1, self.m2, self.n)
            dim = self.m1[0][0][1].shape[0]
            offsets = np.array(self.m1_offsets, dtype=float).reshape(-1, dim)
            n0 = np.zeros(dim) if self.n0 is None else self.n0[0].copy()
            self._kernel_args = ((params, table, ranges, offsets, self.invertible),
                                 (n0, self.n0 is not None, float(self.beta), float(self.smooth_projection), YY_TINY))
        return self._kernel_args

    def transform_one(self, x):
        """`transform` for one state x (d,): y (d,) and dy/dx (d, d), compiled (`robot_app.ds.kernel`)."""
        from robot_app.ds import kernel

        return kernel.transform_one(np.asarray(x, dtype=float), *self._kernel()[0])

    def velocity_one(self, x):
        """`velocity` for one normalised state x (d,) -> (d,), compiled: what the controller calls every tick."""
        from robot_app.ds import kernel

        g_args, n_args = self._kernel()
        return kernel.velocity_one(np.asarray(x, dtype=float), *g_args, *n_args, SIGMA_DAMP, LAMBDA_MAX)

    def y_dot(self, y):
        if self.n is None:
            return -y
        nv = run_value(self.n, y)
        if self.n0 is not None:
            nv = nv - self.n0
        yy = np.sum(y * y, axis=1)
        ok = yy > YY_TINY
        excess = np.where(ok, np.sum(y * nv, axis=1) / np.where(ok, yy, 1.0), 0.0) + self.beta
        tau = self.smooth_projection
        cut = np.maximum(excess, 0.0) if tau == 0 else tau * _softplus(excess / tau)
        return nv - y * cut[:, None]

    def velocity(self, x, compiled: bool = True):
        """x_dot (N, d) at x (N, d), normalised units.

        Up to `KERNEL_ROWS_MAX` states go through the compiled kernel one by one (the stacked
        NumPy code costs ~0.5 ms however few states it is given), more through the stacked
        code; with ``compiled=False`` every batch takes the stacked code, so the kernel (Numba
        and its cache: ~1.5 s to load in a fresh process) is never loaded.
        """
        if len(x) <= KERNEL_ROWS_MAX and compiled:
            from robot_app.ds import kernel

            g_args, n_args = self._kernel()
            return kernel.velocity_rows(np.ascontiguousarray(x, dtype=float), *g_args, *n_args, SIGMA_DAMP, LAMBDA_MAX)
        y, jac = self.transform(x)
        return solve_damped(jac, self.y_dot(y))

    def energy_rate(self, x):
        """V_dot = y^T (dy/dx) x_dot (N,) at x (N, d), per second, from one pass of g."""
        return self.lyapunov_quantities(x)["energy_rate"]

    def lyapunov_quantities(self, x):
        """What the certificate checks at x (N, d), all from one pass of g.

        Returns a dict of (N,) arrays: ``energy`` V, ``energy_rate`` V_dot (1/s), ``y_norm``
        |g(x)| and ``jacobian_det`` det(dy/dx).
        """
        y, jac = self.transform(x)
        grad = np.einsum("ni,nik->nk", y, jac)
        yy = np.sum(y * y, axis=1)
        return {"energy": 0.5 * yy, "energy_rate": np.sum(grad * solve_damped(jac, self.y_dot(y)), axis=1),
                "y_norm": np.sqrt(yy), "jacobian_det": np.linalg.det(jac)}

    def energy(self, x):
        y, _ = self.transform(x)
        return 0.5 * np.sum(y * y, axis=1)
