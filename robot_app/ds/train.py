"""Fitting a `LyapunovDS` to demonstrations: normalisation, AdamW, early stopping, CSV log."""

import csv
import math
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from robot_app.ds import config as cfgmod
from robot_app.ds.data import check_same_dim, common_goal
from robot_app.ds.model import LyapunovDS, LyapunovNet

MIN_IMPROVEMENT = 0.005    # early stopping: relative validation improvement that resets patience
VALIDATION_POINTS = 1000   # with stride 1, validate on this many of the training points
MAX_RECOVERIES = 5         # non-finite losses survived (each halves the learning rate) before stopping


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


def remaining_arc_length(x: np.ndarray) -> np.ndarray:
    """Path length from each sample of a path (K, d) to its end, (K,)."""
    step = np.linalg.norm(np.diff(x, axis=0), axis=1)
    return np.concatenate([np.cumsum(step[::-1])[::-1], [0.0]])


def split_points(trajectories, norm: Normalisation, stride: int):
    """Normalised training and validation points: every stride-th sample, offset by stride // 2.

    Returns
    -------
    (x_train, v_train, s_train, x_val, v_val) : ndarrays
        Positions and velocities (M, d); ``s_train`` (M,) the remaining path length of each
        training point (normalised units), the target of the warm-up of g.
    """
    per_demo = []
    for tr in trajectories:
        x = (tr.x - norm.goal) / norm.scale
        per_demo.append((x, tr.x_dot / norm.scale, remaining_arc_length(x)))

    def take(offset):
        return [np.concatenate([d[i][offset::stride] for d in per_demo]) for i in range(3)]

    x_tr, v_tr, s_tr = take(0)
    if stride > 1:
        x_va, v_va, _ = take(stride // 2)
    else:  # all points train; validate on a fixed spread-out subset of them
        keep = np.linspace(0, len(x_tr) - 1, min(len(x_tr), VALIDATION_POINTS)).astype(int)
        x_va, v_va = x_tr[keep], v_tr[keep]
    return x_tr, v_tr, s_tr, x_va, v_va


def warm_up_energy(net, x, s, tc: cfgmod.TrainConfig) -> float:
    """Fit g alone so that |g(x)| follows the demos' remaining path length ``s``.

    A Lyapunov candidate that the demonstrations already descend (as in CLF-DM's first step)
    is a far better start for the velocity fit than a random g. Returns the final loss.
    """
    params = list(net.m1.parameters()) + list(net.m2.parameters())
    opt = torch.optim.AdamW(params, lr=tc.lr, weight_decay=tc.weight_decay)
    loss = torch.zeros(())
    for _ in range(tc.warmup_iterations):
        opt.zero_grad(set_to_none=True)
        y, _ = net.transform(x, jacobian=False)
        loss = torch.mean((torch.sqrt(torch.sum(y * y, dim=1) + 1e-12) - s) ** 2)
        loss.backward()
        opt.step()
    return float(loss.detach())


def learning_rate(tc: cfgmod.TrainConfig, it: int) -> float:
    """Learning rate at iteration `it` (0-based)."""
    if tc.schedule == "cosine":
        return tc.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * it / tc.iterations)))
    if tc.schedule == "exponential":
        return tc.lr * tc.lr_decay ** (it // tc.decay_every)
    return tc.lr


def sample_weights(v: np.ndarray, tc: cfgmod.TrainConfig) -> np.ndarray:
    """Per-sample loss weights (M,), mean 1: slow samples count more when ``relative_weight > 0``.

    Timing drift of a reproduction grows with the *relative* speed error, which the plain
    velocity MSE (paper eq. 3) neglects where the demos are slow (their starts and ends).
    """
    speed_sq = np.sum(v * v, axis=1)
    vbar_sq = np.mean(speed_sq)
    w = 1.0 + tc.relative_weight * vbar_sq / (speed_sq + tc.speed_floor**2 * vbar_sq)
    return w / np.mean(w)


def _velocity_loss(net, x, v, w=None) -> torch.Tensor:
    err = torch.sum((net(x) - v) ** 2, dim=1)
    return torch.mean(err if w is None else w * err)


def _training_loss(net, x, v, w, tc: cfgmod.TrainConfig) -> torch.Tensor:
    """Weighted velocity MSE, plus (``consistency_weight``) a hinge on demos that climb V.

    The hinge ``ReLU(V_dot_demo / y^T y + beta)^2``, with ``V_dot_demo = y^T (dy/dx) x_dot_demo``,
    asks g for a Lyapunov function the demonstrations themselves descend at the rate the
    dynamics guarantee; where they do not, eq. (13)'s projection would cut their velocity.
    """
    x_dot, y, jac = net.field(x)
    loss = torch.mean(w * torch.sum((x_dot - v) ** 2, dim=1))
    if tc.consistency_weight:
        yy = torch.sum(y * y, dim=1).clamp_min(1e-12)
        demo_rate = torch.sum(y * (jac @ v[:, :, None])[:, :, 0], dim=1) / yy
        loss = loss + tc.consistency_weight * torch.mean(torch.relu(demo_rate + net.decay_rate(x)) ** 2)
    return loss


def train(trajectories, preset: cfgmod.Preset, units: str, log_path=None, progress: bool = True,
          provenance=None) -> LyapunovDS:
    """Fit the DS of `preset` to demonstrations.

    Parameters
    ----------
    trajectories : list of Trajectory
        Demonstrations in physical units, sharing one goal (the mean of their last points).
    preset : Preset
        Model and training configuration; ``preset.model.dim`` is set from the data.
    units : str
        Length unit of the data ("mm", "m"), stored with the model.
    log_path : path, optional
        Where to write the CSV training log (iteration, losses, learning rate, seconds).
    progress : bool
        Show a progress bar with the loss on stderr.

    Returns
    -------
    LyapunovDS
        The model with the best validation loss; its ``training`` dict summarises the run.
    """
    mc = cfgmod.from_dict(cfgmod.ModelConfig, {**cfgmod.to_dict(preset.model), "dim": check_same_dim(trajectories)})
    tc = preset.train
    dtype = getattr(torch, tc.dtype)
    norm = fit_normalisation(trajectories)
    x_tr, v_tr, s_tr, x_va, v_va = split_points(trajectories, norm, tc.stride)
    w_tr = torch.tensor(sample_weights(v_tr, tc), dtype=dtype)
    x_tr, v_tr, s_tr, x_va, v_va = (torch.tensor(a, dtype=dtype) for a in (x_tr, v_tr, s_tr, x_va, v_va))

    torch.manual_seed(tc.seed)
    gen = torch.Generator().manual_seed(tc.seed)
    net = LyapunovNet(mc).to(dtype)
    start = time.perf_counter()
    warmup_loss = warm_up_energy(net, x_tr, s_tr, tc) if tc.warmup_iterations else None
    opt = torch.optim.AdamW(net.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)

    rows = []
    best = (math.inf, _snapshot(net), 0)  # (validation loss, state, iteration)
    lr_scale, recoveries, skipped = 1.0, 0, 0
    bar = tqdm(range(tc.iterations), desc="training", unit="it", file=sys.stderr, disable=not progress,
               leave=False, dynamic_ncols=True)
    it = 0
    for it in bar:
        for group in opt.param_groups:
            group["lr"] = lr_scale * learning_rate(tc, it)
        if tc.batch_size:
            idx = torch.randint(0, len(x_tr), (tc.batch_size,), generator=gen)
            xb, vb, wb = x_tr[idx], v_tr[idx], w_tr[idx]
        else:
            xb, vb, wb = x_tr, v_tr, w_tr
        opt.zero_grad(set_to_none=True)
        loss = _training_loss(net, xb, vb, wb, tc)
        if not torch.isfinite(loss):
            # Diverged: go back to the best state with a fresh optimiser and half the step.
            recoveries += 1
            if recoveries > MAX_RECOVERIES:
                break
            net.load_state_dict(best[1])
            opt = torch.optim.AdamW(net.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
            lr_scale *= 0.5
            continue
        loss.backward()
        if not torch.isfinite(torch.nn.utils.clip_grad_norm_(net.parameters(), tc.grad_clip)):
            skipped += 1  # a non-finite gradient from a finite loss: skip this step
            continue
        opt.step()
        if (it + 1) % tc.eval_every == 0 or it + 1 == tc.iterations:
            with torch.no_grad():
                val = float(_velocity_loss(net, x_va, v_va))
            rows.append((it + 1, float(loss.detach()), val, lr_scale * learning_rate(tc, it), time.perf_counter() - start))
            bar.set_postfix(loss=f"{float(loss.detach()):.3e}", val=f"{val:.3e}")
            if val < best[0] * (1 - MIN_IMPROVEMENT):
                best = (val, _snapshot(net), it + 1)
            if it + 1 >= tc.min_iterations and it + 1 - best[2] >= tc.patience:
                break
    bar.close()
    seconds = time.perf_counter() - start
    net.load_state_dict(best[1])
    net = net.double()
    if log_path is not None:
        _write_log(log_path, rows)

    # Losses in physical units: RMS velocity error on the validation points.
    with torch.no_grad():
        rms_val = math.sqrt(float(_velocity_loss(net, x_va.double(), v_va.double()))) * float(norm.scale[0])
    summary = {
        "seconds": seconds,
        "iterations": it + 1,
        "best_iteration": best[2],
        "stopped_early": it + 1 < tc.iterations,
        "warmup_loss": warmup_loss,
        "divergence_recoveries": recoveries,
        "skipped_steps": skipped,
        "val_rms_velocity": rms_val,
        "train_points": int(len(x_tr)),
        "demos": len(trajectories),
        "train_config": cfgmod.to_dict(tc),
        "description": preset.description,
    }
    return LyapunovDS(net, norm.goal, norm.scale, units, training=summary, provenance=provenance)


def _snapshot(net) -> dict:
    return {k: t.detach().clone() for k, t in net.state_dict().items()}


def _write_log(path, rows) -> None:
    from robot_app.io.atomic import write_bytes_atomic
    import io

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["iteration", "train_loss", "val_loss", "lr", "seconds"])
    w.writerows(rows)
    write_bytes_atomic(path, buf.getvalue().encode())
