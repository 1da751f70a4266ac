"""`benchmark learn`: real `learn` processes timed, their printed split parsed, the files written."""

import json
import subprocess
import sys

from robot_app.benchmarks.learn import parse_split, summarise, target_median_wall_s

PRINTED_ROUNDING_S = 0.05  # learn prints its split with one decimal
SHORT = ["--set", "train.warmup_iterations=20", "--set", "train.iterations=30", "--set", "train.min_iterations=10"]


def test_parse_split_reads_learns_time_line():
    out = ("wrote m.pt, m.train.csv\n"
           "time (wall s): startup 2.5, energy 3.7, dynamics 4.8, certificate 2.6, files in place 13.7 "
           "(startup and files in place: since process start)\n")
    assert parse_split(out) == {"startup": 2.5, "energy": 3.7, "dynamics": 4.8, "certificate": 2.6,
                                "files in place": 13.7}
    assert parse_split("no such line") == {}


def test_benchmark_learn_times_each_shape_in_its_own_process(tmp_path):
    out = tmp_path / "res"
    proc = subprocess.run([sys.executable, "-m", "robot_app", "benchmark", "learn", "--shapes", "Angle",
                           "--out", str(out), *SHORT], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    r = json.loads((out / "results.json").read_text())
    assert [row["shape"] for row in r["rows"]] == ["Angle"]
    for row in r["rows"]:
        assert row["returncode"] == 0
        assert set(row["split_s"]) >= {"startup", "energy", "dynamics", "certificate", "files in place"}
        # the process outlives its last file (the split is printed to 0.1 s), and the phases fit inside it
        assert row["split_s"]["files in place"] <= row["wall_s"] + PRINTED_ROUNDING_S
        assert row["split_s"]["energy"] + row["split_s"]["dynamics"] < row["wall_s"]
        assert row["iterations"] == {"energy": 20, "dynamics": 30}
        assert row["cpu_s"] > 0
    assert r["median_wall_s"] == r["rows"][0]["wall_s"]
    assert r["overrides"] == SHORT[1::2]
    assert "| Angle |" in (out / "table.md").read_text()


def test_accurate_is_held_to_its_own_budget():
    rows = [{"wall_s": w, "cpu_s": w, "returncode": 0, "certified": True} for w in (20.0, 25.0, 35.0)]
    accurate = summarise(rows, target_median_wall_s("accurate"))
    default = summarise(rows, target_median_wall_s("tuned"))
    assert (accurate["target_median_wall_s"], accurate["target_met"]) == (30.0, True)
    assert (default["target_median_wall_s"], default["target_met"]) == (10.0, False)
    assert accurate["median_wall_s"] == 25.0
    failed = summarise([*rows, {"wall_s": 1.0, "cpu_s": 1.0, "returncode": 1}], 30.0)
    assert not failed["target_met"]  # a shape that failed never meets the target
