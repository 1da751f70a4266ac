"""A recording killed mid-episode keeps every finished episode and the samples of the current one."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from sim_fixtures import write_default_calibration

from robot_app.io.demos import load_trajectories, read_demo

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_killed_recording_leaves_readable_files(tmp_path, sig):
    cal = write_default_calibration(tmp_path / "board.json")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "robot_app", "record", "--source", "lasa:GShape", "--calibration", str(cal),
           "--demos-dir", str(tmp_path / "demos"), "--quiet"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    folder = tmp_path / "demos" / "GShape"
    deadline = time.monotonic() + 60
    while not (folder / "demo_000.npz").exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "first episode never finished"
        time.sleep(0.02)
    time.sleep(0.2)  # well inside the second episode (>= 5 s of sim at ~10x real time)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    meta = json.loads((folder / "meta.json").read_text())
    assert [e["partial"] for e in meta["episodes"]] == [False, True]
    partial = read_demo(folder / meta["episodes"][1]["file"], 100.0)
    assert meta["episodes"][1]["file"] == "demo_001_partial.npz"
    assert 2 <= len(partial["t_s"]) == meta["episodes"][1]["samples"]
    assert np.all(np.isfinite(partial["q_rad"]))
    trajs, _ = load_trajectories(folder)  # the learner sees only the complete episode
    assert len(trajs) == 1
    assert not list(folder.glob(".*.tmp"))  # no half-written temporary files
    # recording again extends after the partial episode instead of overwriting it
    out = subprocess.run([*cmd[:5], "lasa:GShape:1", *cmd[6:]], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert (folder / "demo_002.npz").exists() and (folder / "demo_001_partial.npz").exists()
