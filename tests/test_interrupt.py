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
    time.sleep(0.1)  # inside the next episode (GShape episodes are >= 4.7 s of sim; recording runs 8-15x real time)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    meta = json.loads((folder / "meta.json").read_text())
    flags = [e["partial"] for e in meta["episodes"]]  # on a loaded machine the kill may land in episode 3
    assert len(flags) >= 2 and flags[-1] and not any(flags[:-1])
    last = meta["episodes"][-1]
    partial = read_demo(folder / last["file"], 100.0)
    assert last["file"] == f"demo_{len(flags) - 1:03d}_partial.npz"
    assert 2 <= len(partial["t_s"]) == last["samples"]
    assert np.all(np.isfinite(partial["q_rad"]))
    trajs, _ = load_trajectories(folder)  # the learner sees only the complete episodes
    assert len(trajs) == len(flags) - 1
    assert not list(folder.glob(".*.tmp"))  # no half-written temporary files
    # recording again extends after the partial episode instead of overwriting it
    out = subprocess.run([*cmd[:5], "lasa:GShape:1", *cmd[6:]], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert (folder / f"demo_{len(flags):03d}.npz").exists() and (folder / last["file"]).exists()
