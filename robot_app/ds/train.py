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


def split_points(trajectories, norm: Normalisation, stride: int):
    """Normalised training and validation points: every stride-th sample, offset by stride // 2.

    Returns
    -------
    (x_train, v_train, x_val, v_val) : ndarrays, each (M, d)
    """
    def take(offset):
        xs = [(tr.x[offset::stride] - norm.goal) / norm.scale for tr in trajectories]
        vs = [tr.x_dot[offset::stride] / norm.scale for tr in trajectories]
        return np.concatenate(xs), np.concatenate(vs)

    x_tr, v_tr = take(0)
    if stride > 1:
        x_va, v_va = take(stride // 2)
    else:  # all points train; validate on a fixed spread-out subset of them
        keep = np.linspace(0, len(x_tr) - 1, min(len(x_tr), VALIDATION_POINTS)).astype(int)
        x_va, v_va = x_tr[keep], v_tr[keep]
    return x_tr, v_tr, x_va, v_va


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
    x_tr, v_tr, x_va, v_va = split_points(trajectories, norm, tc.stride)
    w_tr = torch.tensor(sample_weights(v_tr, tc), dtype=dtype)
    x_tr, v_tr, x_va, v_va = (torch.tensor(a, dtype=dtype) for a in (x_tr, v_tr, x_va, v_va))

    torch.manual_seed(tc.seed)
    gen = torch.Generator().manual_seed(tc.seed)
    net = LyapunovNet(mc).to(dtype)
    opt = torch.optim.AdamW(net.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)

    rows, best = [], (math.inf, None, 0)
    start = time.perf_counter()
    bar = tqdm(range(tc.iterations), desc="training", unit="it", file=sys.stderr, disable=not progress,
               leave=False, dynamic_ncols=True)
    it = 0
    for it in bar:
        for group in opt.param_groups:
            group["lr"] = learning_rate(tc, it)
        if tc.batch_size:
            idx = torch.randint(0, len(x_tr), (tc.batch_size,), generator=gen)
            xb, vb, wb = x_tr[idx], v_tr[idx], w_tr[idx]
        else:
            xb, vb, wb = x_tr, v_tr, w_tr
        opt.zero_grad(set_to_none=True)
        loss = _velocity_loss(net, xb, vb, wb)
        loss.backward()
        opt.step()
        if (it + 1) % tc.eval_every == 0 or it + 1 == tc.iterations:
            with torch.no_grad():
                val = float(_velocity_loss(net, x_va, v_va))
            rows.append((it + 1, float(loss.detach()), val, learning_rate(tc, it), time.perf_counter() - start))
            bar.set_postfix(loss=f"{float(loss.detach()):.3e}", val=f"{val:.3e}")
            if val < best[0] * (1 - MIN_IMPROVEMENT):
                best = (val, {k: t.detach().clone() for k, t in net.state_dict().items()}, it + 1)
            if it + 1 >= tc.min_iterations and it + 1 - best[2] >= tc.patience:
                break
    bar.close()
    seconds = time.perf_counter() - start
    if best[1] is not None:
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
        "val_rms_velocity": rms_val,
        "train_points": int(len(x_tr)),
        "demos": len(trajectories),
        "train_config": cfgmod.to_dict(tc),
        "description": preset.description,
    }
    return LyapunovDS(net, norm.goal, norm.scale, units, training=summary, provenance=provenance)


def _write_log(path, rows) -> None:
    from robot_app.io.atomic import write_bytes_atomic
    import io

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["iteration", "train_loss", "val_loss", "lr", "seconds"])
    w.writerows(rows)
    write_bytes_atomic(path, buf.getvalue().encode())
