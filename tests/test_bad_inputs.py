"""Bad inputs give one-line errors naming the problem and write nothing."""

import json

import numpy as np
import pytest
from sim_fixtures import default_calibration, write_default_calibration

from robot_app.cli import main
from robot_app.errors import UserError
from robot_app.geometry import BoardFrame
from robot_app.io.atomic import write_npz_atomic
from robot_app.io.calibration import save_calibration
from robot_app.io.demos import load_trajectories


@pytest.fixture()
def cell(tmp_path):
    return tmp_path, write_default_calibration(tmp_path / "board.json")


def _record_error(capsys, tmp, cal, *args):
    code = main(["record", "--demos-dir", str(tmp / "demos"), "--calibration", str(cal), "--quiet", *args])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err
    assert not (tmp / "demos").exists(), "an error must write nothing"
    return err


def test_unknown_shape(cell, capsys):
    tmp, cal = cell
    assert "unknown LASA shape 'Gshape' (did you mean GShape?)" in _record_error(capsys, tmp, cal, "--source", "lasa:Gshape")
    assert "demos 0..6, not 9" in _record_error(capsys, tmp, cal, "--source", "lasa:GShape:9")


@pytest.mark.parametrize("text, problem", [
    ("t_s,u_m,v_m\n0,0,0\n0.1,abc,0\n", "non-numeric value"),
    ("t_s,u_m,v_m\n0,0,0\n0.1,0.01\n", "rows do not all have 3 columns"),
    ("t_s,u_m,v_m\n0,0,0\n0,0.01,0\n", "t_s is not strictly increasing"),
    ("x,y,z,w\n0,0,0,0\n1,1,1,1\n", "header x,y,z,w is not"),
    ("u_m,v_m\n0.01,0.02\n", "need at least 2"),
    ("u_m,v_m\n0.01,0.02\n0.01,0.02\n", "zero length"),
    ("u_m,v_m\nnan,0\n0.1,0\n", "NaN"),
    ("", "is empty"),
])
def test_malformed_csv(cell, capsys, text, problem):
    tmp, cal = cell
    csv = tmp / "bad.csv"
    csv.write_text(text)
    err = _record_error(capsys, tmp, cal, "--source", str(csv))
    assert problem in err and "bad.csv" in err


def test_missing_csv(cell, capsys):
    tmp, cal = cell
    assert "cannot read" in _record_error(capsys, tmp, cal, "--source", str(tmp / "nope.csv"))


def test_stroke_off_the_board(cell, capsys):
    tmp, cal = cell
    err = _record_error(capsys, tmp, cal, "--source", "lasa:Angle:0", "--center", "0.2,0")
    assert "leaves the board" in err


def test_unreachable_stroke(tmp_path, capsys):
    big = default_calibration()
    from dataclasses import replace

    huge = BoardFrame(big.board.T_world_board, (3.0, 3.0))
    cal = tmp_path / "board.json"
    save_calibration(cal, replace(big, board=huge))
    csv = tmp_path / "far.csv"
    csv.write_text("u_m,v_m\n0.0,0.0\n1.2,1.2\n")
    err = _record_error(capsys, tmp_path, cal, "--source", str(csv))
    assert "not reachable" in err


def test_missing_calibration(tmp_path, capsys):
    err = _record_error(capsys, tmp_path, tmp_path / "board.json", "--source", "lasa:Angle")
    assert "run `python -m robot_app calibrate` first" in err


def test_rate_that_does_not_divide_the_simulation(cell, capsys):
    tmp, cal = cell
    assert "does not divide" in _record_error(capsys, tmp, cal, "--source", "lasa:Angle:0", "--rate-hz", "300")


def test_interactive_source_needs_gui(cell, capsys):
    tmp, cal = cell
    assert "--gui" in _record_error(capsys, tmp, cal, "--source", "keyboard")


# ----- the demo loader that `learn` uses ------------------------------------------------------
def _good_folder(tmp_path, K=20):
    folder = tmp_path / "skill"
    t = np.arange(K) / 100.0
    arrays = {"t_s": t, "q_rad": np.zeros((K, 7)), "dq_rad_s": np.zeros((K, 7)), "tip_world_m": np.zeros((K, 3)),
              "p_board_m": np.column_stack([t, t]), "v_board_m_s": np.ones((K, 2))}
    write_npz_atomic(folder / "demo_000.npz", **arrays)
    (folder / "meta.json").write_text(json.dumps({"schema": "robot_app.demos", "schema_version": 1,
                                                  "sample_rate_hz": 100.0, "episodes": []}))
    return folder, arrays


def test_loader_accepts_a_good_folder(tmp_path):
    folder, arrays = _good_folder(tmp_path)
    trajs, meta = load_trajectories(folder)
    assert len(trajs) == 1 and meta["sample_rate_hz"] == 100.0
    np.testing.assert_array_equal(trajs[0].x, arrays["p_board_m"])


@pytest.mark.parametrize("mutate, problem", [
    (lambda a: a.pop("v_board_m_s"), "missing array(s) v_board_m_s"),
    (lambda a: a.update(p_board_m=np.zeros((20, 3))), "'p_board_m' has shape (20, 3)"),
    (lambda a: a.update(q_rad=np.full((20, 7), np.nan)), "'q_rad' contains NaN"),
    (lambda a: a.update(t_s=a["t_s"][::-1].copy()), "not strictly increasing"),
    (lambda a: a.update(t_s=np.arange(20) / 50.0), "not exactly 100 Hz"),
])
def test_loader_rejects_bad_arrays(tmp_path, mutate, problem):
    folder, arrays = _good_folder(tmp_path)
    mutate(arrays)
    write_npz_atomic(folder / "demo_000.npz", **arrays)
    with pytest.raises(UserError) as e:
        load_trajectories(folder)
    assert problem in str(e.value) and "demo_000.npz" in str(e.value)


def test_loader_rejects_bad_folders_and_meta(tmp_path):
    with pytest.raises(UserError, match="demo folder not found"):
        load_trajectories(tmp_path / "none")
    folder, _ = _good_folder(tmp_path)
    (folder / "meta.json").write_text("{")
    with pytest.raises(UserError, match="meta.json: not valid JSON"):
        load_trajectories(folder)
    (folder / "meta.json").write_text(json.dumps({"schema": "robot_app.demos", "schema_version": 2,
                                                  "sample_rate_hz": 100.0}))
    with pytest.raises(UserError, match="schema version 2"):
        load_trajectories(folder)
    (folder / "meta.json").unlink()
    with pytest.raises(UserError, match="meta.json: missing"):
        load_trajectories(folder)
    (folder / "meta.json").write_text(json.dumps({"schema": "robot_app.demos", "schema_version": 1,
                                                  "sample_rate_hz": 100.0}))
    (folder / "demo_000.npz").unlink()
    with pytest.raises(UserError, match="no complete demo_NNN.npz"):
        load_trajectories(folder)
    (folder / "demo_000.npz").write_bytes(b"garbage")
    with pytest.raises(UserError, match="demo_000.npz: not a readable .npz"):
        load_trajectories(folder)


def test_loader_refuses_pickled_arrays(tmp_path):
    folder, arrays = _good_folder(tmp_path)
    np.savez(folder / "demo_000.npz", **{**arrays, "q_rad": np.array([object()] * 20)})
    with pytest.raises(UserError, match="demo_000.npz"):
        load_trajectories(folder)
