"""The LASA benchmark's bookkeeping: seeds, merging a partial rerun, and Ray against the process pool."""


import math

import numpy as np
import pytest

from robot_app.benchmarks.lasa import _merge, make_jobs, method_means, parse_seeds, run_jobs
from robot_app.ds import load_model
from robot_app.errors import UserError

# Few iterations: the executors must agree, the models need not be good.
QUICK = ["train.warmup_iterations=10", "train.iterations=20", "model.width=8", "model.n_width=16"]


def _row(method, shape, sea, seed=0):
    return {"method": method, "shape": shape, "seed": seed, "sea": sea}


def test_update_replaces_only_the_rows_run_again():
    earlier = [_row("tuned", "Angle", 1.0), _row("tuned", "GShape", 2.0), _row("seds", "Angle", 3.0),
               _row("tuned", "Angle", 5.0, seed=1)]
    new = [_row("tuned", "GShape", 20.0), _row("clfdm", "Angle", 4.0), _row("tuned", "Angle", 50.0, seed=1)]
    results, methods, shapes = _merge(earlier, new)
    by_key = {(r["method"], r["shape"], r["seed"]): r["sea"] for r in results}
    assert by_key == {("tuned", "Angle", 0): 1.0, ("tuned", "GShape", 0): 20.0, ("seds", "Angle", 0): 3.0,
                      ("clfdm", "Angle", 0): 4.0, ("tuned", "Angle", 1): 50.0}
    assert methods == ["tuned", "seds", "clfdm"]  # the benchmark's own order
    assert sorted(shapes) == ["Angle", "GShape"]


def _full_row(shape, seed, sea, passed=True):
    keys = {"sea": sea, "vrmse_demo": 2.0 * sea, "vrmse_repro": 1.0, "dtw": 10.0 * sea, "final_dist": 0.5,
            "sea_sum": 7.0 * sea, "train_s": 1.0}
    cert = {"passed": passed, "converged_fraction": 1.0 if passed else 0.9, "vdot_nonnegative": 0}
    return {"method": "tuned", "shape": shape, "seed": seed, **keys, "certificate": cert,
            "times": {"energy": [1.0, 0.9], "dynamics": [2.0, 1.8], "certificate": [3.0 + seed, 2.0]}}


def test_means_are_over_shapes_per_seed_then_mean_and_std_over_seeds():
    seas = {0: (10.0, 30.0), 1: (20.0, 60.0), 2: (12.0, 12.0)}
    rows = [_full_row(shape, k, sea, passed=not (k == 1 and shape == "B"))
            for k, pair in seas.items() for shape, sea in zip("AB", pair)]
    m = method_means(rows, "tuned")
    per_seed = [np.mean(pair) for pair in seas.values()]  # 20, 40, 12
    assert m["sea"] == pytest.approx(np.mean(per_seed))
    assert m["sea_std"] == pytest.approx(np.std(per_seed))
    assert m["dtw"] == pytest.approx(10 * np.mean(per_seed))
    assert m["paper_sea"] == pytest.approx(100 * 7 * np.mean(per_seed))
    # The failing model is counted among all 6, not dropped.
    assert (m["cert_passed"], m["models"], m["shapes"], m["seeds"]) == (5, 6, 2, [0, 1, 2])
    assert m["converged_min"] == 0.9
    assert m["times"]["certificate"] == [4.0, 2.0]  # medians over the 6 models


def test_seed_lists_are_checked():
    assert parse_seeds("0,1,2") == [0, 1, 2]
    for bad in ("", "a", "-1", "1,1"):
        with pytest.raises(UserError, match="--seeds"):
            parse_seeds(bad)


def _comparable(r):
    """Everything a job returns except wall-clock timings (which differ run to run), with NaN
    (e.g. the median time to converge of a model none of whose starts arrive) as a string, so
    that it compares equal to itself."""
    skip = {"train_s", "train_cpu_s", "times", "training", "model_bytes"}
    out = {k: v for k, v in r.items() if k not in skip}
    out["certificate"] = {k: v for k, v in r["certificate"].items() if k not in ("seconds", "cpu_seconds")}
    return _nan_as_text(out)


