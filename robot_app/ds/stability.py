"""Numerical stability certificate of a learned field, cheap enough to run after every training.

On a dense grid over the demo box enlarged 1.5x (about its centre):
- V > 0 away from the goal, and V_dot = grad V . f < 0 outside a small ball around the goal;
- for the Lyapunov DS, det(dy/dx) of one sign, its extremes, and the provable singular-value
  bound of the invertible architecture.
From `N_STARTS` seeded random starts in the same box: the fraction that reach `TOL_M` of the
goal within `horizon_s`, integrated with RK4 (steps of `DT_S`, or of the model's own
``max_integration_step_s`` if smaller, capped so no step moves more than `MAX_STEP_FRACTION` of
the box, and at most `MAX_STEPS` steps per start), and the time each took (the crossing
interpolated within its last step).

Violations and margins are reported, not only pass/fail; ``passed`` is the conjunction, which
also asks for finite velocity errors and positive time bounds (`failed_checks` names what failed).
"""

import math
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from robot_app.ds.metrics import rms_norm
from robot_app.ds.rollout import rk4_step

BOX_FACTOR = 1.5          # grid and starts cover the demo box scaled by this about its centre
GRID_POINTS = 22_500      # total grid points (150 x 150 in 2-D; 40k took 1.5-1.8 CPU-s on LASA)
GOAL_BALL_FRACTION = 0.01 # V_dot is not checked within this fraction of the box size of the goal
N_STARTS = 250            # random starts (1000 took 8-9 CPU-s on LASA, most of the certificate)
TOL_M = 1e-3              # convergence tolerance: 1 mm in physical units
HORIZON_FACTOR = 10.0     # horizon = this times the longest demo duration
DT_S = 0.1                # nominal RK4 step for the random starts, or a model's `max_integration_step_s` if smaller (0.05: 30 LASA models' starts 47 s instead of 30 s)
MAX_STEP_FRACTION = 0.02  # no RK4 step moves more than this fraction of the box size (0.01: 35 % more field evaluations, times to converge within 0.05 s)
MAX_STEPS = 20_000        # a start still out after this many RK4 steps counts as not converged (a field fast enough somewhere to shrink its steps to horizon / 20,000; one faithful Snake model's starts ran for over 17 min without it)

FD_STEP_FRACTION = 1e-6   # central-difference step of V along f, as a fraction of the box size

METRES_PER_UNIT = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}


def certificate_box(trajectories):
    """The demo bounding box scaled by `BOX_FACTOR` about its centre: (lo (d,), hi (d,))."""
    pts = np.concatenate([tr.x for tr in trajectories])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * BOX_FACTOR
    return centre - half, centre + half


def grid_points(lo, hi, total: int = GRID_POINTS) -> np.ndarray:
    """A regular grid of about `total` points in the box, (M, d)."""
    d = len(lo)
    per_axis = max(2, int(round(total ** (1.0 / d))))
    axes = [np.linspace(lo[i], hi[i], per_axis) for i in range(d)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)


def energy_rate(model, pts, box_size: float) -> np.ndarray:
    """V_dot = grad V . f (N,): the model's own analytic rate, else a central difference along f."""
    if hasattr(model, "energy_rate"):
        return model.energy_rate(pts)
    f = model.velocity(pts)
    eps = FD_STEP_FRACTION * box_size / np.maximum(np.linalg.norm(f, axis=1), 1e-300)
    return (model.energy(pts + eps[:, None] * f) - model.energy(pts - eps[:, None] * f)) / (2 * eps)


def grid_quantities(model, pts, box_size: float) -> dict:
    """V and V_dot at the grid points (N,), with |y| and det(dy/dx) for the Lyapunov DS.

    A model with ``lyapunov_quantities`` gives them all from one pass of its map g; any other
    model answers ``energy`` and the `energy_rate` along its field.
    """
    if hasattr(model, "lyapunov_quantities"):
        return model.lyapunov_quantities(pts)
    return {"energy": model.energy(pts), "energy_rate": energy_rate(model, pts, box_size)}


