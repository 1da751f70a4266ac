"""Bad execute inputs give a one-line error before the arm moves and write nothing."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from sim_fixtures import default_calibration, write_default_calibration

from robot_app.cli import main
from robot_app.ds.config import ModelConfig
from robot_app.ds.model import LyapunovDS, LyapunovNet
from robot_app.geometry import BoardFrame
from robot_app.io.calibration import save_calibration


def _model_file(path, dim=2, certificate=None):
    """An untrained (randomly initialised) Lyapunov DS saved as a real model file."""
    torch.manual_seed(0)
    net = LyapunovNet(ModelConfig(dim=dim, width=8, n_width=8)).double()
    LyapunovDS(net, np.zeros(dim), np.full(dim, 0.1), "m", certificate=certificate,
               provenance={"source": "untrained test model"}).save(path)
    return path


@pytest.fixture()
def cell(tmp_path):
    return tmp_path, write_default_calibration(tmp_path / "board.json"), _model_file(tmp_path / "m.pt")


def _execute_error(capsys, tmp, *args):
    code = main(["execute", *args, "--runs-dir", str(tmp / "runs"), "--no-video", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err
    assert not (tmp / "runs").exists(), "an error must write nothing"
    return err


def test_missing_calibration(cell, capsys):
    tmp, _, model = cell
    err = _execute_error(capsys, tmp, str(model), "--allow-uncertified", "--start", "0,0", "--calibration", str(tmp / "none.json"))
    assert "none.json" in err and "run `python -m robot_app calibrate` first" in err


def test_model_of_the_wrong_dimension(cell, capsys):
    tmp, cal, _ = cell
    model3 = _model_file(tmp / "m3.pt", dim=3, certificate={"passed": True})
    err = _execute_error(capsys, tmp, str(model3), "--start", "0,0", "--calibration", str(cal))
    assert "m3.pt" in err and "state dimension 3" in err and "2-D" in err


def test_uncertified_model_is_refused_without_force(cell, capsys):
    tmp, cal, model = cell
    err = _execute_error(capsys, tmp, str(model), "--start", "0,0", "--calibration", str(cal))
    assert "no stability certificate" in err and "--allow-uncertified" in err
    failed = _model_file(tmp / "failed.pt", certificate={"passed": False})
    assert "failed its stability certificate" in _execute_error(capsys, tmp, str(failed), "--start", "0,0",
                                                                "--calibration", str(cal))


def test_not_a_model_file(cell, capsys):
    tmp, cal, _ = cell
    bad = tmp / "bad.pt"
    bad.write_bytes(b"not a model")
    assert "bad.pt" in _execute_error(capsys, tmp, str(bad), "--start", "0,0", "--calibration", str(cal))


def test_start_off_the_board(cell, capsys):
    tmp, cal, model = cell
    err = _execute_error(capsys, tmp, str(model), "--allow-uncertified", "--start", "0.1,0.1", "--start", "0.4,0",
                         "--calibration", str(cal))
    assert "start 1 (u, v) = (0.400, 0.000) m is outside the 0.50 x 0.40 m board" in err


def test_unreachable_start_is_reported_before_moving(cell, capsys):
    tmp, _, model = cell
    c = default_calibration()
    big = BoardFrame(c.board.T_world_board, (1.6, 1.2))  # a huge board: its corners are out of reach
    save_calibration(tmp / "big.json", replace(c, board=big, sim_board=big))
    err = _execute_error(capsys, tmp, str(model), "--allow-uncertified", "--start", "0.75,0.55", "--calibration", str(tmp / "big.json"))
    assert "start 0 (u, v) = (0.750, 0.550) m is not reachable" in err


def test_no_start_points(cell, capsys):
    tmp, cal, model = cell
    assert "no start points" in _execute_error(capsys, tmp, str(model), "--allow-uncertified", "--calibration", str(cal))


def test_from_demos_without_demos(cell, capsys):
    tmp, cal, model = cell
    err = _execute_error(capsys, tmp, str(model), "--allow-uncertified", "--from-demos", "--calibration", str(cal))
    assert "--from-demos" in err and "untrained test model" in err
