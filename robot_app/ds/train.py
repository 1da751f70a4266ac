"""Fitting a `LyapunovDS` to demonstrations: normalisation, phases, AdamW, early stopping, CSV log.

Training runs up to four phases, each an AdamW loop with its own learning-rate schedule,
early stopping on held-out demo samples, gradient clipping and recovery from divergence:

1. ``energy`` (``warmup_iterations``): g alone, so that |g(x)| follows each demo's remaining
   path length. V = 1/2 |g|^2 then decreases along the demonstrations (as CLF-DM's first step
   asks of its Lyapunov function), and g stays invertible by construction.
2. ``dynamics`` (``iterations``): with ``freeze_g``, n alone on the velocity loss (paper eq. 3),
   with y and (dy/dx)^-1 computed once at the training samples. For an invertible g this loses
   no expressiveness (any field x_dot = f(x) is y_dot = (dy/dx) f in y) and makes each step
   a small MLP pass. The fit also sees samples scattered around the demos whose velocities pull
   back onto them (``tube_width``, ``tube_gain``), and samples of the open space away from the
   demos whose velocities head for the goal (``open_samples``). Without ``freeze_g`` (the paper's setting,
   or the y_dot = -y ablation that has no n) all parameters train jointly on the velocity loss.
3. ``rollout`` (``rollout_iterations``, after a frozen-g phase 2): n alone on the velocity loss
   plus a multiple-shooting loss in y-space (`YRollout`), at ``finetune_lr``.
4. ``finetune`` (``finetune_iterations``): everything jointly at ``finetune_lr``.

With ``time_scaling`` every demo is first retimed to the demos' mean duration. With
``select_by="reproduction"`` phase 2 validates on the demos reproduced in y-space from their
first samples (`YReproduction`) instead of the held-out velocity loss.

With ``candidates = K > 1`` the whole fit runs K times with different seeds, side by side in
K processes, and the one that reproduces the demos best is kept (`robot_app.ds.candidates`).

While a phase trains g, its Lipschitz layers use power-iteration estimates of their spectral
norms (`robot_app.ds.nets.power_iteration`), exact again at the phase's end. The frozen-g
dynamics phase may use full-batch L-BFGS instead of AdamW (``dynamics_optimizer``; the
``fast`` preset).
"""

import csv
import io
import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from robot_app.ds import config as cfgmod
from robot_app.ds.candidates import candidate_seeds, reproduction_error, side_by_side
from robot_app.ds.data import Trajectory, check_same_dim, common_goal
from robot_app.ds.fastpath import NumpyField
from robot_app.ds.model import LyapunovDS, LyapunovNet
from robot_app.ds.nets import exact_spectral_norms, power_iteration
from robot_app.ds.optim import FlatAdamW, flat_gradient
from robot_app.ds.rollout import rk4_step, rollout
from robot_app.io.atomic import write_bytes_atomic
from robot_app.progress import progress_bar

MIN_IMPROVEMENT = 0.005    # early stopping: a state becomes the best (kept, patience reset) only by improving on it by this fraction
VALIDATION_POINTS = 1000   # with stride 1, validate on this many of the training points
MAX_RECOVERIES = 5         # non-finite losses survived (each halves the learning rate) before stopping
LBFGS_HISTORY = 20         # L-BFGS: curvature pairs kept
OPEN_DRAWS = 4             # open-space samples: candidate points drawn per sample wanted (most fall clear of the demos)
LOG_HEADER = ["phase", "iteration", "train_loss", "val_loss", "lr", "seconds"]


@dataclass
class Normalisation:
    """``x_n = (x - goal) / scale``, ``x_dot_n = x_dot / scale`` (isotropic: one scale for all axes)."""

    goal: np.ndarray   # (d,) physical units
    scale: np.ndarray  # (d,) physical units per normalised unit


def fit_normalisation(trajectories) -> Normalisation:
    """Shift the common goal to the origin and scale the largest coordinate to 1.

    One scale for all axes keeps angles and speeds' directions (the field lives on a board).
    """
    goal = common_goal(trajectories)
    extent = max(float(np.max(np.abs(tr.x - goal))) for tr in trajectories)
    scale = np.full(goal.shape, extent if extent > 0 else 1.0)
    return Normalisation(goal, scale)