def grid_checks(model, lo, hi) -> dict:
    """V, V_dot and (Lyapunov DS) det(dy/dx) on the grid; counts of violations and margins."""
    pts = grid_points(lo, hi)
    size = float(np.max(hi - lo))
    dist = np.linalg.norm(pts - model.goal, axis=1)
    away = dist > 1e-9 * size
    outside_ball = dist > GOAL_BALL_FRACTION * size
    q = grid_quantities(model, pts, size)
    energy, rate = q["energy"], q["energy_rate"]
    out = {
        "grid_points": int(len(pts)),
        "goal_ball_radius": GOAL_BALL_FRACTION * size,
        "v_nonpositive": int(np.sum(energy[away] <= 0)),
        "v_min_away_from_goal": float(np.min(energy[away])),
        "vdot_nonnegative": int(np.sum(rate[outside_ball] >= 0)),
        "vdot_max_outside_ball": float(np.max(rate[outside_ball])),
        # V_dot / V: an exponential decay rate; the learned dynamics guarantee <= -2 beta.
        "vdot_over_v_max": float(np.max(rate[outside_ball] / energy[outside_ball])),
    }
    if "jacobian_det" in q:
        sv_bound = float(model.net.jacobian_singular_value_bound())
        out.update(convergence_time_bound(model, float(np.max(q["y_norm"])), sv_bound))
        det = q["jacobian_det"]
        out.update({
            "det_min": float(np.min(det)),
            "det_max": float(np.max(det)),
            "det_sign_changes": int(min(np.sum(det > 0), np.sum(det < 0))),
            "det_nonfinite": int(np.sum(~np.isfinite(det))),
            "singular_value_bound": sv_bound,
        })
    return out


def sphere_points(centre, radius: float, n: int = 720) -> np.ndarray:
    """Points on the circle (2-D) or a seeded Fibonacci-like sample of the sphere around centre."""
    d = len(centre)
    if d == 2:
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        dirs = np.stack([np.cos(a), np.sin(a)], axis=1)
    else:
        dirs = np.random.default_rng(0).normal(size=(n * 4, d))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    return centre + radius * dirs


def convergence_time_bound(model, y_box: float, singular_value_bound: float) -> dict:
    """Time within which every grid start is guaranteed to be within `TOL_M` of the goal.

    With V_dot <= -2 beta V, |y(t)| <= |y(0)| exp(-beta t). The sublevel set |y| < r_tol, with
    r_tol the least |y| on the tolerance sphere, lies inside that sphere when g is a
    homeomorphism (the invertible architecture), so ``ln(y_box / r_tol) / beta``, with `y_box`
    the largest |y| on the grid, bounds the time from any grid point; NaN (and
    ``convergence_time_bound_proven`` false) if the architecture gives no such guarantee
    (`singular_value_bound`, the provable lower bound on dy/dx's singular values, is 0).
    """
    tol = TOL_M / METRES_PER_UNIT.get(model.units, 1.0)
    y_tol = float(np.min(np.linalg.norm(model.transform(sphere_points(model.goal, tol)), axis=1)))
    proven = singular_value_bound > 0 and model.net.cfg.dynamics == "learned"
    bound = float(np.log(y_box / y_tol) / model.net.cfg.beta) if proven else float("nan")
    return {"y_max_on_grid": y_box, "y_min_on_tolerance_sphere": y_tol, "convergence_time_bound_s": bound,
            "convergence_time_bound_proven": bool(proven)}


