"""Integrating a velocity field from start points (classical 4th-order Runge-Kutta)."""

import numpy as np


def rk4_step(field, x, dt, k1=None):
    """One RK4 step of ``x_dot = field(x)``; x (N, d), dt scalar or (N, 1); k1 = field(x) if known."""
    k1 = field(x) if k1 is None else k1
    k2 = field(x + 0.5 * dt * k1)
    k3 = field(x + 0.5 * dt * k2)
    k4 = field(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def rollout(field, x0, dt_s, n_samples: int) -> np.ndarray:
    """Integrate from each start with its own time step.

    Parameters
    ----------
    field : callable
        ``(N, d) -> (N, d)`` velocity in units/s.
    x0 : ndarray, shape (N, d)
        Start states.
    dt_s : float or ndarray, shape (N,)
        Time step of each rollout, seconds.
    n_samples : int
        Samples per rollout including the start (n_samples - 1 steps).

    Returns
    -------
    ndarray, shape (N, n_samples, d)
    """
    x = np.array(x0, dtype=float)
    dt = np.broadcast_to(np.asarray(dt_s, dtype=float), (x.shape[0],))[:, None]
    out = np.empty((x.shape[0], n_samples, x.shape[1]))
    out[:, 0] = x
    for k in range(1, n_samples):
        x = rk4_step(field, x, dt)
        out[:, k] = x
    return out


def reproduce(model, trajectories, stride: int = 1, field=None) -> list:
    """Reproductions from each demo's first point with that demo's time step and sample count.

    With ``stride = s`` each takes RK4 steps of s demo time steps and has as many samples as
    ``demo.x[::s]``. `field` is ``model.velocity`` unless given (e.g. ``model.batch_velocity``).
    Returns a list of (K_n, d) arrays, one per demonstration.
    """
    lengths = [len(tr.t_s[::stride]) for tr in trajectories]
    x0 = np.stack([tr.x[0] for tr in trajectories])
    dts = np.array([stride * tr.dt_s for tr in trajectories])
    paths = rollout(model.velocity if field is None else field, x0, dts, max(lengths))
    return [paths[i, :k] for i, k in enumerate(lengths)]
