"""LASA benchmark: every shape x every method x every seed, metrics as in the paper, tables and grids.

``python -m robot_app benchmark lasa [--shapes A,B] [--preset tuned,paper] [--seeds 0,1,2] [--jobs 2]
[--executor process|ray [--address ADDR]]``

Reproductions start at each demo's first point, use that demo's time step and sample count and
integrate the learned field with classical RK4. Units are LASA's (mm, mm/s). Each (method,
shape, seed) is one job: the job carries the shape's demonstrations (plain arrays) and returns
its metrics, certificate and model file bytes, so a worker needs the code and its Python
packages but no local file (the same holds for the local process pool and for Ray workers).
"""

import json
import math
import resource
import sys
import time
from pathlib import Path

import numpy as np

DEFAULT_METHODS = ("tuned", "faithful", "paper", "linear", "seds", "clfdm")
OUT_DIR = Path("results/lasa")

# The paper's Table I (mean SEA in mm^2, mean Vrmse in mm/s), quoted for comparison.
PAPER_TABLE = {"SEDS": (8.18e5, 142.9), "CLF-DM": (5.72e5, 71.8), "proposed (paper)": (4.83e5, 62.3)}
PAPER_LENGTH_SCALE = 10.0  # the paper's figures fit lengths x10 with SEA summed per shape
PAPER_ROW = {"seds": "SEDS", "clfdm": "CLF-DM", "tuned": "proposed (paper)", "faithful": "proposed (paper)",
             "paper": "proposed (paper)"}  # which Table I row each of our methods corresponds to

METRIC_KEYS = ("sea", "vrmse_demo", "vrmse_repro", "dtw", "frechet", "final_dist")
MEAN_KEYS = METRIC_KEYS + ("sea_sum", "train_s")  # averaged over shapes per seed, then mean +- std over seeds
DEFAULT_SEEDS = (0, 1, 2)
EXECUTORS = ("process", "ray")
TIME_KEYS = ("energy", "dynamics", "certificate")  # the split reported per model (wall and CPU seconds)
LATENCY_CALLS = 2000  # single-state velocity calls timed per method


def add_parser(suites):
    from robot_app.argtypes import int_at_least

    p = suites.add_parser("lasa", help="all 30 LASA shapes, several methods (see --preset)")
    p.add_argument("--shapes", help="comma-separated shape names (default: all 30)")
    p.add_argument("--preset", "--methods", dest="methods",
                   help=f"comma-separated methods/presets (default: {','.join(DEFAULT_METHODS)}; "
                        "with --report-only: every method in --out's results.json)")
    p.add_argument("--jobs", type=int_at_least(1), default=2, help="parallel worker processes (one torch thread each)")
    p.add_argument("--seeds",
                   help="comma-separated training seeds; tables give mean and spread over them (default: 0,1,2; "
                        "with --report-only: the seeds in --out's results.json)")
    p.add_argument("--executor", choices=EXECUTORS, default="process",
                   help="process: a local pool of --jobs processes; ray: one Ray task per job (pip install -r "
                        "requirements-cluster.txt)")
    p.add_argument("--address", help="with --executor ray: a running cluster, e.g. ray://head:10001 or auto "
                                     "(default: start a local Ray instance)")
    p.add_argument("--out", default=str(OUT_DIR), help="results folder (default: results/lasa)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a setting of the Lyapunov presets, e.g. --set model.beta=0.2 (repeatable)")
    p.add_argument("--update", action="store_true",
                   help="keep --out's earlier results of other methods and shapes, replacing only the rows run now")
    p.add_argument("--against", metavar="RESULTS_JSON",
                   help="an earlier run's results.json (or its folder): print and report, per method, the 30-shape "
                        "SEA mean against it and the shapes whose mean SEA got worse by more than their seed-to-seed spread")
    p.add_argument("--report-only", action="store_true",
                   help="no training: rebuild the table, latencies and figures from --out's results.json and models "
                        "(every row it holds; a selection that would drop some is refused)")
    p.set_defaults(run=main)


