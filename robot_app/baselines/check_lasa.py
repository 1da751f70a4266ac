"""Quick LASA check of the baselines: fit SEDS and CLF-DM per shape and print one row each.

    python -m robot_app.baselines.check_lasa --shapes GShape Angle
    python -m robot_app.baselines.check_lasa              # all 30 shapes

Columns: training seconds; RMS of |f(x_demo) - xdot_demo| over all demo points (mm/s); mean and
max over demos of the final distance to the goal of an RK4 reproduction started at the demo's
first point with that demo's time steps and sample count (mm); the fraction of 1000 seeded
random starts, uniform in the demo bounding box scaled 1.5x about its centre, that come within
1 mm of the goal within 30 s (``--horizon-s``; RK4 at 2 ms); how many of those that did not (at
most 20 per shape) reach it when integrated with an implicit solver (Radau; "undecided" when that
needs more than 20,000 field evaluations); and the fraction
within 1 mm after 30 s of RK4 at 10 ms.

The two step sizes were chosen for CLF-DM's continuous-time field (``safeguard_step_s = 0``):
where its regression does not vanish at the goal, the correction turns the field fast near the
goal (the field's Jacobian grows like |f_gmr(x*)| / |x - x*|, a few hundred 1/s at 1 mm on
LASA), and across the switching surfaces of its WSAQF the gradient of V turns within
micrometres; explicit RK4 then has spurious fixed points (at 10 ms about 1-2 mm from the goal)
although the continuous field converges. The default CLF-DM model now applies the discrete-time
safeguard described in `clfdm.py`, made for explicit steps up to 50 ms.

The learning core's metrics module will replace these numbers in the real benchmark; this
script exists to check the baselines on their own.
"""

import argparse
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

from robot_app.baselines.clfdm import CLFDMConfig, fit_clfdm
from robot_app.baselines.optim import on_one_thread
from robot_app.baselines.seds import SEDSConfig, fit_seds
from robot_app.ds.lasa import load_shape, shape_names
from robot_app.ds.metrics import rms_norm
from robot_app.ds.rollout import rk4_step
from robot_app.ds.stability import certificate_box

CONVERGED_MM = 1.0
HORIZON_S = 30.0
FINE_STEP_S = 0.002  # resolves CLF-DM's fast turning near the goal (see the module docstring)
COARSE_STEP_S = 0.01


def rk4_rollout(field, x0, dts):
    """Integrate from x0 (N, d) over the steps ``dts`` (M,); returns states (M + 1, N, d)."""
    xs = [np.asarray(x0, dtype=float)]
    for dt in dts:
        xs.append(rk4_step(field, xs[-1], dt))
    return np.stack(xs)


def time_to_reach(field, x0, goal, radius, horizon_s, dt):
    """First time (s) each start x0 (N, d) is within ``radius`` of ``goal`` under fixed-step RK4.

    Starts that have arrived stop being integrated; ``inf`` where not reached by ``horizon_s``.
    """
    x = np.array(x0, dtype=float)
    reached = np.where(np.linalg.norm(x - goal, axis=1) <= radius, 0.0, np.inf)
    for step in range(1, int(round(horizon_s / dt)) + 1):
        live = np.flatnonzero(np.isinf(reached))
        if live.size == 0:
            break
        x[live] = rk4_step(field, x[live], dt)
        arrived = live[np.linalg.norm(x[live] - goal, axis=1) <= radius]
        reached[arrived] = step * dt
    return reached


def random_starts(trajectories, n_starts, seed):
    """Seeded uniform random starts in the demo bounding box scaled 1.5x, (n_starts, d)."""
    low, high = certificate_box(trajectories)
    return np.random.default_rng(seed).uniform(low, high, size=(n_starts, low.shape[0]))


def random_start_check(model, trajectories, n_starts, seed, horizon_s=HORIZON_S, dt=FINE_STEP_S):
    """Random starts (see `random_starts`) that reach 1 mm of the goal within ``horizon_s`` (RK4 at ``dt``).

    Returns (fraction reached, (rechecked, reached) by `stiff_recheck` of the starts that failed).
    """
    x0 = random_starts(trajectories, n_starts, seed)
    reached = time_to_reach(model.velocity, x0, model.goal, CONVERGED_MM, horizon_s, dt)
    return float(np.mean(np.isfinite(reached))), stiff_recheck(model, x0[~np.isfinite(reached)], horizon_s)


class _Budget(Exception):
    pass


def stiff_recheck(model, x0, horizon_s, n_max=20, max_evaluations=20_000):
    """Re-integrate up to ``n_max`` starts with an implicit solver (Radau, scipy).

    Tells numerical stalls of the explicit RK4 apart from real failures to converge. A start
    whose integration needs more than ``max_evaluations`` field evaluations is left undecided.

    Returns
    -------
    (rechecked, reached 1 mm within ``horizon_s``, undecided)
    """
    def arrive(t, y):
        return np.linalg.norm(y - model.goal) - CONVERGED_MM

    arrive.terminal = True
    starts = x0[:n_max]
    reached = undecided = 0
    for x in starts:
        count = [0]

        def rhs(t, y):
            count[0] += 1
            if count[0] > max_evaluations:
                raise _Budget
            return model.velocity(y)

        try:
            sol = solve_ivp(rhs, (0.0, horizon_s), x, method="Radau", rtol=1e-6, atol=1e-6, events=arrive)
            reached += int(sol.t_events[0].size > 0)
        except _Budget:
            undecided += 1
    return len(starts), reached, undecided