def _nan_as_text(obj):
    if isinstance(obj, dict):
        return {k: _nan_as_text(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_nan_as_text(v) for v in obj]
    return "nan" if isinstance(obj, float) and math.isnan(obj) else obj


def _velocities(r, x, tmp_path):
    path = tmp_path / f"{r['method']}_{r['shape']}.pt"
    path.write_bytes(r["model_bytes"])
    return load_model(path).velocity(x)


@pytest.mark.xdist_group("ray")
def test_ray_tasks_give_the_process_pool_results_value_for_value(tmp_path, local_ray):
    jobs = make_jobs(["tuned", "clfdm"], ["Angle"], [0], QUICK)  # one job per worker
    # Two demos of every tenth sample keep each job short.
    jobs = [(m, s, k, o, [type(tr)(tr.t_s[::10], tr.x[::10], tr.x_dot[::10]) for tr in data[:2]])
            for m, s, k, o, data in jobs]
    local = run_jobs(jobs, 2, "process")
    remote = run_jobs(jobs, 2, "ray")
    assert [(r["method"], r["shape"]) for r in remote] == [(j[0], j[1]) for j in jobs]
    x = np.random.default_rng(0).uniform(-40, 40, (50, 2))
    (tmp_path / "local").mkdir()
    (tmp_path / "ray").mkdir()
    for a, b in zip(local, remote):
        assert _comparable(a) == _comparable(b)
        np.testing.assert_array_equal(_velocities(a, x, tmp_path / "local"), _velocities(b, x, tmp_path / "ray"))


def test_update_keeps_the_latency_of_rows_whose_models_are_elsewhere(tmp_path):
    from robot_app.benchmarks.lasa import _latencies

    rows = [_row("seds", "Angle", 3.0), _row("clfdm", "Angle", 4.0)]
    lat = _latencies(rows, ["seds", "clfdm"], tmp_path, {"seds": {"velocity_us": 25.0}})
    assert lat["seds"] == 25.0 and np.isnan(lat["clfdm"])


def _run_report_only(out, *flags):
    from robot_app.cli import main

    return main(["benchmark", "lasa", "--report-only", "--out", str(out), *flags])


def test_report_only_keeps_every_method_of_the_file(tmp_path, capsys):
    import json

    rows = [{**_full_row(shape, seed, sea), "method": method}
            for method, sea in (("tuned", 10.0), ("accurate", 5.0), ("seds", 30.0))
            for shape in ("Angle", "GShape") for seed in (0, 1)]
    for r in rows:
        r["certificate"]["vdot_over_v_max"] = -0.1
    (tmp_path / "results.json").write_text(json.dumps({"means": {}, "per_shape": rows}))
    assert _run_report_only(tmp_path) == 0
    run = json.loads((tmp_path / "results.json").read_text())
    assert len(run["per_shape"]) == len(rows)
    assert {m: run["means"][m]["sea"] for m in run["means"]} == {"tuned": 10.0, "accurate": 5.0, "seds": 30.0}
    assert "| accurate |" in (tmp_path / "README.md").read_text()
    # A selection that would drop rows from the file is refused, and the file is left as it was.
    assert _run_report_only(tmp_path, "--preset", "tuned") == 2
    assert "would drop 8 of its rows (['accurate', 'seds'])" in capsys.readouterr().err
    assert len(json.loads((tmp_path / "results.json").read_text())["per_shape"]) == len(rows)


def test_against_names_the_shapes_worse_by_more_than_their_seed_spread():
    from robot_app.benchmarks.lasa import compare_to_baseline

    def rows(seas_by_shape):
        return [_full_row(shape, k, sea) for shape, seas in seas_by_shape.items() for k, sea in enumerate(seas)]

    # A: +1 with a spread of 2 (kept); B: +3 with a spread of 1 (worse); C: lower (better); D: baseline only.
    baseline = rows({"A": (8.0, 12.0), "B": (19.0, 21.0), "C": (30.0, 30.0), "D": (1.0, 1.0)})
    new = rows({"A": (9.0, 13.0), "B": (22.0, 24.0), "C": (20.0, 20.0)})
    c = compare_to_baseline(new, baseline, "tuned")
    assert c["shapes"] == ["A", "B", "C"]
    assert c["mean_new"] == pytest.approx((11.0 + 23.0 + 20.0) / 3)
    assert c["mean_baseline"] == pytest.approx((10.0 + 20.0 + 30.0) / 3)
    assert c["better"] == 1
    # B's spread: both runs have std 1 over their two seeds.
    assert c["worse"] == [("B", 23.0, 20.0, pytest.approx(1.0))]
    # A one-seed baseline has no spread of its own: the new run's spread stands for the shape.
    one_seed = [r for r in baseline if r["seed"] == 0]
    assert [w[0] for w in compare_to_baseline(new, one_seed, "tuned")["worse"]] == ["A", "B"]
    assert compare_to_baseline(new, [{**r, "method": "seds"} for r in baseline], "tuned") is None


def test_report_only_against_a_baseline_prints_and_writes_the_list(tmp_path, capsys):
    import json

    def rows(sea_b):
        out = [{**_full_row(shape, seed, sea), "method": "tuned"}
               for shape, sea in (("Angle", 10.0), ("GShape", sea_b)) for seed in (0, 1)]
        for r in out:
            r["certificate"]["vdot_over_v_max"] = -0.1
        return out

    (tmp_path / "base").mkdir()
    (tmp_path / "base" / "results.json").write_text(json.dumps({"means": {}, "per_shape": rows(20.0)}))
    (tmp_path / "results.json").write_text(json.dumps({"means": {}, "per_shape": rows(25.0)}))
    assert _run_report_only(tmp_path, "--against", str(tmp_path / "base")) == 0
    printed = capsys.readouterr().out
    assert "tuned: 17.5 against 15.0 on 2 shapes (+16.7 %)" in printed
    assert "| GShape | 25.0 | 20.0 | +5.0 | 0.0 |" in printed
    assert "| GShape | 25.0 | 20.0 | +5.0 | 0.0 |" in (tmp_path / "README.md").read_text()
    assert _run_report_only(tmp_path, "--against", str(tmp_path / "missing.json")) == 2
    assert "missing.json" in capsys.readouterr().err


def test_report_only_computes_a_metric_missing_from_older_rows_from_their_model_files(tmp_path, capsys):
    import json

    from robot_app.cli import main

    args = ["benchmark", "lasa", "--shapes", "Line", "--preset", "tuned", "--seeds", "0", "--jobs", "1",
            "--out", str(tmp_path)] + [a for q in QUICK for a in ("--set", q)]
    assert main(args) == 0
    path = tmp_path / "results.json"
    run = json.loads(path.read_text())
    row = run["per_shape"][0]
    measured = row["frechet"], [d["frechet"] for d in row["per_demo"]]
    assert 0 < measured[0] < 100  # mm: the reproductions of a quick fit run near their demos
    for r in [row, *row["per_demo"]]:
        del r["frechet"]
    path.write_text(json.dumps(run))
    assert _run_report_only(tmp_path) == 0
    assert "computed frechet for rows written before the metric existed" in capsys.readouterr().out
    again = json.loads(path.read_text())["per_shape"][0]
    assert (again["frechet"], [d["frechet"] for d in again["per_demo"]]) == measured
    assert again["sea"] == row["sea"]