def integrate_starts(model, starts, tol: float, horizon_s: float, box_size: float):
    """RK4 from each start until it is within `tol` of the goal, non-finite, `horizon_s` passes
    or it has taken `MAX_STEPS` steps.

    Returns the final states (N, d) and each start's time to converge (N,), NaN where it did not.
    """
    velocity = getattr(model, "batch_velocity", model.velocity)
    x = np.array(starts, dtype=float)
    t_row = np.zeros(len(x))           # each start's own integration time
    t_hit = np.full(len(x), np.nan)
    active = np.arange(len(x))
    max_step = MAX_STEP_FRACTION * box_size
    dt_s = min(DT_S, getattr(model, "max_integration_step_s", None) or DT_S)
    dist = np.linalg.norm(x - model.goal, axis=1)  # each start's distance to the goal, kept current
    for _ in range(MAX_STEPS):
        if not active.size:
            break
        xa = x[active]
        k1 = velocity(xa)
        dt = np.minimum(dt_s, max_step / np.maximum(np.linalg.norm(k1, axis=1), 1e-12))
        dist_before = dist[active]
        xa = rk4_step(velocity, xa, dt[:, None], k1)
        x[active] = xa
        dist[active] = dist_after = np.linalg.norm(xa - model.goal, axis=1)
        done = dist_after < tol
        bad = ~np.all(np.isfinite(xa), axis=1)
        # The moment the distance crossed tol, linear in the distance within the step.
        fraction = np.clip((dist_before - tol) / np.maximum(dist_before - dist_after, 1e-300), 0.0, 1.0)
        t_hit[active[done]] = t_row[active[done]] + (fraction * dt)[done]
        t_row[active] += dt
        active = active[~done & ~bad & (t_row[active] < horizon_s)]
    return x, t_hit


def converge_from(model, starts, tol: float, horizon_s: float, box_size: float) -> dict:
    """Integrate each start until it is within `tol` of the goal or `horizon_s` passes.

    Returns the fraction converged, times to converge, and counts of failures by kind.
    """
    x, t_hit = integrate_starts(model, starts, tol, horizon_s, box_size)
    nonfinite = int(np.sum(~np.all(np.isfinite(x), axis=1)))
    converged = np.isfinite(t_hit)
    return {
        "starts": int(len(x)),
        "converged_fraction": float(np.mean(converged)),
        "not_converged": int(np.sum(~converged)),
        "nonfinite": nonfinite,
        "time_to_converge_median_s": float(np.median(t_hit[converged])) if converged.any() else float("nan"),
        "time_to_converge_max_s": float(np.max(t_hit[converged])) if converged.any() else float("nan"),
        "max_final_distance": float(np.nanmax(np.linalg.norm(x - model.goal, axis=1))) if nonfinite < len(x) else float("nan"),
    }


def certify(model, trajectories, seed: int = 0) -> dict:
    """Run the certificate on a model (any method with velocity/energy/energy_rate/goal/units).

    Returns
    -------
    dict
        Grid checks, random-start convergence, velocity errors, the stated tolerance and horizon,
        seconds taken (wall and CPU), ``failed_checks`` (names, see `failed_checks`) and ``passed`` (none failed).
    """
    start, cpu0 = time.perf_counter(), time.process_time()
    lo, hi = certificate_box(trajectories)
    tol = TOL_M / METRES_PER_UNIT.get(model.units, 1.0)
    horizon_s = HORIZON_FACTOR * max(tr.t_s[-1] - tr.t_s[0] for tr in trajectories)
    rng = np.random.default_rng(seed)
    starts = rng.uniform(lo, hi, size=(N_STARTS, len(lo)))
    # The grid on a second thread beside the random starts: NumPy releases the GIL inside its
    # array operations (Angle: 2.4 s against 3.6 s one after the other; splitting the starts
    # over more threads was slower).
    with ThreadPoolExecutor(1) as pool:
        grid_future = pool.submit(grid_checks, model, lo, hi)
        conv = converge_from(model, starts, tol, horizon_s, float(np.max(hi - lo)))
        grid = grid_future.result()
    errors = velocity_errors(model, trajectories)
    failed = failed_checks(grid, conv, errors, horizon_s)
    return {
        "passed": not failed,
        "failed_checks": failed,
        "box_lo": lo.tolist(),
        "box_hi": hi.tolist(),
        "tolerance": tol,
        "units": model.units,
        "horizon_s": horizon_s,
        "seed": seed,
        **grid,
        **conv,
        **errors,
        "seconds": time.perf_counter() - start,
        "cpu_seconds": time.process_time() - cpu0,
    }