def fixed_step_fraction(model, trajectories, n_starts, seed, dt, horizon_s=HORIZON_S):
    """Fraction of random starts within 1 mm of the goal after ``horizon_s`` of fixed-step RK4 at ``dt``."""
    x = random_starts(trajectories, n_starts, seed)
    for _ in range(int(round(horizon_s / dt))):
        x = rk4_step(model.velocity, x, dt)
    return float(np.mean(np.linalg.norm(x - model.goal, axis=1) <= CONVERGED_MM))


def reproduction_final_distances(model, trajectories):
    """Final distance to the goal (mm) of the RK4 reproduction of each demo."""
    out = []
    for tr in trajectories:
        xs = rk4_rollout(model.velocity, tr.x[:1], np.diff(tr.t_s))
        out.append(float(np.linalg.norm(xs[-1, 0] - model.goal)))
    return np.array(out)


def velocity_rmse(model, trajectories):
    """RMS over all demo points of |f(x_demo) - xdot_demo| (mm/s)."""
    x = np.concatenate([tr.x for tr in trajectories])
    v = np.concatenate([tr.x_dot for tr in trajectories])
    return rms_norm(model.velocity(x) - v)


METHODS = ("seds", "clfdm")


def fit(method, demos, seed, seds_margin_per_s):
    if method == "seds":
        config = SEDSConfig(stability_margin_per_s=seds_margin_per_s)
        return fit_seds(demos, config, seed=seed, units="mm", progress=False)
    return fit_clfdm(demos, CLFDMConfig(), seed=seed, units="mm", progress=False)


def check_shape(name, method, n_starts, seed, horizon_s=HORIZON_S,
                seds_margin_per_s=SEDSConfig.stability_margin_per_s):
    demos = load_shape(name)
    model = fit(method, demos, seed, seds_margin_per_s)
    final = reproduction_final_distances(model, demos)
    reached, stiff = random_start_check(model, demos, n_starts, seed, horizon_s)
    return {
        "shape": name,
        "method": method,
        "train_s": model.training["seconds"],
        "vrmse": velocity_rmse(model, demos),
        "final_mean": float(final.mean()),
        "final_max": float(final.max()),
        "reached": reached,
        "stiff": stiff,
        "coarse": fixed_step_fraction(model, demos, n_starts, seed, COARSE_STEP_S, horizon_s),
    }


HEADER = ("| shape | method | train s | Vrmse demo pts (mm/s) | final dist mean / max (mm) "
          "| reach 1 mm in {T} s (RK4 2 ms) | RK4 failures reaching under Radau | within 1 mm at {T} s (RK4 10 ms) |")
RULE = "|---|---|---:|---:|---:|---:|---:|---:|"


def format_row(r):
    return (f"| {r['shape']} | {r['method']} | {r['train_s']:.1f} | {r['vrmse']:.2f} | "
            f"{r['final_mean']:.2f} / {r['final_max']:.2f} | {100 * r['reached']:.1f}% | "
            f"{_stiff_text(r['stiff'])} | {100 * r['coarse']:.1f}% |")


def _stiff_text(stiff):
    rechecked, reached, undecided = stiff
    return f"{reached} of {rechecked}" + (f" ({undecided} undecided)" if undecided else "")


def summary_rows(rows, methods):
    out = []
    for m in methods:
        rs = [r for r in rows if r["method"] == m]
        if not rs:
            continue
        mean = {k: np.mean([r[k] for r in rs]) for k in ("train_s", "vrmse", "final_mean", "reached", "coarse")}
        out.append(
            f"| **mean** | {m} | {mean['train_s']:.1f} | {mean['vrmse']:.2f} | {mean['final_mean']:.2f} / "
            f"{max(r['final_max'] for r in rs):.2f} | {100 * mean['reached']:.1f}% (min "
            f"{100 * min(r['reached'] for r in rs):.1f}%) | "
            f"{_stiff_text([sum(r['stiff'][i] for r in rs) for i in range(3)])} | {100 * mean['coarse']:.1f}% (min "
            f"{100 * min(r['coarse'] for r in rs):.1f}%) |"
        )
    return out


@on_one_thread
def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m robot_app.baselines.check_lasa", description=__doc__.splitlines()[0])
    parser.add_argument("--shapes", nargs="+", default=None, help="LASA shape names (default: all 30)")
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    parser.add_argument("--starts", type=int, default=1000, help="random starts per shape (default 1000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--horizon-s", type=float, default=HORIZON_S, help="time allowed to reach 1 mm (default 30)")
    parser.add_argument("--seds-margin-per-s", type=float, default=SEDSConfig.stability_margin_per_s,
                        help="SEDS stability margin (default: SEDSConfig's)")
    args = parser.parse_args(argv)
    shapes = args.shapes or shape_names()
    print(HEADER.format(T=f"{args.horizon_s:g}"))
    print(RULE)
    rows = []
    start = time.perf_counter()
    for name in shapes:
        for method in args.methods:
            row = check_shape(name, method, args.starts, args.seed, args.horizon_s, args.seds_margin_per_s)
            rows.append(row)
            print(format_row(row), flush=True)
    for line in summary_rows(rows, args.methods):
        print(line)
    print(f"\n{len(shapes)} shapes in {time.perf_counter() - start:.0f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
