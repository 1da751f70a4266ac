"""NumPy evaluation of a trained `LyapunovNet` with its analytic Jacobian.

The same mathematics as `robot_app.ds.model` (value/tangent pairs, see `robot_app.ds.nets`)
on frozen float64 weights, without torch's per-call overhead: this is what a 1 kHz controller
and the rollouts call. `tests/test_fastpath.py` checks it against torch autograd.
"""

import numpy as np
from scipy.special import expit

from robot_app.ds.model import LAMBDA_MAX, SIGMA_DAMP, YY_TINY
from robot_app.ds.nets import Dense, PReLU, Softplus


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
        else:
            raise TypeError(f"unsupported layer {type(layer).__name__}")
    return frozen


def _run(layers, h, t):
    """Apply frozen layers to a value h (N, in) and tangents t (N, d, in) or None."""
    for layer in layers:
        kind = layer[0]
        if kind == "dense":
            h = h @ layer[1]
            if layer[2] is not None:
                h += layer[2]
            if t is not None:
                t = t @ layer[1]
        elif kind == "prelu":
            factor = np.where(h > 0, 1.0, layer[1])
            h = h * factor
            if t is not None:
                t = t * factor[:, None, :]
        else:
            if t is not None:
                t = expit(h)[:, None, :] * t
            h = _softplus(h)
    return h, t


def _squash(y, dy):
    r = np.sqrt(np.sum(y * y, axis=1, keepdims=True))
    r_safe = np.where(r > 0, r, 1.0)
    radial = dy @ y[:, :, None]
    ds = dy / (1 + r[:, :, None]) - radial * (y / (r_safe * (1 + r) ** 2))[:, None, :]
    return y / (1 + r), ds


def solve_damped(jac, rhs):
    """NumPy twin of `robot_app.ds.model.solve_damped`: jac (N, d, d), rhs (N, d) -> (N, d)."""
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

    def __init__(self, m1, m2, n, invertible: bool, center_n: bool, beta: float):
        self.m1, self.m2, self.n = m1, m2, n
        self.invertible = invertible
        self.beta = beta
        self.n0 = None
        if n is not None and center_n:
            dim = m1[0][0][1].shape[0]
            self.n0 = _run(n, np.zeros((1, dim)), None)[0]

    @classmethod
    def from_net(cls, net) -> "NumpyField":
        cfg = net.cfg
        return cls(
            [_freeze(b) for b in net.m1], _freeze(net.m2),
            None if net.n is None else _freeze(net.n),
            net.invertible, cfg.center_n, cfg.beta,
        )

    def transform(self, x):
        """y (N, d) and dy/dx (N, d, d)."""
        n, d = x.shape
        y1, dy1 = x, np.broadcast_to(np.eye(d), (n, d, d))
        for block in self.m1:
            h, dh = _run(block, y1, dy1)
            y1, dy1 = y1 + h, dy1 + dh
        z, dz = _run(self.m2, *(_squash(y1, dy1) if self.invertible else (y1, dy1)))
        m2 = _softplus(z)
        y = (1 + m2) * y1
        dy = (1 + m2)[:, None, :] * dy1 + y1[:, None, :] * (expit(z)[:, None, :] * dz)
        return y, np.swapaxes(dy, 1, 2)

    def y_dot(self, y):
        if self.n is None:
            return -y
        nv = _run(self.n, y, None)[0]
        if self.n0 is not None:
            nv = nv - self.n0
        yy = np.sum(y * y, axis=1)
        excess = np.maximum(np.sum(y * nv, axis=1) + self.beta * yy, 0.0)
        ok = yy > YY_TINY
        ratio = np.where(ok, excess / np.where(ok, yy, 1.0), 0.0)
        return nv - y * ratio[:, None]

    def velocity(self, x):
        """x_dot (N, d) at x (N, d), normalised units."""
        y, jac = self.transform(x)
        return solve_damped(jac, self.y_dot(y))

    def energy(self, x):
        y, _ = self.transform(x)
        return 0.5 * np.sum(y * y, axis=1)
