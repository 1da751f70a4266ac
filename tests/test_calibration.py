"""Touch calibration recovers a board pose it was not told; the file validates."""

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from sim_fixtures import kinematics

from robot_app.cli import main
from robot_app.errors import UserError
from robot_app.geometry import BoardFrame, upright_board_transform
from robot_app.io.calibration import load_calibration, save_calibration
from robot_app.sim.calibrate import calibrate_board, fit_plane, touch_points_board
from robot_app.sim.scene import Scene, SceneConfig, default_board

NORMAL_TOL_DEG = 0.5
OFFSET_TOL_M = 1e-3


def _angle_deg(a, b):
    return np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0)))


def test_plane_fit_recovers_a_noisy_plane():
    rng = np.random.default_rng(3)
    n = np.array([0.2, -0.3, 0.9])
    n /= np.linalg.norm(n)
    basis = np.linalg.svd(n[None])[2][1:]
    pts = rng.uniform(-0.2, 0.2, (50, 2)) @ basis + 0.7 * n + rng.normal(0, 1e-5, (50, 1)) * n
    c, n_fit, res = fit_plane(pts)
    assert _angle_deg(abs(n_fit @ n) * n, n) < 1e-3 and abs(abs(n_fit @ n) - 1) < 1e-6
    assert_allclose(c @ n, 0.7, atol=1e-5)
    assert np.sqrt(np.mean(res**2)) < 2e-5


def test_touch_points_spread_over_the_board():
    for n in (3, 4, 5, 7, 100):
        pts = touch_points_board((0.5, 0.4), n)
        assert pts.shape == (n, 2)
        assert np.all(np.abs(pts) <= [0.25, 0.2])
        assert np.linalg.matrix_rank(np.column_stack([pts, np.ones(n)])) == 3  # not collinear
    for n in (2, 101):
        with pytest.raises(UserError, match=f"--points {n}: between 3 \\(a plane\\) and 100"):
            touch_points_board((0.5, 0.4), n)


def test_calibration_finds_a_board_at_an_unknown_pose():
    truth = BoardFrame(upright_board_transform([0.585, -0.02, 0.735], tilt_deg=26.0, yaw_deg=-5.0), (0.5, 0.4))
    nominal = default_board()  # all the procedure is told
    assert _angle_deg(truth.normal_world, nominal.normal_world) > 5.0
    with Scene(SceneConfig(board=truth)) as scene:
        cal = calibrate_board(scene, kinematics(), nominal, n_points=4)
    assert _angle_deg(cal.board.normal_world, truth.normal_world) <= NORMAL_TOL_DEG
    assert abs((cal.board.origin_world - truth.origin_world) @ truth.normal_world) <= OFFSET_TOL_M
    # every touched point lies on the true board surface
    assert np.abs(truth.world_to_board_uvw(cal.points_base_m)[:, 2]).max() <= OFFSET_TOL_M
    assert cal.sim_board is truth


def test_missing_board_is_a_clear_error():
    far = BoardFrame(upright_board_transform([0.75, 0.0, 0.75], tilt_deg=20.0), (0.5, 0.4))
    with Scene(SceneConfig(board=far)) as scene, pytest.raises(UserError, match="no contact"):
        calibrate_board(scene, kinematics(), default_board(), n_points=3)


def test_file_round_trip_and_errors(tmp_path):
    from sim_fixtures import default_calibration

    cal = default_calibration()
    path = tmp_path / "board.json"
    save_calibration(path, cal)
    back = load_calibration(path)
    assert_allclose(back.board.T_world_board, cal.board.T_world_board)
    assert_allclose(back.points_base_m, cal.points_base_m)
    assert back.sim_board is not None and back.pen_offset_m == cal.pen_offset_m
    doc = json.loads(path.read_text())
    assert doc["schema_version"] == 1 and len(doc["fit"]["points_base_m"]) == 5 and "created_utc" in doc

    with pytest.raises(UserError, match="run `python -m robot_app calibrate`"):
        load_calibration(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(UserError, match="bad.json: not valid JSON"):
        load_calibration(bad)
    doc["schema_version"] = 99
    bad.write_text(json.dumps(doc))
    with pytest.raises(UserError, match="schema version 99"):
        load_calibration(bad)
    doc["schema_version"] = 1
    doc["board"]["T_base_board"][0][0] = 5.0
    bad.write_text(json.dumps(doc))
    with pytest.raises(UserError, match="invalid board.T_base_board"):
        load_calibration(bad)


def test_calibrate_command_writes_the_file_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "calibration" / "board.json"
    assert main(["calibrate", "-o", str(out), "--points", "3", "--quiet"]) == 0
    cal = load_calibration(out)
    assert _angle_deg(cal.board.normal_world, default_board().normal_world) <= NORMAL_TOL_DEG
    assert "wrote" in capsys.readouterr().out
    assert main(["calibrate", "-o", str(out), "--points", "3", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--force" in err