def run_job(job):
    """Train one method on one shape with one seed, reproduce, measure, certify. Runs in a worker.

    `job` is (method, shape, seed, overrides, trajectories): plain values and arrays only.
    Returns the result row with the model file's bytes under ``model_bytes``.
    """
    import tempfile

    import torch

    from robot_app.ds import methods
    from robot_app.ds.lasa import UNITS
    from robot_app.ds.metrics import evaluate, summarise
    from robot_app.ds.rollout import reproduce
    from robot_app.ds.stability import certify

    torch.set_num_threads(1)
    method, shape, seed, overrides, trajectories = job
    wall, cpu = time.perf_counter(), cpu_seconds()
    model = methods.fit(method, trajectories, UNITS, seed=seed, overrides=overrides, progress=False,
                        provenance={"source": f"lasa:{shape}", "preset": method, "seed": seed},
                        check=lambda m: certify(m, trajectories, seed=seed))
    # The certificate ran inside the fit (in each candidate's process): its time is taken out of training's.
    cert_s, cert_cpu_s = model.certificate["seconds"], model.certificate["cpu_seconds"]
    train_s, train_cpu_s = time.perf_counter() - wall - cert_s, cpu_seconds() - cpu - cert_cpu_s
    per_demo = evaluate(model, trajectories, reproduce(model, trajectories))
    with tempfile.TemporaryDirectory() as tmp:
        model.save(Path(tmp) / "model.pt")
        model_bytes = (Path(tmp) / "model.pt").read_bytes()
    return {"method": method, "shape": shape, "seed": seed, "train_s": train_s, "train_cpu_s": train_cpu_s,
            "times": job_times(model.training, cert_s, cert_cpu_s, train_s, train_cpu_s),
            "per_demo": per_demo, **summarise(per_demo), "certificate": model.certificate,
            "training": model.training, "model_bytes": model_bytes}


def cpu_seconds() -> float:
    """CPU seconds of this process and of its children that ended (the side-by-side candidates)."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def job_times(training: dict, cert_s: float, cert_cpu_s: float, train_s: float, train_cpu_s: float) -> dict:
    """Wall and CPU seconds of energy phase, dynamics phase and certificate (baselines: training as one)."""
    phases = training.get("phases", {})
    out = {}
    for name in ("energy", "dynamics"):
        if name in phases:
            out[name] = [phases[name]["seconds"], phases[name]["cpu_seconds"]]
    if not out:
        out["dynamics"] = [train_s, train_cpu_s]
    out["certificate"] = [cert_s, cert_cpu_s]
    return out


def main(args):
    from robot_app.ds.lasa import chosen_shapes
    from robot_app.io.paths import check_output_dir

    check_output_dir(args.out, "--out")
    out = Path(args.out)
    args.baseline = read_baseline(args.against) if args.against else None
    if args.report_only:
        return _report_only(out, args)
    shapes = chosen_shapes(args.shapes)
    seeds = parse_seeds(args.seeds or ",".join(map(str, DEFAULT_SEEDS)))
    from robot_app.ds.methods import BASELINES, check_method
    from robot_app.modes.learn import check_overrides_finite

    check_overrides_finite(args.set)
    methods = args.methods.split(",") if args.methods else list(DEFAULT_METHODS)
    for m in methods:  # validate names and overrides before starting any work
        check_method(m, () if m in BASELINES else args.set)
    (out / "models").mkdir(parents=True, exist_ok=True)
    jobs = make_jobs(methods, shapes, seeds, args.set)
    results = run_jobs(jobs, args.jobs, args.executor, args.address,
                       on_result=lambda r: _save_model(out, r))
    earlier_means = {}
    if args.update and (out / "results.json").exists():
        earlier = _read_run(out)
        earlier_means = earlier.get("means", {})  # latencies of rows whose model files are elsewhere
        results, methods, shapes = _merge(earlier["per_shape"], results)
    _write_outputs(out, results, methods, shapes, earlier_means, args.baseline)
    return 0


def _report_only(out: Path, args) -> int:
    """Rebuild --out's tables, latencies and figures from its results.json, keeping every row it holds.

    --preset, --shapes and --seeds default to what the file has; a selection that leaves out
    some of its rows is refused (the rewritten results.json would lose them).
    """
    from robot_app.errors import file_error

    earlier = _read_run(out)
    _, methods, shapes = _merge(earlier["per_shape"], [])
    seeds = sorted({r.get("seed", 0) for r in earlier["per_shape"]})
    chosen = (args.methods.split(",") if args.methods else methods, args.shapes.split(",") if args.shapes else shapes,
              parse_seeds(args.seeds) if args.seeds else seeds)
    results = _select(earlier["per_shape"], out, *chosen)
    if len(results) < len(earlier["per_shape"]):
        left_out = sorted({r["method"] for r in earlier["per_shape"]} - set(chosen[0])) or "some shapes or seeds"
        raise file_error(out / "results.json", f"--report-only would drop {len(earlier['per_shape']) - len(results)} "
                                               f"of its rows ({left_out}); leave out --preset/--shapes/--seeds to report them all")
    filled = fill_missing_metrics(results, out)
    if filled:
        print(f"computed {', '.join(sorted(filled))} for rows written before the metric existed, from their model files")
    _write_outputs(out, results, chosen[0], chosen[1], earlier.get("means", {}), args.baseline)
    return 0


def fill_missing_metrics(results, out: Path) -> set:
    """Give rows that lack a metric of `METRIC_KEYS` (written before it existed) that metric.

    Each such row whose model file is in `out` is reproduced and evaluated again with the
    benchmark's own code (`reproduce`, `evaluate`); only the missing keys are set, per demo
    and as the row's mean. Rows without a model file keep the gap (their tables show NaN).
    Returns the names of the metrics filled in.
    """
    from robot_app.ds import load_model
    from robot_app.ds.lasa import load_shape
    from robot_app.ds.metrics import evaluate
    from robot_app.ds.rollout import reproduce

    filled = set()
    for r in results:
        missing = [k for k in METRIC_KEYS if k not in r]
        if not missing or not model_file(out, r).exists():
            continue
        model, trajectories = load_model(model_file(out, r)), load_shape(r["shape"])
        for demo, new in zip(r["per_demo"], evaluate(model, trajectories, reproduce(model, trajectories))):
            demo.update({k: new[k] for k in missing})
        r.update({k: float(np.mean([d[k] for d in r["per_demo"]])) for k in missing})
        filled.update(missing)
    return filled


def parse_seeds(text: str) -> list:
    """'0,1,2' -> [0, 1, 2]: distinct non-negative integers."""
    from robot_app.errors import UserError

    try:
        seeds = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        seeds = []
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise UserError(f"--seeds expects distinct comma-separated integers >= 0, got '{text}'")
    return seeds


def make_jobs(methods, shapes, seeds, overrides=()) -> list:
    """One job per (method, shape, seed), carrying the shape's demonstrations."""
    from robot_app.ds.lasa import load_shape
    from robot_app.ds.methods import BASELINES

    data = {s: load_shape(s) for s in shapes}
    return [(m, s, k, [] if m in BASELINES else list(overrides), data[s]) for m in methods for s in shapes for k in seeds]


