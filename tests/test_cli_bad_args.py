"""Bad arguments for every mode: exit status 2, one ``error:`` line, no traceback, nothing written.

Output-path errors must come before any work: within `PATH_ERROR_S` of calling the CLI.
"""

import hashlib
import json
import time

import numpy as np
import pytest
from sim_fixtures import write_default_calibration

from robot_app.cli import main
from robot_app.io.atomic import write_npz_atomic

PATH_ERROR_S = 2.0  # an output-path error is reported within this time, s
RATE_HZ = 100.0


def _skill(folder, p_board_m):
    K = len(p_board_m)
    t = np.arange(K) / RATE_HZ
    write_npz_atomic(folder / "demo_000.npz", t_s=t, q_rad=np.zeros((K, 7)), dq_rad_s=np.zeros((K, 7)),
                     tip_world_m=np.zeros((K, 3)), p_board_m=p_board_m, v_board_m_s=np.zeros((K, 2)))
    (folder / "meta.json").write_text(json.dumps({"schema": "robot_app.demos", "schema_version": 1,
                                                  "sample_rate_hz": RATE_HZ, "episodes": []}))


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """A working folder with a calibration, a model, good and bad skills, and a plain file."""
    from test_execute_errors import _model_file

    root = tmp_path_factory.mktemp("cell")
    (root / "calibration").mkdir()
    write_default_calibration(root / "calibration" / "board.json")
    _model_file(root / "m.pt")
    (root / "empty.pt").write_bytes(b"")
    (root / "README.md").write_text("a file, not a folder\n")
    t = np.arange(40) / RATE_HZ
    _skill(root / "demos" / "s", np.column_stack([t, t]))
    _skill(root / "demos" / "still", np.full((40, 2), 0.01) + np.arange(40)[:, None] * 1e-5)  # moves 0.6 mm
    _skill(root / "demos" / "bad", np.column_stack([t, t]))
    data = (root / "demos" / "bad" / "demo_000.npz").read_bytes()
    (root / "demos" / "bad" / "demo_000.npz").write_bytes(data[:len(data) // 2])  # truncated
    return root


PATH = "path"  # marks an output-path error (timed)
E = "--allow-uncertified"
CASES = [
    # learn
    (PATH, ["learn", "--lasa", "GShape", "-o", "/proc/m.pt"], "-o /proc/m.pt: cannot create files in /proc"),
    (PATH, ["learn", "--lasa", "GShape", "-o", "README.md/m.pt"], "goes through README.md, which is a file"),
    (PATH, ["learn", "--lasa", "GShape", "-o", "y.png"], "-o y.png: expected a .pt file name"),
    (PATH, ["learn", "--lasa", "GShape", "-o", "demos"], "-o demos: is a folder"),
    (PATH, ["learn", "--lasa", "GShape", "-o", "m.pt"], "m.pt: exists; pass --force"),
    (None, ["learn", "--lasa", "GShape", "-o", "n.pt", "--seed", "-1"], "--seed: must be >= 0"),
    (None, ["learn", "--lasa", "GShape", "-o", "n.pt", "--iterations", "0"], "--iterations: must be >= 1"),
    (None, ["learn", "--lasa", "GShape", "-o", "n.pt", "--set", "model.beta=nan"], "must be a finite number"),
    (None, ["learn", "--lasa", "GShape", "-o", "n.pt", "--set", "train.open_rate=0"], "open_rate > 0"),
    (None, ["learn", "--lasa", "GShape", "-o", "n.pt", "--method", "seds"], "--iterations applies to the Lyapunov"),
    (None, ["learn", "--lasa", "GShape", "-o", "n.pt", "--demos", "0,2,0"], "--demos 0,2,0: demo 0 given more than once"),
    (None, ["learn", "demos/still", "-o", "n.pt"], "demo_000.npz: the pen moves only 0.55 mm"),
    (None, ["learn", "demos/bad", "-o", "n.pt"], "demos/bad/demo_000.npz: not a readable .npz file"),
    (None, ["learn", "demos/none", "-o", "n.pt"], "demos/none: demo folder not found"),
    # studio
    (PATH, ["studio", "--runs-dir", "README.md"], "--runs-dir README.md: is a file"),
    (PATH, ["studio", "--trace", "t.txt"], "--trace"),
    (None, ["studio", "--skill", "../up"], "--skill '../up': expected a plain folder name"),
    (None, ["studio", "--port", "70000"], "--port: must be <= 65535"),
    # record
    (PATH, ["record", "--source", "lasa:GShape", "--demos-dir", "README.md"], "--demos-dir README.md: is a file"),
    (PATH, ["record", "--source", "lasa:GShape", "--demos-dir", "/proc/demos"], "cannot create files in /proc"),
    (None, ["record", "--source", "lasa:GShape", "--scale", "0"], "--scale: must be > 0"),
    (None, ["record", "--source", "lasa:GShape", "--scale", "-1"], "--scale: must be > 0"),
    (None, ["record", "--source", "lasa:GShape", "--noise", "100"], "--noise 100: must be between 0 and 3"),
    (None, ["record", "--source", "lasa:GShape", "--noise", "-1"], "--noise -1: must be between 0 and 3"),
    (None, ["record", "--source", "lasa:GShape", "--seed", "-1"], "--seed: must be >= 0"),
    (None, ["record", "--source", "lasa:GShape", "--rate-hz", "0"], "--rate-hz: must be > 0"),
    (None, ["record", "--source", "lasa:GShape:0", "--rate-hz", "0.01"], "--rate-hz 0.01: guide lasa:GShape:0"),
    (None, ["record", "--source", "lasa:GShape", "--center", "nan,0"], "expected finite numbers"),
    (None, ["record", "--source", "lasa:GShape:-1"], "demo index '-1' is not a whole number >= 0"),
    (None, ["record", "--source", "keyboard"], "--source keyboard is interactive: add --gui"),
    (None, ["record", "--source", "browser", "--teleop-speed", "0"], "--teleop-speed: must be between"),
    (None, ["record", "--source", "browser", "--port", "70000"], "--port: must be <= 65535"),
    (PATH, ["record", "--source", "browser", "--trace", "trace.txt"], "--trace trace.txt: expected a .json file"),
    (PATH, ["record", "--source", "browser", "--trace", "/proc/t.json"], "cannot create files in /proc"),
    # execute
    (PATH, ["execute", "m.pt", E, "--start", "0,0", "--runs-dir", "/proc/runs"], "cannot create files in /proc"),
    (PATH, ["execute", "m.pt", E, "--start", "0,0", "--runs-dir", "README.md/r"], "goes through README.md"),
    (None, ["execute", "m.pt", E, "--start", "0,0", "--workers", "0"], "--workers: must be >= 1"),
    (None, ["execute", "m.pt", E, "--start", "0,0", "--workers", "-1"], "--workers: must be >= 1"),
    (None, ["execute", "m.pt", E, "--random", "-1"], "--random: must be >= 0"),
    (None, ["execute", "m.pt", E, "--start", "0,0", "--time-limit", "0"], "--time-limit: must be between 0.001 and 3600"),
    (None, ["execute", "m.pt", E, "--start", "0,0", "--control-hz", "300"], "--control-hz: invalid choice: 300"),
    (None, ["execute", "m.pt", E, "--start", "0,0", "--executor", "ray"], "--executor and --address apply to --grid runs only"),
    (None, ["execute", "m.pt", E, "--start", "0,0", "--push", "1,nan,0"], "expected T_S,DU_M,DV_M"),
    (None, ["execute", "m.pt", E, "--start", "0,0", "--speed-scale", "1e9"], "the field's own path diverges"),
    (None, ["execute", "m.pt", E, "--start", "0,0", "--name", "../x"], "--name '../x': expected a plain folder"),
    (None, ["execute", "m.pt", E, "--start", "0,0", "--video-per-start"], "--video-per-start and --no-video contradict"),
    (None, ["execute", "m.pt", E, "--start", "0.03,0.02", "--push", "1,10,10"], "is outside the 0.50 x 0.40 m board"),
    (None, ["execute", "m.pt", E, "--start", "0.03,0.02", "--push", "0.2,0,0.17"], "its speed limit; push at most"),
    (None, ["execute", "m.pt", "--start", "0,0"], "no stability certificate; run `python -m robot_app certify m.pt`, or pass --allow-uncertified"),
    (None, ["execute", "empty.pt", E, "--start", "0,0"], "empty.pt: not a readable model file"),
    # calibrate
    (PATH, ["calibrate", "-o", "/proc/board.json"], "cannot create files in /proc"),
    (PATH, ["calibrate", "-o", "board.txt"], "-o board.txt: expected a .json file name"),
    (PATH, ["calibrate"], "calibration/board.json: exists; pass --force"),
    (None, ["calibrate", "-o", "new.json", "--points", "2"], "--points: must be >= 3"),
    (None, ["calibrate", "-o", "new.json", "--points", "1000000"], "--points: must be <= 100, got 1000000"),
    (None, ["calibrate", "-o", "new.json", "--board-size", "1e-4,1e-4"], "--board-size 0.0001,0.0001 m: each side"),
    (None, ["calibrate", "-o", "new.json", "--board-size", "6,0.4"], "must be between 0.02 and 5 m"),
    # show
    (PATH, ["show", "demos/s", "-o", "/proc/s.png"], "cannot create files in /proc"),
    (PATH, ["show", "demos/s", "-o", "s.jpg"], "-o s.jpg: expected a .png file name"),
    (None, ["show", "demos/bad", "-o", "bad.png"], "demos/bad/demo_000.npz: not a readable .npz file"),
    (None, ["show", "demos/s/demo_000.npz"], "demos/s/demo_000.npz: demo folder not found"),
    # benchmark
    (PATH, ["benchmark", "lasa", "--out", "/proc/lasa"], "cannot create files in /proc"),
    (PATH, ["benchmark", "record", "--out", "README.md/rec"], "goes through README.md"),
    (PATH, ["benchmark", "execute", "--out", "/proc/ex"], "cannot create files in /proc"),
    (None, ["benchmark", "lasa", "--jobs", "0"], "--jobs: must be >= 1"),
    (None, ["benchmark", "lasa", "--seeds", "-1"], "--seeds expects distinct comma-separated integers >= 0"),
    (None, ["benchmark", "lasa", "--set", "train.lr=inf"], "--set train.lr=inf: must be a finite number"),
    (None, ["benchmark", "execute", "--workers", "0"], "--workers: must be >= 1"),
    (None, ["benchmark", "learn", "--shapes", "Nope", "--out", "res"], "--shapes: unknown LASA shape(s) ['Nope']"),
    (None, ["benchmark", "reference", "--shapes", "Line,Nope", "--out", "ref"], "--shapes: unknown LASA shape(s) ['Nope']"),
    # names too long for the file system, refused before any work
    (PATH, ["learn", "--lasa", "GShape", "-o", "xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx.pt"], "bytes long, at most 200"),
    (PATH, ["calibrate", "-o", "calibration/xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx.json"], "bytes long, at most 200"),
    (PATH, ["execute", "m.pt", E, "--start", "0,0", "--runs-dir", "xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx"], "bytes long, at most 200"),
    (None, ["execute", "m.pt", E, "--start", "0,0", "--name", "xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx"], "--name"),
    (None, ["record", "--source", "lasa:Angle:0", "--skill", "xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx"], "--skill"),
    # sizes and rates bounded
    (None, ["execute", "m.pt", E, "--start", "0,0", "--time-limit", "1e308"], "--time-limit: must be between 0.001 and 3600"),
    (None, ["record", "--source", "s.csv", "--speed", "1e-300"], "--speed: must be between 0.001 and 1"),
    (None, ["learn", "--lasa", "GShape", "-o", "n.pt", "--set", "model.blocks=100000"], "blocks <= 16"),
    (None, ["benchmark", "teleop", "--holds=-1"], "--holds: must be >= 1, got -1"),
    (None, ["benchmark", "teleop", "--taps", "0"], "--taps: must be >= 1, got 0"),
    # demo
    (None, ["demo", "--workers", "0"], "--workers: must be >= 1"),
    (None, ["demo", "--seed", "-1"], "--seed: must be >= 0"),
    (None, ["demo", "--paper", "--shape", "Sshape"], "--paper runs the paper's experiment on Multi_Models_1"),
]


# appended to every row, so that a case wrongly accepted stays short instead of running a full job
SAFETY = {"learn": ["--quiet", "--iterations", "1"], "record": ["--quiet"], "calibrate": ["--quiet"],
          "execute": ["--quiet", "--no-video", "--time-limit", "0.3"]}


def _tree(root) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(root.rglob("*"))}


@pytest.mark.parametrize("kind, argv, expected", CASES, ids=[" ".join(c[1])[:60] for c in CASES])
def test_bad_argument(cell, monkeypatch, capsys, kind, argv, expected):
    monkeypatch.chdir(cell)
    before = _tree(cell)
    t0 = time.perf_counter()
    try:
        code = main([*argv, *SAFETY.get(argv[0], [])])
    except SystemExit as e:  # argparse
        code = e.code
    elapsed_s = time.perf_counter() - t0
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    assert expected in err, err
    assert _tree(cell) == before, "a refused command must not create or change any file"
    if kind == PATH:
        assert elapsed_s < PATH_ERROR_S, f"output-path error after {elapsed_s:.2f} s"


@pytest.mark.parametrize("argv, video", [([], True), (["--no-video"], False), (["--grid", "3"], False),
                                         (["--grid", "3", "--video"], True), (["--grid", "3", "--video-per-start"], True),
                                         (["--video-per-start"], True)])
def test_which_execute_runs_render_a_video(argv, video):
    """``--grid N --video-per-start`` asks for videos: it once rendered none, silently."""
    from robot_app.cli import _wants_video, build_parser

    assert _wants_video(build_parser().parse_args(["execute", "m.pt", *argv])) is video
