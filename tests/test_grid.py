"""The convergence map: ``execute --grid N`` on a small real model, checked against single-start runs."""

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from report_fixtures import SPEED_SCALE, tiny_model_file
from sim_fixtures import write_default_calibration

from robot_app.cli import main
from robot_app.errors import UserError
from robot_app.board_model import default_placement, load_board_model
from robot_app.modes.execute import ExecuteRequest, run_execute
from robot_app.modes.grid import (GridInputs, GridSettings, close_contexts, decimate_log, grid_points, grid_run_parts,
                            merge_logs, run_grid_start)

BOARD_M = (0.5, 0.4)
TIME_LIMIT_S = 4.0


def test_grid_points_are_the_cell_centres():
    p = grid_points(4, BOARD_M)
    assert p.shape == (16, 2)
    assert_allclose(np.unique(p[:, 0]), [-0.1875, -0.0625, 0.0625, 0.1875])
    assert_allclose(np.unique(p[:, 1]), [-0.15, -0.05, 0.05, 0.15])
    assert_allclose(p.mean(axis=0), 0.0, atol=1e-12)
    assert_allclose(grid_points(1, BOARD_M), [[0.0, 0.0]])
    with pytest.raises(UserError, match="--grid 0"):
        grid_points(0, BOARD_M)


def test_decimate_and_merge_logs():
    a = {"t_s": np.arange(25) * 1e-3, "start": np.zeros(25, dtype=np.int32), "x": np.arange(25.0)}
    d = decimate_log(a, 10)
    assert_allclose(d["x"], [0, 10, 20, 24])
    m = merge_logs([d, d])
    assert_allclose(m["start"], [0, 0, 0, 0, 1, 1, 1, 1])
    assert np.all(np.diff(m["t_s"]) > 0)
    kept, metrics, logs, rollouts, skipped = grid_run_parts(
        np.zeros((3, 2)), [{"metrics": 1, "log": d, "rollout": 0}, {"skipped": "why", "cpu_s": 0.0},
                           {"metrics": 2, "log": d, "rollout": 0}])
    assert kept == [0, 2] and metrics == [1, 2] and skipped == [(1, "why")]


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("grid")
    return tmp, write_default_calibration(tmp / "board.json"), tiny_model_file(tmp / "tiny.pt")


def test_a_start_off_the_board_is_skipped_with_its_reason(cell):
    tmp, cal, model = cell
    placement = default_placement(load_board_model(model, allow_uncertified=True))
    settings = GridSettings(scale=placement.scale_m_per_unit, goal_board_m=tuple(placement.goal_board_m))
    try:
        r = run_grid_start(GridInputs.from_files(model, cal), (0.3, 0.0), settings)
    finally:
        close_contexts()
    assert set(r) == {"skipped", "cpu_s"} and "outside" in r["skipped"] and "board" in r["skipped"]


def test_grid_run_in_two_processes_matches_single_start_runs(cell, capsys):
    tmp, cal, model = cell
    code = main(["execute", str(model), "--grid", "2", "--calibration", str(cal), "--runs-dir", str(tmp / "runs"),
                 "--name", "grid", "--allow-uncertified", "--time-limit", str(TIME_LIMIT_S), "--speed-scale", str(SPEED_SCALE),
                 "--workers", "2", "--quiet"])
    out = capsys.readouterr().out
    assert code == 0, out
    folder = tmp / "runs" / "grid"
    s = json.loads((folder / "summary.json").read_text())
    g = s["grid"]
    assert g["n"] == 2 and g["requested"] == 4 and g["executed"] + g["skipped"] == 4
    assert len(s["starts"]) == g["executed"] and len(s["skipped_starts"]) == g["skipped"]
    assert g["wall_s"] > 0 and g["cpu_s_workers"] > 0
    assert not list(folder.glob("*.mp4")), "no video by default"
    html = (folder / "report.html").read_text()
    assert 'src="report/grid_map.png"' in html and (folder / "report" / "grid_map.png").stat().st_size > 10_000
    assert "grid" in (tmp / "runs" / "index.html").read_text()
    # y_dot = -y converges from every start on the board
    assert all(st["converged"] for st in s["starts"])
    # the grid's first start, run on its own by the ordinary execute: the same outcome
    first = s["starts"][0]
    alone = run_execute(ExecuteRequest(model_path=model, starts=(tuple(first["start_board_m"]),), calibration_path=cal,
                                       runs_root=tmp / "runs", name="alone", allow_uncertified=True, video=False, report=False,
                                       progress=False, time_limit_s=TIME_LIMIT_S, speed_scale=SPEED_SCALE),
                        print_fn=lambda *_: None)["starts"][0]
    for key in ("converged", "time_to_converge_s", "final_error_mm", "max_deviation_from_rollout_mm",
                "max_off_plane_mm", "peak_joint_speed_ratio"):
        assert first[key] == pytest.approx(alone[key], rel=1e-6, abs=1e-9), key
    # the decimated log still holds every start from its field phase on
    with np.load(folder / "log.npz") as z:
        assert sorted(set(z["start"].tolist())) == list(range(g["executed"]))
        assert np.all(np.diff(z["t_s"]) > 0)