def retimed_to_mean_duration(trajectories) -> list:
    """Each demo retimed to the demos' mean duration: same path, velocities times duration / mean."""
    durations = [tr.t_s[-1] - tr.t_s[0] for tr in trajectories]
    mean = float(np.mean(durations))
    return [Trajectory(tr.t_s[0] + (tr.t_s - tr.t_s[0]) * mean / d, tr.x, tr.x_dot * d / mean)
            for tr, d in zip(trajectories, durations)]


def remaining_arc_length(x: np.ndarray) -> np.ndarray:
    """Path length from each sample of a path (K, d) to its end, (K,)."""
    step = np.linalg.norm(np.diff(x, axis=0), axis=1)
    return np.concatenate([np.cumsum(step[::-1])[::-1], [0.0]])


@dataclass
class Samples:
    """Normalised demo samples: positions x (M, d), velocities v (M, d), remaining path s (M,)."""

    x: torch.Tensor
    v: torch.Tensor
    s: torch.Tensor


def split_samples(trajectories, norm: Normalisation, stride: int, dtype=torch.float64):
    """Training samples (every stride-th) and validation samples (offset by stride // 2).

    With stride 1 every sample trains and a fixed spread-out subset of them validates.
    """
    per_demo = []
    for tr in trajectories:
        x = (tr.x - norm.goal) / norm.scale
        per_demo.append((x, tr.x_dot / norm.scale, remaining_arc_length(x)))

    def take(offset, keep=None):
        arrays = [np.concatenate([d[i][offset::stride] for d in per_demo]) for i in range(3)]
        if keep is not None:
            arrays = [a[keep] for a in arrays]
        return Samples(*(torch.tensor(a, dtype=dtype) for a in arrays))

    train_set = take(0)
    if stride > 1:
        return train_set, take(stride // 2)
    n = len(train_set.x)
    return train_set, take(0, np.linspace(0, n - 1, min(n, VALIDATION_POINTS)).astype(int))


def learning_rate(tc: cfgmod.TrainConfig, lr0: float, it: int, iterations: int) -> float:
    """Learning rate at iteration `it` (0-based) of a phase of `iterations` starting at `lr0`."""
    if tc.schedule == "cosine":
        return lr0 * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * it / iterations)))
    if tc.schedule == "exponential":
        return lr0 * tc.lr_decay ** (it // tc.decay_every)
    return lr0


def _mse(pred, target) -> torch.Tensor:
    return torch.mean(torch.sum((pred - target) ** 2, dim=1))


def velocity_loss(net, data: Samples) -> torch.Tensor:
    """Paper eq. (3): mean squared velocity error over the samples."""
    return _mse(net(data.x), data.v)


def energy_loss(net, data: Samples) -> torch.Tensor:
    """Mean squared difference between |g(x)| and the remaining path length."""
    y, _ = net.transform(data.x, jacobian=False)
    return torch.mean((torch.sqrt(torch.sum(y * y, dim=1) + 1e-12) - data.s) ** 2)


def demo_disagreement(trajectories, norm: Normalisation, stride: int) -> np.ndarray:
    """For each training sample (the order of `split_samples`), the distance to the nearest sample
    of any other demo, normalised units (M,): large where the demos disagree, 0 with one demo."""
    from scipy.spatial import cKDTree

    per_demo = [(tr.x - norm.goal) / norm.scale for tr in trajectories]
    out = []
    for i, x in enumerate(per_demo):
        others = [o for j, o in enumerate(per_demo) if j != i]
        if not others:
            out.append(np.zeros(len(x[::stride])))
            continue
        out.append(cKDTree(np.concatenate(others)).query(x[::stride])[0])
    return np.concatenate(out)


def tube_samples(data: Samples, tc: cfgmod.TrainConfig, disagreement=None) -> Samples:
    """Samples scattered around the demos whose velocity pulls back onto them.

    ``x' = x + delta`` with ``delta ~ N(0, (tube_width)^2)`` (normalised units) and
    ``v' = v - tube_gain * delta``: the demos become a funnel, so a reproduction that starts
    at a demo's edge or drifts off it returns instead of taking another branch of the field.
    With ``tube_focus_copies = k > 0`` and the `demo_disagreement` of each sample, k times as
    many further samples are scattered the same way around samples drawn with probability
    proportional to their disagreement: a denser funnel where the demos part.
    """
    gen = torch.Generator().manual_seed(tc.seed + 1)
    scattered = _scatter(data, torch.arange(len(data.x)).repeat(tc.tube_copies), tc, gen)
    if tc.tube_focus_copies and disagreement is not None and float(np.sum(disagreement)) > 0:
        weights = torch.tensor(disagreement, dtype=torch.float64)
        idx = torch.multinomial(weights, tc.tube_focus_copies * len(data.x), replacement=True, generator=gen)
        scattered = _concat(scattered, _scatter(data, idx, tc, gen))
    return scattered


def open_space_samples(tc: cfgmod.TrainConfig, demos: Samples, dtype) -> Samples:
    """Up to `open_samples` points uniform over the box away from the demos, velocity -open_rate x.

    Points are drawn uniformly in ``[-open_extent, open_extent]^d`` (normalised units, the goal
    at the origin) and kept, in draw order, if no demo sample lies within `open_clearance`.
    Without them n is unconstrained off the demos, and a reproduction that leaves the funnel
    meets whatever the network extrapolates there (often a branch of the field that returns by
    a detour, or the slowest decay eq. (13) allows).
    """
    from scipy.spatial import cKDTree

    gen = torch.Generator().manual_seed(tc.seed + 3)
    x = tc.open_extent * (2 * torch.rand((OPEN_DRAWS * tc.open_samples, demos.x.shape[1]), generator=gen, dtype=dtype) - 1)
    dist = cKDTree(demos.x.double().numpy()).query(x.double().numpy())[0]
    x = x[torch.from_numpy(np.flatnonzero(dist >= tc.open_clearance)[: tc.open_samples])]
    return Samples(x, -tc.open_rate * x, torch.linalg.norm(x, dim=1))


def _scatter(data: Samples, idx, tc: cfgmod.TrainConfig, gen) -> Samples:
    """Samples idx of data moved by N(0, tube_width^2), their velocity pulled back at tube_gain."""
    delta = tc.tube_width * torch.randn((len(idx), data.x.shape[1]), generator=gen, dtype=data.x.dtype)
    return Samples(data.x[idx] + delta, data.v[idx] - tc.tube_gain * delta, data.s[idx])


class FrozenG:
    """y and (dy/dx)^-1 at fixed samples, so that x_dot = J^-1 y_dot(y) costs one pass of n."""

    def __init__(self, net, data: Samples):
        with torch.no_grad():
            self.y, jac = net.transform(data.x)
            self.jac_inv = torch.linalg.inv(jac)
        self.v = data.v

    def loss(self, net, idx=None) -> torch.Tensor:
        y, jac_inv, v = ((a if idx is None else a[idx]) for a in (self.y, self.jac_inv, self.v))
        x_dot = (jac_inv @ net.y_dot(y)[:, :, None])[:, :, 0]
        return _mse(x_dot, v)


class YRollout:
    """Multiple shooting in y-space: short RK4 windows of y_dot from demo points, against the demo.

    With g frozen, the demos map once to y_k = g(x_k). A window starts at every `stride`-th
    sample of a demo and takes `rollout_steps` RK4 steps of `rollout_step_samples` samples (that
    demo's time step; 0: `stride`); the loss is the mean squared distance between the window's states and the demo's
    y at the same samples, divided by the squared window duration (so it reads as a squared
    velocity, like the velocity loss). Each step costs four passes of n and nothing of g.
    """

    def __init__(self, net, trajectories, norm: Normalisation, tc: cfgmod.TrainConfig, dtype):
        step = tc.rollout_step_samples or tc.stride
        span = step * tc.rollout_steps
        starts, targets, dts = [], [], []
        with torch.no_grad():
            for tr in trajectories:
                if len(tr.x) <= span:
                    continue
                x = torch.tensor((tr.x - norm.goal) / norm.scale, dtype=dtype)
                y = net.transform(x, jacobian=False)[0]
                k0 = torch.arange(0, len(tr.x) - span, tc.stride)
                starts.append(y[k0])
                targets.append(torch.stack([y[k0 + h * step] for h in range(1, tc.rollout_steps + 1)], dim=1))
                dts.append(torch.full((len(k0), 1), step * float(tr.dt_s), dtype=dtype))
        self.empty = not starts
        if not self.empty:
            self.y0, self.targets, self.dt = torch.cat(starts), torch.cat(targets), torch.cat(dts)

    def loss(self, net) -> torch.Tensor:
        """Mean over windows and steps of |y_window - y_demo|^2 / window duration^2."""
        y, err = self.y0, 0.0
        for h in range(self.targets.shape[1]):
            y = rk4_step(net.y_dot, y, self.dt)
            err = err + torch.sum((y - self.targets[:, h]) ** 2, dim=1)
        duration = self.dt[:, 0] * self.targets.shape[1]
        return torch.mean(err / self.targets.shape[1] / duration ** 2)


class YReproduction:
    """The demos reproduced in y-space from their first samples, against the demos at the same times.

    With g frozen, y(t) = g(x(t)) exactly when x follows the field, so a reproduction can be
    integrated in y with passes of n alone (NumPy, float64: at 7 states torch's per-call cost
    would dominate). Every demo's y = g(x) is computed once; the reproduction takes RK4 steps
    of `stride` samples of that demo's time step, and `error` is the mean over demos and steps
    of |y_reproduced - y_demo| (normalised units): the time-indexed error that SEA measures,
    in y rather than x.
    """

    def __init__(self, net, trajectories, norm: Normalisation, stride: int, dtype):
        steps = [(len(tr.x) - 1) // stride for tr in trajectories]
        self.targets = np.zeros((len(trajectories), max(steps) + 1, norm.goal.shape[0]))
        self.mask = np.zeros((len(trajectories), max(steps) + 1))
        with torch.no_grad():
            for i, tr in enumerate(trajectories):
                x = torch.tensor((tr.x[::stride][: steps[i] + 1] - norm.goal) / norm.scale, dtype=dtype)
                self.targets[i, : steps[i] + 1] = net.transform(x, jacobian=False)[0].double().numpy()
                self.mask[i, : steps[i] + 1] = 1.0
        self.dt = np.array([stride * tr.dt_s for tr in trajectories])

    def error(self, net) -> float:
        """Mean distance between the reproductions and the demos at the same samples."""
        paths = rollout(NumpyField.from_net(net).y_dot, self.targets[:, 0], self.dt, self.targets.shape[1])
        dist = np.linalg.norm(paths - self.targets, axis=2)
        return float(np.sum(self.mask[:, 1:] * dist[:, 1:]) / np.sum(self.mask[:, 1:]))


def _optimise(net, params, batch_loss, val_loss, n_points: int, iterations: int, lr0: float,
              tc: cfgmod.TrainConfig, phase: str, log: list, bar, start: float, trains_g: bool) -> dict:
    """One AdamW phase with early stopping on `val_loss()`; leaves `net` at its best state.

    `batch_loss(idx)` gives the loss on training samples idx (None: all of them). When the
    phase `trains_g`, its bounded layers estimate their spectral norms by power iteration
    (one step per iteration) and return to exact norms at the end.
    """
    params = list(params)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    gen = torch.Generator().manual_seed(tc.seed)
    opt = _adamw(params, lr0, tc)
    best = (math.inf, _snapshot(net), 0)  # (validation loss, state, iteration)
    lr_scale, recoveries, skipped, it = 1.0, 0, 0, 0
    for it in range(1, iterations + 1):
        bar.update(1)
        lr = lr_scale * learning_rate(tc, lr0, it - 1, iterations)
        opt.lr = lr
        idx = torch.randint(0, n_points, (tc.batch_size,), generator=gen) if tc.batch_size else None
        if trains_g:
            power_iteration(net)
        net.zero_grad(set_to_none=True)
        loss = batch_loss(idx)
        if not torch.isfinite(loss):
            # Diverged: back to the best state with a fresh optimiser and half the step.
            recoveries += 1
            if recoveries > MAX_RECOVERIES:
                break
            net.load_state_dict(best[1])
            opt = _adamw(params, lr0, tc)
            lr_scale *= 0.5
            continue
        loss.backward()
        if not opt.step(flat_gradient(params), tc.grad_clip):
            skipped += 1  # a non-finite gradient from a finite loss: skip this step
            continue
        if it % tc.eval_every == 0 or it == iterations:
            with torch.no_grad():
                val = float(val_loss())
            log.append((phase, it, float(loss.detach()), val, lr, time.perf_counter() - start))
            bar.set_postfix(loss=f"{float(loss.detach()):.3e}", val=f"{val:.3e}")
            if val < best[0] * (1 - MIN_IMPROVEMENT):
                best = (val, _snapshot(net), it)
            if it >= min(tc.min_iterations, iterations) and it - best[2] >= tc.patience:
                break
    bar.update(iterations - it)
    net.load_state_dict(best[1])
    exact_spectral_norms(net)
    return {"iterations": it, "best_iteration": best[2], "best_val_loss": best[0],
            "stopped_early": it < iterations, "divergence_recoveries": recoveries, "skipped_steps": skipped,
            "seconds": time.perf_counter() - wall0, "cpu_seconds": time.process_time() - cpu0}


def _adamw(params, lr0: float, tc: cfgmod.TrainConfig) -> FlatAdamW:
    """AdamW on one flat vector of the phase's parameters (`robot_app.ds.optim`)."""
    return FlatAdamW(params, lr0, tc.weight_decay)


def _lbfgs(net, params, batch_loss, val_loss, iterations: int, tc: cfgmod.TrainConfig, phase: str, log: list,
           bar, start: float) -> dict:
    """One full-batch L-BFGS phase (strong-Wolfe line search); leaves `net` at its best state.

    Runs `iterations` evaluations of loss and gradient (its unit of cost) in rounds of
    `eval_every`, validating after each round with the same early stopping as `_optimise`.
    A non-finite loss restores the best state and restarts the optimiser. Used for the
    frozen-g dynamics phase, whose parameters (n's) carry no spectral-norm estimate.
    """
    params = list(params)
    wall0, cpu0 = time.perf_counter(), time.process_time()

    def fresh():
        return torch.optim.LBFGS(params, lr=1.0, max_iter=tc.eval_every, max_eval=tc.eval_every,
                                 history_size=LBFGS_HISTORY, line_search_fn="strong_wolfe",
                                 tolerance_grad=0.0, tolerance_change=0.0)

    evaluations = [0]

    def closure():
        evaluations[0] += 1
        opt.zero_grad(set_to_none=True)
        loss = batch_loss(None)
        if torch.isfinite(loss):
            loss.backward()
        return loss

    opt = fresh()
    best = (math.inf, _snapshot(net), 0)  # (validation loss, state, evaluation)
    recoveries, it = 0, 0
    while it < iterations:
        for group in opt.param_groups:  # the last round stops at `iterations`
            group["max_iter"] = group["max_eval"] = min(tc.eval_every, iterations - it)
        loss = float(opt.step(closure).detach())
        bar.update(evaluations[0] - it)
        done_in_round, it = evaluations[0] - it, evaluations[0]
        with torch.no_grad():
            val = float(val_loss())
        if not (math.isfinite(loss) and math.isfinite(val)):
            recoveries += 1
            net.load_state_dict(best[1])
            if recoveries > MAX_RECOVERIES:
                break
            opt = fresh()
            continue
        log.append((phase, it, loss, val, 1.0, time.perf_counter() - start))
        bar.set_postfix(loss=f"{loss:.3e}", val=f"{val:.3e}")
        if val < best[0] * (1 - MIN_IMPROVEMENT):
            best = (val, _snapshot(net), it)
        if done_in_round < 2 or (it >= min(tc.min_iterations, iterations) and it - best[2] >= tc.patience):
            break  # converged (no descent direction left) or no recent improvement
    bar.update(max(0, iterations - it))
    net.load_state_dict(best[1])
    return {"iterations": it, "best_iteration": best[2], "best_val_loss": best[0],
            "stopped_early": it < iterations, "divergence_recoveries": recoveries, "skipped_steps": 0,
            "seconds": time.perf_counter() - wall0, "cpu_seconds": time.process_time() - cpu0}


def train(trajectories, preset: cfgmod.Preset, units: str, log_path=None, progress: bool = True,
          provenance=None, on_progress=None, check=None) -> LyapunovDS:
    """Fit the DS of `preset` to demonstrations.

    With ``preset.train.candidates = K > 1``, K fits with the seeds of
    `robot_app.ds.candidates.candidate_seeds` run side by side (one process each), and the one
    whose reproductions of the demos are closest to them is kept (``training["candidates"]``
    lists each one's seed and score); the progress bar and `on_progress` follow the first.

    Parameters
    ----------
    trajectories : list of Trajectory
        Demonstrations in physical units, sharing one goal (the mean of their last points).
    preset : Preset
        Model and training configuration; ``preset.model.dim`` is set from the data.
    units : str
        Length unit of the data ("mm", "m"), stored with the model.
    log_path : path, optional
        Where to write the CSV training log (phase, iteration, losses, learning rate, seconds).
    progress : bool
        Show a progress bar with the phase and loss on stderr.
    on_progress : callable, optional
        Called with every row of the training log as it is made: ``(phase, iteration,
        training loss, validation loss, learning rate, seconds)`` (a live view of training).
    check : callable, optional
        ``check(model) -> certificate dict`` (with ``passed``), run on every candidate in its
        own process and kept as its ``certificate``; a candidate that passes is kept before
        any that does not, whatever their scores.

    Returns
    -------
    LyapunovDS
        The model at the best validation loss of each phase; ``training`` summarises the run.
    """
    count = preset.train.candidates
    seeds = candidate_seeds(preset.train.seed, count)
    fits = side_by_side(_candidate, [(trajectories, _with_seed(preset, s), units, k == 0 and progress,
                                      on_progress if k == 0 else None, check, count > 1)
                                     for k, s in enumerate(seeds)])
    # Certified first, then the least reproduction error; the first of equals.
    model, log, _ = min(fits, key=lambda fit: (not (fit[0].certificate or {"passed": True})["passed"], fit[2]))
    model.training["train_config"] = cfgmod.to_dict(preset.train)
    if count > 1:
        model.training["candidates"] = [{"seed": s, "reproduction_dtw": score, "seconds": m.training["seconds"],
                                         "kept": m is model} for s, (m, _, score) in zip(seeds, fits)]
    model.provenance = dict(provenance or {})
    if log_path is not None:
        write_log(log_path, log)
    return model


def _with_seed(preset: cfgmod.Preset, seed: int) -> cfgmod.Preset:
    """A copy of `preset` that fits one candidate with `seed`."""
    train_cfg = cfgmod.from_dict(cfgmod.TrainConfig, {**cfgmod.to_dict(preset.train), "seed": seed, "candidates": 1})
    return cfgmod.Preset(preset.model, train_cfg, preset.description, preset.learn_budget_s)


def _candidate(trajectories, preset: cfgmod.Preset, units: str, progress: bool, on_progress, check, scored: bool):
    """One fit: (model with its certificate if `check`, training-log rows, `reproduction_error` or 0 if not `scored`)."""
    model, log = _fit(trajectories, preset, units, progress, on_progress)
    if check is not None:
        model.certificate = check(model)
    return model, list(log), reproduction_error(model, trajectories) if scored else 0.0


def _fit(trajectories, preset: cfgmod.Preset, units: str, progress: bool, on_progress):
    """One fit with ``preset.train.seed``: (model, training-log rows)."""
    mc = cfgmod.from_dict(cfgmod.ModelConfig, {**cfgmod.to_dict(preset.model), "dim": check_same_dim(trajectories)})
    tc = preset.train
    dtype = getattr(torch, tc.dtype)
    norm = fit_normalisation(trajectories)
    if tc.time_scaling:
        trajectories = retimed_to_mean_duration(trajectories)
    train_set, val_set = split_samples(trajectories, norm, tc.stride, dtype)

    torch.manual_seed(tc.seed)
    net = LyapunovNet(mc).to(dtype)
    frozen = tc.freeze_g and net.n is not None
    plan = [("energy", tc.warmup_iterations), ("dynamics" if frozen else "joint", tc.iterations),
            ("rollout", tc.rollout_iterations if frozen else 0), ("finetune", tc.finetune_iterations if frozen else 0)]
    log, phases = ProgressLog(on_progress), {}
    start = time.perf_counter()
    for phase, iterations in plan:
        if iterations == 0:
            continue
        fit_set = train_set
        if phase == "energy":
            args = (list(net.m1.parameters()) + list(net.m2.parameters()),
                    lambda idx: energy_loss(net, _subset(train_set, idx)),
                    lambda: energy_loss(net, val_set), tc.energy_lr)
        elif phase == "dynamics":
            if tc.tube_width > 0:
                spread = demo_disagreement(trajectories, norm, tc.stride) if tc.tube_focus_copies else None
                fit_set = _concat(train_set, tube_samples(train_set, tc, spread))
            if tc.open_samples:
                fit_set = _concat(fit_set, open_space_samples(tc, train_set, dtype))
            fit, check, dynamics_set = FrozenG(net, fit_set), FrozenG(net, val_set), fit_set
            if tc.select_by == "reproduction":
                select = YReproduction(net, trajectories, norm, tc.stride, dtype).error
            else:
                select = check.loss
            args = (net.n.parameters(), lambda idx: fit.loss(net, idx), lambda: select(net), tc.lr)
        elif phase == "rollout":
            shooting, fit_set = YRollout(net, trajectories, norm, tc, dtype), dynamics_set
            if shooting.empty:
                continue
            # Validated on the held-out velocity loss plus the rollout loss of the training windows.
            args = (net.n.parameters(),
                    lambda idx: fit.loss(net, idx) + tc.rollout_weight * shooting.loss(net),
                    lambda: check.loss(net) + tc.rollout_weight * shooting.loss(net), tc.finetune_lr)
        else:
            lr0 = tc.finetune_lr if phase == "finetune" else tc.lr
            args = (net.parameters(), lambda idx: velocity_loss(net, _subset(train_set, idx)),
                    lambda: velocity_loss(net, val_set), lr0)
        params, batch_loss, val_loss, lr0 = args
        with progress_bar(iterations, f"train {phase}", "it", disable=not progress) as bar:
            if phase == "dynamics" and tc.dynamics_optimizer == "lbfgs":
                phases[phase] = _lbfgs(net, params, batch_loss, val_loss, iterations, tc, phase, log, bar, start)
            else:
                phases[phase] = _optimise(net, params, batch_loss, val_loss, len(fit_set.x), iterations, lr0, tc,
                                          phase, log, bar, start, trains_g=phase not in ("dynamics", "rollout"))
    seconds = time.perf_counter() - start
    net = net.double()

    with torch.no_grad():  # RMS velocity error on the validation samples, physical units
        val64 = Samples(val_set.x.double(), val_set.v.double(), val_set.s.double())
        rms_val = math.sqrt(float(velocity_loss(net, val64))) * float(norm.scale[0])
    summary = {
        "seconds": seconds,
        "phases": phases,
        "iterations": sum(p["iterations"] for p in phases.values()),
        "val_rms_velocity": rms_val,
        "train_points": len(train_set.x),
        "demos": len(trajectories),
        "train_config": cfgmod.to_dict(tc),
        "description": preset.description,
    }
    return LyapunovDS(net, norm.goal, norm.scale, units, training=summary), log


class ProgressLog(list):
    """The training log's rows; each appended row is also handed to `on_progress` (if given)."""

    def __init__(self, on_progress=None):
        super().__init__()
        self.on_progress = on_progress

    def append(self, row) -> None:
        super().append(row)
        if self.on_progress is not None:
            self.on_progress(row)


def _concat(a: Samples, b: Samples) -> Samples:
    return Samples(torch.cat([a.x, b.x]), torch.cat([a.v, b.v]), torch.cat([a.s, b.s]))


def _subset(data: Samples, idx) -> Samples:
    return data if idx is None else Samples(data.x[idx], data.v[idx], data.s[idx])


def _snapshot(net) -> dict:
    return {k: t.detach().clone() for k, t in net.state_dict().items()}


def write_log(path, rows) -> None:
    """The CSV training log, atomically."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(LOG_HEADER)
    w.writerows(rows)
    write_bytes_atomic(path, buf.getvalue().encode())
