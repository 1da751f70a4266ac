"""Compiled (Numba) evaluation of a frozen `LyapunovNet` at one state, as a controller asks every tick.

At one state every NumPy call costs more in overhead than in arithmetic: the stacked NumPy code
of `robot_app.ds.fastpath` needs ~250 us for g, its Jacobian and n, most of a 1 ms control tick.
Here the same mathematics runs as one compiled function over the weights packed into one flat
array (`pack`), ~20x faster. `tests/test_model.py` checks it against the stacked NumPy path and
torch autograd.

A network is packed as ``params`` (all weights, biases and PReLU slopes, float64) and ``table``
(one row per dense layer: weight offset, inputs, outputs, bias offset or -1, activation after it,
slope offset or -1). The field's networks are row ranges of the table: the m1 blocks, m2 and n.
"""

import numpy as np
from numba import njit

NONE, PRELU, SOFTPLUS, TANH, SIN = 0, 1, 2, 3, 4  # activation codes of the table
ACTIVATIONS = {"prelu": PRELU, "softplus": SOFTPLUS, "tanh": TANH, "sin": SIN}


def _pack_mlp(frozen, params, table) -> tuple:
    """Append one frozen MLP (`fastpath._freeze` layers) to `params` / `table`; its row range."""
    first = len(table)
    for layer in frozen:
        kind = layer[0]
        if kind == "dense":
            w, b = layer[1], layer[2]
            row = [sum(map(len, params)), w.shape[0], w.shape[1], -1, NONE, -1]
            params.append(w.ravel())
            if b is not None:
                row[3] = sum(map(len, params))
                params.append(b)
            table.append(row)
        else:
            table[-1][4] = ACTIVATIONS[kind]
            if kind == "prelu":
                table[-1][5] = sum(map(len, params))
                params.append(np.broadcast_to(layer[1], (table[-1][2],)).astype(float))
    return first, len(table)


def pack(m1_blocks, m2, n) -> tuple:
    """Frozen networks -> ``(params (P,), table (L, 6) int64, ranges (B + 2, 2) int64)``.

    ``ranges`` holds the table rows of each m1 block, then m2, then n (``(0, 0)`` when n is None).
    """
    params, table, ranges = [], [], []
    for block in m1_blocks:
        ranges.append(_pack_mlp(block, params, table))
    ranges.append(_pack_mlp(m2, params, table))
    ranges.append((0, 0) if n is None else _pack_mlp(n, params, table))
    return (np.ascontiguousarray(np.concatenate(params), dtype=np.float64), np.array(table, dtype=np.int64),
            np.array(ranges, dtype=np.int64))


@njit(cache=True)
def _softplus(z):
    return max(z, 0.0) + np.log1p(np.exp(-abs(z)))


@njit(cache=True)
def _expit(z):
    return 1.0 / (1.0 + np.exp(-z)) if z >= 0 else np.exp(z) / (1.0 + np.exp(z))


@njit(cache=True)
def run_rows(h, params, table, first, last, tangents):
    """Apply table rows first..last-1 to h (R, in): row 0 the value, rows 1.. its tangents (if `tangents`)."""
    rows = h.shape[0] if tangents else 1
    for layer in range(first, last):
        w_off, n_in, n_out, b_off, act, s_off = table[layer]
        out = np.ascontiguousarray(h[:rows]) @ params[w_off:w_off + n_in * n_out].reshape(n_in, n_out)
        if b_off >= 0:
            for j in range(n_out):
                out[0, j] += params[b_off + j]
        for j in range(n_out):
            z = out[0, j]
            if act == PRELU:
                f = 1.0 if z > 0 else params[s_off + j]
                for r in range(rows):
                    out[r, j] *= f
            elif act == SOFTPLUS:
                f = _expit(z)
                for r in range(1, rows):
                    out[r, j] *= f
                out[0, j] = _softplus(z)
            elif act == TANH:
                t = np.tanh(z)
                for r in range(1, rows):
                    out[r, j] *= 1.0 - t * t
                out[0, j] = t
            elif act == SIN:
                c = np.cos(z)
                for r in range(1, rows):
                    out[r, j] *= c
                out[0, j] = np.sin(z)
        h = out
    return h