def test_grid_refuses_explicit_starts(cell, capsys):
    tmp, cal, model = cell
    code = main(["execute", str(model), "--grid", "2", "--start", "0.1,0.1", "--calibration", str(cal),
                 "--runs-dir", str(tmp / "runs2"), "--allow-uncertified", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("error: --grid") and "\n" not in err
    assert not (tmp / "runs2").exists()


def test_batched_rollouts_equal_one_start_at_a_time():
    """The grid integrates all starts' rollouts at once; converged ones stop, slow ones go on."""
    from robot_app.robot.paths import rollout_to_goal

    A = np.array([[1.0, -0.5], [0.5, 1.0]])

    def field(x):  # a spiral sink, 20x slower where |u| > 0.15
        return -x @ A.T * np.where(np.abs(x[:, :1]) > 0.15, 0.05, 1.0)

    x0 = np.random.default_rng(0).uniform(-0.2, 0.2, size=(12, 2))
    batch = rollout_to_goal(field, x0, np.zeros(2), 0.005, 30.0, 1e-3)
    for x, path in zip(x0, batch):
        alone = rollout_to_goal(field, x[None], np.zeros(2), 0.005, 30.0, 1e-3)[0]
        assert_allclose(path, alone, rtol=0, atol=1e-15)
        assert np.linalg.norm(path[-1]) <= 1e-3 < np.linalg.norm(path[-2])
    assert len({len(p) for p in batch}) > 3


def _grid_request(cell, name, **kw):
    tmp, cal, model = cell
    return ExecuteRequest(model_path=model, grid=2, calibration_path=cal, runs_root=tmp / "runs", name=name,
                          allow_uncertified=True, video=False, report=False, progress=False, time_limit_s=TIME_LIMIT_S,
                          speed_scale=SPEED_SCALE, workers=2, **kw)


@pytest.mark.xdist_group("ray")
def test_grid_on_ray_gives_the_process_pool_results_value_for_value(cell, local_ray):
    tmp = cell[0]
    local = run_execute(_grid_request(cell, "local"), print_fn=lambda *_: None)
    remote = run_execute(_grid_request(cell, "ray", executor="ray"), print_fn=lambda *_: None)
    assert remote["grid"]["executor"] == "ray" and local["grid"]["executor"] == "process"
    assert remote["skipped_starts"] == local["skipped_starts"]
    assert len(remote["starts"]) == len(local["starts"]) > 0
    for a, b in zip(local["starts"], remote["starts"]):  # everything but the wall-clock timings
        assert {k: v for k, v in a.items() if k != "control_step"} == {k: v for k, v in b.items() if k != "control_step"}
    timings = {"step_s", "field_s", "kinematics_s", "solve_s"}
    with np.load(tmp / "runs" / "local" / "log.npz") as za, np.load(tmp / "runs" / "ray" / "log.npz") as zb:
        assert za.files == zb.files
        for k in set(za.files) - timings:
            np.testing.assert_array_equal(za[k], zb[k], err_msg=k)


def test_grid_inputs_carry_the_files_so_a_job_needs_none_of_them(cell, tmp_path, monkeypatch):
    """A worker elsewhere has neither file: the job opens the bytes it was sent."""
    _, cal, model = cell
    inputs = GridInputs.from_files(model, cal)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    placement = default_placement(load_board_model(model, allow_uncertified=True))
    settings = GridSettings(scale=placement.scale_m_per_unit, goal_board_m=tuple(placement.goal_board_m),
                            time_limit_s=TIME_LIMIT_S, speed_scale=SPEED_SCALE)
    try:
        r = run_grid_start(inputs, (0.0, 0.05), settings)
    finally:
        close_contexts()
    assert r["metrics"]["converged"] and len(r["rollout"]) > 1
    with pytest.raises(UserError, match="missing.pt"):
        GridInputs.from_files(tmp_path / "missing.pt", cal)