def velocity_errors(model, trajectories) -> dict:
    """RMS velocity error at every demo sample (units/s), and training's held-out one if recorded."""
    x = np.concatenate([tr.x for tr in trajectories])
    x_dot = np.concatenate([tr.x_dot for tr in trajectories])
    out = {"demo_rms_velocity": rms_norm(model.velocity(x) - x_dot)}
    training = getattr(model, "training", None) or {}
    if "val_rms_velocity" in training:
        out["val_rms_velocity"] = float(training["val_rms_velocity"])
    return out


def failed_checks(grid: dict, conv: dict, errors: dict, horizon_s: float) -> list:
    """Names of the certificate's checks that fail; ``passed`` means none.

    V > 0 and V_dot < 0 on the grid (outside the goal ball), one det(dy/dx) sign and finite
    values, every random start converged, a finite velocity error at the demos and on training's
    held-out samples (where the method keeps some), a positive horizon and, where the
    architecture proves one, a finite positive convergence-time bound.
    """
    bound = grid.get("convergence_time_bound_s", math.nan)
    checks = {
        "V > 0": grid["v_nonpositive"] == 0,
        "V_dot < 0": grid["vdot_nonnegative"] == 0,
        "det(dy/dx) one sign": grid.get("det_sign_changes", 0) == 0 and grid.get("det_nonfinite", 0) == 0,
        "random starts converge": conv["not_converged"] == 0,
        "finite demo velocity error": math.isfinite(errors["demo_rms_velocity"]),
        "finite validation error": "val_rms_velocity" not in errors or math.isfinite(errors["val_rms_velocity"]),
        "positive horizon": math.isfinite(horizon_s) and horizon_s > 0,
        "positive convergence-time bound": (not grid.get("convergence_time_bound_proven", False)
                                            or (math.isfinite(bound) and bound > 0)),
    }
    return [name for name, ok in checks.items() if not ok]


def format_certificate(cert: dict) -> str:
    """A few human-readable lines."""
    u = cert["units"]
    lines = [
        f"certificate: {'PASSED' if cert['passed'] else 'FAILED: ' + ', '.join(cert['failed_checks'])} "
        f"({cert['seconds']:.1f} s)",
        f"  grid {cert['grid_points']} pts over 1.5x demo box: V<=0 at {cert['v_nonpositive']}, "
        f"V_dot>=0 at {cert['vdot_nonnegative']} (outside r={cert['goal_ball_radius']:.3g} {u}); "
        f"max V_dot/V = {cert['vdot_over_v_max']:.3g} 1/s",
    ]
    if "det_min" in cert:
        lines.append(
            f"  det(dy/dx) in [{cert['det_min']:.3g}, {cert['det_max']:.3g}], sign changes {cert['det_sign_changes']}, "
            f"provable singular-value bound {cert['singular_value_bound']:.3g}; "
            f"every grid start within {cert['tolerance']:.3g} {u} by {cert['convergence_time_bound_s']:.3g} s (bound)"
        )
    lines.append(
        f"  {cert['starts']} random starts: {100 * cert['converged_fraction']:.1f}% within {cert['tolerance']:.3g} {u} "
        f"of the goal in {cert['horizon_s']:.0f} s (median {cert['time_to_converge_median_s']:.2f} s, "
        f"max {cert['time_to_converge_max_s']:.2f} s)"
    )
    return "\n".join(lines)