@njit(cache=True)
def transform_one(x, params, table, ranges, m1_offsets, invertible):
    """y = g(x) (d,) and dy/dx (d, d) at one normalised state x (d,); mirrors `NumpyField.transform`."""
    d = x.shape[0]
    h = np.zeros((1 + d, d))
    h[0] = x
    for k in range(d):
        h[1 + k, k] = 1.0
    for b in range(ranges.shape[0] - 2):
        h = h + run_rows(h, params, table, ranges[b, 0], ranges[b, 1], True)
        h[0] -= m1_offsets[b]
    s = h
    if invertible:  # s = y1 / (1 + |y1|) and its tangents
        y1 = h[0]
        r = np.sqrt(np.sum(y1 * y1))
        s = h / (1.0 + r)
        if r > 0:
            c = 1.0 / (r * (1.0 + r) ** 2)
            for k in range(1, d + 1):
                radial = np.sum(h[k] * y1) * c
                s[k] -= radial * y1
    m2 = ranges.shape[0] - 2
    z = run_rows(s, params, table, ranges[m2, 0], ranges[m2, 1], True)
    y = np.empty(d)
    jac = np.empty((d, d))  # jac[i, k] = dy_i / dx_k
    for i in range(d):
        scale = 1.0 + _softplus(z[0, i])
        slope = _expit(z[0, i])
        y[i] = scale * h[0, i]
        for k in range(d):
            jac[i, k] = scale * h[1 + k, i] + slope * z[1 + k, i] * h[0, i]
    return y, jac


@njit(cache=True)
def y_dot_one(y, params, table, ranges, n0, has_n0, beta, tau, yy_tiny):
    """The latent dynamics at one y (d,): ``n(y) - y * cut``; mirrors `NumpyField.y_dot`."""
    first, last = ranges[ranges.shape[0] - 1]
    if first == last:
        return -y
    h = np.empty((1, y.shape[0]))
    h[0] = y
    nv = run_rows(h, params, table, first, last, False)[0].copy()
    if has_n0:
        nv -= n0
    yy = np.sum(y * y)
    excess = (np.sum(y * nv) / yy if yy > yy_tiny else 0.0) + beta
    cut = max(excess, 0.0) if tau == 0 else tau * _softplus(excess / tau)
    return nv - cut * y


@njit(cache=True)
def solve_damped_one(jac, rhs, sigma_damp, lambda_max):
    """``J^-1 b``, damped where J (d, d) is nearly singular; mirrors `robot_app.ds.model.solve_damped`."""
    jtj = jac.T @ jac
    sigma_min_sq = np.linalg.eigvalsh(jtj)[0]
    lam_sq = lambda_max**2 * max(1.0 - sigma_min_sq / sigma_damp**2, 0.0)
    if lam_sq > 0:
        return np.linalg.solve(jtj + lam_sq * np.eye(jac.shape[0]), jac.T @ rhs)
    return np.linalg.solve(jac, rhs)


@njit(cache=True)
def velocity_one(x, params, table, ranges, m1_offsets, invertible, n0, has_n0, beta, tau, yy_tiny, sigma_damp,
                 lambda_max):
    """x_dot (d,) at one normalised state x (d,): ``(dy/dx)^-1 y_dot(g(x))``."""
    y, jac = transform_one(x, params, table, ranges, m1_offsets, invertible)
    return solve_damped_one(jac, y_dot_one(y, params, table, ranges, n0, has_n0, beta, tau, yy_tiny), sigma_damp,
                            lambda_max)


@njit(cache=True)
def velocity_rows(x, params, table, ranges, m1_offsets, invertible, n0, has_n0, beta, tau, yy_tiny, sigma_damp,
                  lambda_max):
    """`velocity_one` for each row of x (N, d) -> (N, d)."""
    out = np.empty_like(x)
    for k in range(x.shape[0]):
        out[k] = velocity_one(x[k], params, table, ranges, m1_offsets, invertible, n0, has_n0, beta, tau, yy_tiny,
                              sigma_damp, lambda_max)
    return out
