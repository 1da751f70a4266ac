"""The LASA benchmark's bookkeeping: merging a partial rerun into earlier results."""

from robot_app.benchmarks.lasa import _merge


def _row(method, shape, sea):
    return {"method": method, "shape": shape, "sea": sea}


def test_update_replaces_only_the_rows_run_again():
    earlier = [_row("tuned", "Angle", 1.0), _row("tuned", "GShape", 2.0), _row("seds", "Angle", 3.0)]
    new = [_row("tuned", "GShape", 20.0), _row("clfdm", "Angle", 4.0)]
    results, methods, shapes = _merge(earlier, new)
    by_key = {(r["method"], r["shape"]): r["sea"] for r in results}
    assert by_key == {("tuned", "Angle"): 1.0, ("tuned", "GShape"): 20.0, ("seds", "Angle"): 3.0,
                      ("clfdm", "Angle"): 4.0}
    assert methods == ["tuned", "seds", "clfdm"]  # the benchmark's own order
    assert sorted(shapes) == ["Angle", "GShape"]
