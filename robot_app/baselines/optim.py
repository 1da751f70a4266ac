"""Smooth unconstrained minimisation for the baselines: scipy's L-BFGS-B with torch gradients.

Both baselines satisfy their constraints by construction (a parametrisation), so a plain
quasi-Newton method replaces the MATLAB code's ``fmincon`` interior-point solver.
"""

import functools
import time
from contextlib import contextmanager

import numpy as np
import torch
from scipy.optimize import minimize
from threadpoolctl import threadpool_limits

from robot_app.progress import progress_bar


@contextmanager
def single_thread():
    """Run torch and BLAS on one thread, then restore.

    The arrays here are tiny; with two OpenBLAS threads on a shared 2-core machine, scikit-learn's
    EM (scipy ``solve_triangular`` per component and iteration) took 12 ms per call instead of
    microseconds (measured: one SEDS fit of 600 samples 10.9 s -> 1.7 s).
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with threadpool_limits(limits=1):
            yield
    finally:
        torch.set_num_threads(before)


def on_one_thread(fn):
    """Decorator: run ``fn`` inside `single_thread`."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with single_thread():
            return fn(*args, **kwargs)

    return wrapper


def minimize_lbfgs(objective, theta0, *, max_iterations, tolerance, progress, desc):
    """Minimise ``objective(params) -> scalar tensor`` over a dict of parameter arrays.

    Parameters
    ----------
    objective : callable
        Takes a dict name -> float64 tensor (same shapes as ``theta0``) and returns a scalar
        tensor; gradients come from autograd.
    theta0 : dict of ndarray
        Initial parameters.
    max_iterations : int
        L-BFGS iterations at most.
    tolerance : float
        Stop when the relative objective decrease of an iteration is below this (scipy ``ftol``).
    progress : bool
        Show a tqdm bar on stderr with the objective.
    desc : str
        Label of the progress bar.

    Returns
    -------
    theta : dict of ndarray
        Optimised parameters.
    info : dict
        ``objective_initial``, ``objective``, ``iterations``, ``function_evaluations``,
        ``seconds``, ``message``.
    """
    names = list(theta0)
    shapes = [np.shape(theta0[n]) for n in names]
    sizes = [int(np.prod(s)) for s in shapes]
    offsets = np.cumsum([0] + sizes)

    def unpack(vector):
        return {n: vector[offsets[i]:offsets[i + 1]].reshape(shapes[i]) for i, n in enumerate(names)}

    def fun(v):
        t = torch.tensor(v, dtype=torch.float64, requires_grad=True)
        value = objective(unpack(t))
        value.backward()
        f = float(value.detach())
        grad = t.grad.numpy().copy()
        if not (np.isfinite(f) and np.all(np.isfinite(grad))):
            return np.inf, np.zeros_like(v)
        return f, grad

    v0 = np.concatenate([np.asarray(theta0[n], dtype=np.float64).ravel() for n in names])
    start = time.perf_counter()
    with progress_bar(max_iterations, desc, "it", disable=not progress) as bar:
        f0 = fun(v0)[0]

        def callback(intermediate_result):
            bar.update(1)
            bar.set_postfix(objective=f"{intermediate_result.fun:.5g}")

        result = minimize(fun, v0, jac=True, method="L-BFGS-B", callback=callback,
                          options={"maxiter": max_iterations, "ftol": tolerance, "gtol": 1e-12, "maxcor": 20})
    info = {
        "objective_initial": float(f0),
        "objective": float(result.fun),
        "iterations": int(result.nit),
        "function_evaluations": int(result.nfev),
        "seconds": time.perf_counter() - start,
        "message": str(result.message),
    }
    return unpack(result.x), info