def model_file(out: Path, r: dict) -> Path:
    return out / "models" / f"{r['method']}_{r['shape']}_seed{r['seed']}.pt"


def _save_model(out: Path, r: dict) -> None:
    """Write a finished job's model file (on the machine that runs the benchmark) and drop its bytes."""
    from robot_app.io.atomic import write_bytes_atomic

    write_bytes_atomic(model_file(out, r), r.pop("model_bytes"))


def _key(r) -> tuple:
    return r["method"], r["shape"], r.get("seed", 0)


def _merge(earlier, new):
    """Rows of `earlier` not rerun in `new`, plus `new`; with the methods and shapes they cover."""
    rerun = {_key(r) for r in new}
    results = [r for r in earlier if _key(r) not in rerun] + new
    from robot_app.ds.methods import method_names

    order = method_names()  # presets, then baselines
    methods = list(dict.fromkeys(r["method"] for r in results))
    methods.sort(key=lambda m: order.index(m) if m in order else len(order))
    shapes = list(dict.fromkeys(r["shape"] for r in results))
    return results, methods, shapes


def _read_run(out: Path) -> dict:
    """An earlier run's ``results.json`` in `out`: its ``per_shape`` results and per-method ``means``."""
    return _read_results(out / "results.json")


def _read_results(path: Path) -> dict:
    from robot_app.errors import file_error

    try:
        run = json.loads(path.read_text())
        run["per_shape"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise file_error(path, f"no readable benchmark results ({e})")
    return run


def _select(per_shape, out: Path, methods, shapes, seeds) -> list:
    """The results of the chosen methods, shapes and seeds; an error naming the file if some are missing."""
    from robot_app.errors import file_error

    path = out / "results.json"
    wanted = {(m, s, k) for m in methods for s in shapes for k in seeds}
    results = [r for r in per_shape if _key(r) in wanted]
    missing = wanted - {_key(r) for r in results}
    if missing:
        raise file_error(path, f"has no results for {sorted(missing)[:3]}{' ...' if len(missing) > 3 else ''}")
    return results


def run_jobs(jobs, n_jobs: int, executor: str = "process", address=None, on_result=None) -> list:
    """Run jobs on a local process pool (`n_jobs` > 1), in this process (1) or as Ray tasks.

    Prints one line per finished job and calls `on_result(row)` as each arrives. Rows come
    back in the order of `jobs`, whichever executor ran them.
    """
    start = time.perf_counter()
    results = {}

    def collect(i, r):
        if on_result is not None:
            on_result(r)
        results[i] = r
        _progress_line(r, len(results), len(jobs), start)

    if executor == "ray":
        _run_ray(jobs, address, collect)
    elif n_jobs > 1:
        import multiprocessing as mp
        with mp.get_context("spawn").Pool(n_jobs) as pool:
            for i, r in pool.imap_unordered(_indexed_job, enumerate(jobs)):
                collect(i, r)
    else:
        for i, job in enumerate(jobs):
            collect(i, run_job(job))
    return [results[i] for i in range(len(jobs))]


def _indexed_job(item):
    i, job = item
    return i, run_job(job)


def _run_ray(jobs, address, collect) -> None:
    """Every job as a Ray task (one CPU each) (`robot_app.cluster.ray_session`).

    The code travels with the tasks; the data travel inside the jobs; the model files come back as bytes.
    """
    from robot_app.cluster import ray_session

    with ray_session(address) as ray:
        task = ray.remote(num_cpus=1)(_indexed_job)
        pending = [task.remote(item) for item in enumerate(jobs)]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            collect(*ray.get(done[0]))


def _progress_line(r, done, total, start):
    c = r["certificate"]
    print(f"[{done:3d}/{total}] {time.perf_counter() - start:6.0f}s {r['method']:9s} {r['shape']:17s} s{r['seed']} "
          f"SEA {r['sea']:8.1f} Vrmse {r['vrmse_demo']:6.2f}/{r['vrmse_repro']:6.2f} DTW {r['dtw']:7.0f} "
          f"final {r['final_dist']:5.2f} train {r['train_s']:5.1f}s cert {'ok' if c['passed'] else 'FAIL'} "
          f"({100 * c['converged_fraction']:.1f}%)", file=sys.stderr, flush=True)


def method_means(results, method) -> dict:
    """One method's means over shapes, as mean and std over seeds, plus certificate counts.

    For each key of `MEAN_KEYS` (and the paper-convention SEA and Vrmse): ``key`` is the mean
    over seeds of that seed's mean over shapes and ``key_std`` their standard deviation
    (population, 0 for one seed). Certificate counts cover every model of every seed: a model
    that fails is counted, not dropped.
    """
    rows = [r for r in results if r["method"] == method]
    seeds = sorted({r.get("seed", 0) for r in rows})
    per_seed = []
    for k in seeds:
        mine = [r for r in rows if r.get("seed", 0) == k]
        # a metric added after some rows were written is NaN for a seed that has such rows
        m = {key: float(np.mean([r.get(key, math.nan) for r in mine])) for key in MEAN_KEYS}
        m["paper_sea"] = PAPER_LENGTH_SCALE**2 * m["sea_sum"]
        m["paper_vrmse"] = PAPER_LENGTH_SCALE * m["vrmse_demo"]
        per_seed.append(m)
    mean = {}
    for key in per_seed[0]:
        values = [m[key] for m in per_seed]
        mean[key], mean[f"{key}_std"] = float(np.mean(values)), float(np.std(values))
    mean["train_s_total"] = sum(r["train_s"] for r in rows)
    mean["cert_passed"] = sum(bool(r["certificate"]["passed"]) for r in rows)
    mean["models"] = len(rows)
    mean["converged_min"] = min(r["certificate"]["converged_fraction"] for r in rows)
    mean["vdot_violations"] = sum(r["certificate"]["vdot_nonnegative"] for r in rows)
    mean["det_sign_changes"] = sum(r["certificate"].get("det_sign_changes", 0) for r in rows)
    mean["shapes"] = len({r["shape"] for r in rows})
    mean["seeds"] = seeds
    mean["times"] = time_split(rows)
    return mean


def time_split(rows) -> dict:
    """Median over models of each part's wall and CPU seconds: {part: [wall, cpu]}."""
    parts = [p for p in TIME_KEYS if any(p in r.get("times", {}) for r in rows)]
    return {p: [float(np.median([r["times"][p][i] for r in rows if p in r.get("times", {}) ])) for i in (0, 1)]
            for p in parts}


def single_state_latency_us(model, state, calls: int = LATENCY_CALLS) -> float:
    """Median wall time of ``model.velocity`` on one state (1, d), microseconds."""
    model.velocity(state)
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        model.velocity(state)
        times.append(time.perf_counter() - t0)
    return 1e6 * sorted(times)[len(times) // 2]


def _latencies(results, methods, out: Path, earlier_means=None) -> dict:
    """Single-state velocity latency of each method, on its first model, in this process.

    A method whose model files are not in `out` (its rows come from a run on another machine,
    kept by --update or reported by --report-only) keeps its latency from `earlier_means`, or NaN.
    """
    from robot_app.ds import load_model
    from robot_app.ds.lasa import load_shape

    lat = {}
    for m in methods:
        r = next(r for r in results if r["method"] == m)
        path = model_file(out, r)
        if not path.exists():
            lat[m] = (earlier_means or {}).get(m, {}).get("velocity_us", math.nan)
            continue
        lat[m] = single_state_latency_us(load_model(path), load_shape(r["shape"])[0].x[:1])
    return lat


def _write_outputs(out: Path, results, methods, shapes, earlier_means=None, baseline=None):
    from robot_app.io.atomic import write_bytes_atomic, write_json_atomic

    results.sort(key=lambda r: (methods.index(r["method"]), shapes.index(r["shape"]), r.get("seed", 0)))
    means = {m: method_means(results, m) for m in methods}
    for m, us in _latencies(results, methods, out, earlier_means).items():
        means[m]["velocity_us"] = us
    write_json_atomic(out / "results.json", {"means": means, "per_shape": results})
    comparison = None if baseline is None else against_report(results, baseline, methods)
    table = markdown_report(results, means, methods)
    if comparison is not None:
        table += "\n" + comparison
    write_bytes_atomic(out / "README.md", table.encode())
    print(summary_table(means, methods))
    print(time_table(means, methods))
    if comparison is not None:
        print(comparison)
    for m in methods:
        path = out / f"grid_{m}.png"
        first_seed = means[m]["seeds"][0]
        rows = [r for r in results if r["method"] == m and r.get("seed", 0) == first_seed]
        if not all(model_file(out, r).exists() for r in rows):
            print(f"kept {path}: its model files are not in {out / 'models'} (rows of an earlier run elsewhere)")
            continue
        _grid_figure(path, rows, out)
        print(f"wrote {path}")
    print(f"wrote {out / 'README.md'} and {out / 'results.json'}")


def read_baseline(path_text: str) -> dict:
    """The rows of an earlier run to compare against: ``{"path": ..., "per_shape": [...]}``.

    `path_text` names a run's ``results.json`` or the folder holding it; a missing or unreadable
    file is one error naming it.
    """
    path = Path(path_text)
    path = path / "results.json" if path.is_dir() else path
    return {"path": str(path), "per_shape": _read_results(path)["per_shape"]}


def shape_sea(rows, method) -> dict:
    """{shape: (mean SEA over seeds, std over seeds, seeds)} of one method's rows."""
    by_shape = {}
    for r in rows:
        if r["method"] == method:
            by_shape.setdefault(r["shape"], []).append(float(r["sea"]))
    return {s: (float(np.mean(v)), float(np.std(v)), len(v)) for s, v in by_shape.items()}


def seed_spread(std_a: float, n_a: int, std_b: float, n_b: int) -> float:
    """A shape's seed-to-seed spread from two runs: the root mean square of their stds over seeds,
    leaving out a run of one seed (whose std says nothing); 0 if both have one seed."""
    parts = [std for std, n in ((std_a, n_a), (std_b, n_b)) if n > 1]
    return float(np.sqrt(np.mean(np.square(parts)))) if parts else 0.0


def compare_to_baseline(results, baseline_rows, method) -> dict | None:
    """One method's per-shape SEA against the same method in `baseline_rows` (None if it has none).

    Returns the shapes both runs have, the SEA mean over them in each run (mean over shapes of
    each shape's mean over seeds), and ``worse``: rows (shape, new mean, baseline mean, spread)
    of the shapes whose mean SEA rose by more than their seed-to-seed spread (`seed_spread`).
    """
    new, old = shape_sea(results, method), shape_sea(baseline_rows, method)
    shapes = [s for s in new if s in old]
    if not shapes:
        return None
    worse = []
    for s in shapes:
        spread = seed_spread(new[s][1], new[s][2], old[s][1], old[s][2])
        if new[s][0] - old[s][0] > spread:
            worse.append((s, new[s][0], old[s][0], spread))
    return {"shapes": shapes, "mean_new": float(np.mean([new[s][0] for s in shapes])),
            "mean_baseline": float(np.mean([old[s][0] for s in shapes])),
            "better": sum(new[s][0] < old[s][0] for s in shapes), "worse": worse}


def against_report(results, baseline: dict, methods) -> str:
    """Markdown: per method, the SEA mean against the baseline run and the shapes that got worse."""
    parts = [f"## Against {baseline['path']}", "",
             "Per method: the mean over the shapes both runs have of each shape's SEA/demo mean over seeds "
             "(mm²), and the shapes whose mean got worse by more than their seed-to-seed spread (the root "
             "mean square of the two runs' standard deviations over seeds).", ""]
    for m in methods:
        c = compare_to_baseline(results, baseline["per_shape"], m)
        if c is None:
            parts += [f"- {m}: not in the baseline", ""]
            continue
        parts.append(f"- {m}: {c['mean_new']:.1f} against {c['mean_baseline']:.1f} on {len(c['shapes'])} shapes "
                     f"({100 * (c['mean_new'] / c['mean_baseline'] - 1):+.1f} %), lower on {c['better']}; "
                     f"worse by more than the spread: {len(c['worse'])}")
        if c["worse"]:
            parts += ["", "| shape | SEA now | SEA baseline | change | spread |", "|---|---|---|---|---|"]
            parts += [f"| {s} | {a:.1f} | {b:.1f} | {a - b:+.1f} | {sp:.1f} |" for s, a, b, sp in c["worse"]]
        parts.append("")
    return "\n".join(parts)


def _pm(a: dict, key: str, fmt: str) -> str:
    """'mean ± std' of a means entry."""
    return f"{a[key]:{fmt}} ± {a[key + '_std']:{fmt}}"


def summary_table(means, methods) -> str:
    head = ("| method | seeds | SEA/demo mm² | SEA sum mm² | Vrmse demo mm/s | Vrmse repro mm/s | DTW mm | Fréchet mm | "
            "final mm | train s | cert ok | min conv % | velocity µs | paper conv. SEA | paper conv. Vrmse | paper's Table I |")
    sep = "|" + "---|" * 16
    rows = [head, sep]
    for m in methods:
        a = means[m]
        rows.append(f"| {m} | {len(a['seeds'])} | {_pm(a, 'sea', '.1f')} | {_pm(a, 'sea_sum', '.0f')} | "
                    f"{_pm(a, 'vrmse_demo', '.2f')} | {_pm(a, 'vrmse_repro', '.2f')} | {_pm(a, 'dtw', '.0f')} | "
                    f"{_pm(a, 'frechet', '.2f')} | "
                    f"{_pm(a, 'final_dist', '.3f')} | {a['train_s']:.1f} | {a['cert_passed']}/{a['models']} | "
                    f"{100 * a['converged_min']:.1f} | {a.get('velocity_us', math.nan):.0f} | {a['paper_sea']:.3g} | "
                    f"{a['paper_vrmse']:.1f} | {_paper_cell(m)} |")
    return "\n".join(rows)


def time_table(means, methods) -> str:
    """Where training time goes: median over models of each part, wall / CPU seconds."""
    rows = ["| method | " + " | ".join(f"{p} s (wall / CPU)" for p in TIME_KEYS) + " |", "|" + "---|" * (1 + len(TIME_KEYS))]
    for m in methods:
        t = means[m]["times"]
        rows.append(f"| {m} | " + " | ".join(f"{t[p][0]:.1f} / {t[p][1]:.1f}" if p in t else "-" for p in TIME_KEYS)
                    + " |")
    return "\n".join(rows)


def _paper_cell(method: str) -> str:
    row = PAPER_ROW.get(method)
    if row is None:
        return "-"
    sea, vrmse = PAPER_TABLE[row]
    return f"{sea:.3g} / {vrmse}"


def markdown_report(results, means, methods) -> str:
    parts = [
        "# LASA benchmark",
        "",
        "Generated by `python -m robot_app benchmark lasa`. Reproductions start at each demo's first "
        "point and integrate the learned field with RK4 at that demo's time step for its sample count. "
        "Units: mm, mm/s. SEA per demo is the mean over demos of the swept error area; SEA sum is "
        "summed over a shape's demos. Vrmse demo: RMS of |f(x_demo) - x_dot_demo| over demo points; "
        "Vrmse repro: RMS of |f(x_repro(k)) - x_dot_demo(k)| along the reproduction. DTW: cumulative "
        "Euclidean cost of the optimal alignment. Certificate: see `robot_app/ds/stability.py`.",
        "",
        "## Means over shapes",
        "",
        "Each cell: mean over seeds of the mean over shapes, ± the standard deviation over seeds. "
        "'cert ok' counts every model of every seed.",
        "",
        summary_table(means, methods),
        "",
        "## Where the training time goes",
        "",
        "Median over models, wall / CPU seconds, measured inside the benchmark's worker processes "
        "(so under whatever else ran on the machine).",
        "",
        time_table(means, methods),
        "",
        "## The paper's Table I (quoted, not measured here)",
        "",
        "| method | mean SEA (mm²) | mean Vrmse (mm/s) |",
        "|---|---|---|",
        *[f"| {k} | {v[0]:.3g} | {v[1]} |" for k, v in PAPER_TABLE.items()],
        "",
        "Comparability: in LASA's raw units a field that never moves scores about 920 mm² SEA per demo "
        "and about 22 mm/s Vrmse, and the largest speed in the data is about 71 mm/s, so the paper's "
        "figures are consistent with lengths scaled x10 and SEA summed over a shape's demos. The columns "
        "'paper conv.' print our means in that convention (SEA sum x 100, Vrmse x 10); the protocols "
        "still differ in unknown details, so read them as orders of magnitude.",
        "",
    ]
    for m in methods:
        parts += [f"## {m}", "", f"Mean over seeds {means[m]['seeds']} and the worst seed (highest value).", "",
                  "| shape | SEA/demo mean | SEA worst | Vrmse demo mean | Vrmse worst | Vrmse repro | DTW mean | DTW worst | "
                  "Fréchet mean | final mean | train s | cert | min conv % | V_dot>=0 | det sign chg | det min | max V_dot/V |",
                  "|" + "---|" * 17]
        for shape in dict.fromkeys(r["shape"] for r in results if r["method"] == m):
            rows = [r for r in results if r["method"] == m and r["shape"] == shape]
            certs = [r["certificate"] for r in rows]

            def mean(k):
                return float(np.mean([r.get(k, math.nan) for r in rows]))

            def worst(k):
                return float(np.max([r[k] for r in rows]))

            parts.append(
                f"| {shape} | {mean('sea'):.1f} | {worst('sea'):.1f} | {mean('vrmse_demo'):.2f} | {worst('vrmse_demo'):.2f} | "
                f"{mean('vrmse_repro'):.2f} | {mean('dtw'):.0f} | {worst('dtw'):.0f} | {mean('frechet'):.2f} | {mean('final_dist'):.2f} | "
                f"{mean('train_s'):.1f} | {sum(bool(c['passed']) for c in certs)}/{len(certs)} | "
                f"{100 * min(c['converged_fraction'] for c in certs):.1f} | {sum(c['vdot_nonnegative'] for c in certs)} | "
                f"{sum(c.get('det_sign_changes', 0) for c in certs) if 'det_min' in certs[0] else '-'} | "
                f"{min(c.get('det_min', math.nan) for c in certs):.3g} | {max(c['vdot_over_v_max'] for c in certs):.3g} |")
        parts.append("")
    return "\n".join(parts)


def _grid_figure(path, results, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from robot_app.ds import load_model
    from robot_app.ds.lasa import load_shape
    from robot_app.ds.plots import draw_field
    from robot_app.ds.rollout import reproduce
    from robot_app.io.atomic import write_png_atomic

    n = len(results)
    cols = min(6, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.2 * cols, 2.2 * rows), dpi=110, squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    for ax, r in zip(axes.ravel(), results):
        model = load_model(model_file(out, r))
        trajectories = load_shape(r["shape"])
        draw_field(ax, model, trajectories, reproduce(model, trajectories), f"{r['shape']} SEA {r['sea']:.0f}")
    fig.tight_layout()
    write_png_atomic(path, fig)
