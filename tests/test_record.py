"""A short LASA-guided recording: files validate and hold what the robot measured."""

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from sim_fixtures import default_calibration, kinematics, write_default_calibration

from robot_app.cli import main
from robot_app.geometry import point_to_polyline_distance
from robot_app.io.demos import REQUIRED_ARRAYS, load_trajectories, read_demo, read_meta
from robot_app.sim.guide import lasa_guides

SHORT = "lasa:Angle:0"  # the shortest LASA stroke (2.45 s)


@pytest.fixture()
def cell(tmp_path):
    cal = write_default_calibration(tmp_path / "board.json")
    return tmp_path, cal


def _record(tmp, cal, *extra):
    return main(["record", "--source", SHORT, "--demos-dir", str(tmp / "demos"), "--calibration", str(cal),
                 "--quiet", *extra])


def test_short_recording_validates_and_matches_the_robot(cell, capsys):
    tmp, cal_path = cell
    assert _record(tmp, cal_path) == 0
    assert "recorded 1 demo(s)" in capsys.readouterr().out
    folder = tmp / "demos" / "Angle"
    trajs, meta = load_trajectories(folder)
    assert len(trajs) == 1
    a = read_demo(folder / "demo_000.npz", 100.0)
    K = len(a["t_s"])
    for name, tail in REQUIRED_ARRAYS.items():
        assert a[name].shape == (K, *tail)
    # rate: exactly 100 Hz, never another
    assert_allclose(np.diff(a["t_s"]), 0.01, atol=1e-12)
    assert meta["sample_rate_hz"] == 100.0 and meta["sim_rate_hz"] == 1000.0
    # metadata
    for key in ("schema_version", "robot", "calibration", "guide", "created_utc", "velocity_source", "arrays"):
        assert key in meta
    assert meta["robot"]["urdf"].endswith("franka_panda/panda.urdf")
    assert meta["episodes"][0]["source"] == SHORT and meta["episodes"][0]["partial"] is False
    assert meta["arrays"]["p_board_m"].startswith("m")
    # stored tip = Pinocchio FK of the stored joint angles; board coords = that tip in the board frame
    kin, board = kinematics(), default_calibration().board
    assert_allclose(kin.tip_positions(a["q_rad"]), a["tip_world_m"], atol=1e-9)
    assert_allclose(board.world_to_board(a["tip_world_m"]), a["p_board_m"], atol=1e-9)
    v = np.array([board.velocity_world_to_board(kin.tip_velocity(q, dq)) for q, dq in zip(a["q_rad"], a["dq_rad_s"])])
    assert_allclose(v, a["v_board_m_s"], atol=1e-9)
    # units are metres: the trajectory is the LASA shape scaled onto the board, within 1 mm of the guide
    guide = lasa_guides("Angle:0")[0]
    dense = guide.position(np.linspace(0, guide.duration_s, 3000))
    assert point_to_polyline_distance(a["p_board_m"], dense).max() < 1e-3
    assert np.abs(a["w_board_m"]).max() < 0.5e-3
    assert_allclose(trajs[0].x, a["p_board_m"])
    # velocities integrate to the positions (units m/s)
    from scipy.integrate import cumulative_trapezoid

    p_int = a["p_board_m"][0] + cumulative_trapezoid(a["v_board_m_s"], a["t_s"], axis=0, initial=0.0)
    assert np.abs(p_int - a["p_board_m"]).max() < 0.2e-3


def test_existing_skill_is_extended_not_overwritten_and_force_replaces(cell, capsys):
    tmp, cal_path = cell
    assert _record(tmp, cal_path, "--noise", "1", "--seed", "7") == 0
    assert _record(tmp, cal_path, "--noise", "1", "--seed", "7") == 0
    folder = tmp / "demos" / "Angle"
    a0, a1 = (read_demo(folder / f"demo_00{i}.npz") for i in (0, 1))
    # same seed -> the same demo (deterministic simulation, seeded noise)
    for k in a0:
        assert_allclose(a0[k], a1[k], atol=0, rtol=0)
    assert len(read_meta(folder)["episodes"]) == 2
    assert _record(tmp, cal_path, "--seed", "1", "--force") == 0
    assert sorted(p.name for p in folder.glob("demo_*")) == ["demo_000.npz"]
    assert len(read_meta(folder)["episodes"]) == 1
    assert read_meta(folder)["episodes"][0]["noise"] == 0.0


def test_show_writes_a_png_and_summary(cell, capsys):
    tmp, cal_path = cell
    assert _record(tmp, cal_path) == 0
    folder = tmp / "demos" / "Angle"
    assert main(["show", str(folder), "-o", str(tmp / "s.png")]) == 0
    out = capsys.readouterr().out
    assert "1 complete + 0 partial" in out and "100 Hz" in out
    assert (tmp / "s.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_csv_stroke_is_recorded(cell, tmp_path):
    tmp, cal_path = cell
    csv = tmp / "stroke.csv"
    csv.write_text("u_m,v_m\n-0.05,0.0\n0.0,0.03\n0.05,0.0\n")
    assert main(["record", "--source", str(csv), "--demos-dir", str(tmp / "demos"), "--calibration", str(cal_path),
                 "--speed", "0.15", "--quiet"]) == 0
    trajs, meta = load_trajectories(tmp / "demos" / "stroke")
    assert_allclose(trajs[0].x[0], [-0.05, 0.0], atol=2e-4)
    assert_allclose(trajs[0].x[-1], [0.05, 0.0], atol=2e-4)
    assert json.loads((tmp / "demos" / "stroke" / "meta.json").read_text())["guide"]["speed_m_s"] == 0.15
