"""The PyBullet teleop window used as a person uses it: real key presses and mouse drags
sent with xdotool to the real window on a virtual X display, then the demo files checked."""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from sim_fixtures import write_default_calibration
from xdisplay import missing_tools, screenshot, xdo, xvfb

from robot_app.io.demos import read_demo

REPO = Path(__file__).resolve().parents[1]
READY_TIMEOUT_S = 60.0
WINDOW_W, WINDOW_H = 1024, 768  # robot_app.teleop.run.WINDOW_SIZE_PX

pytestmark = pytest.mark.skipif(bool(missing_tools()), reason=f"needs {', '.join(missing_tools())} (Debian: xvfb, "
                                                                 "xdotool, x11-utils) to drive a real window")


class Recorder:
    """`record --source keyboard --gui` on a display, with its window found."""

    def __init__(self, tmp_path, display):
        self.display, self.folder = display, tmp_path / "demos" / "kb"
        cal = write_default_calibration(tmp_path / "board.json")
        env = {**os.environ, "PYTHONPATH": str(REPO), "DISPLAY": display}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "robot_app", "record", "--source", "keyboard", "--gui", "--skill", "kb",
             "--calibration", str(cal), "--demos-dir", str(tmp_path / "demos")],
            cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        self.launch = time.monotonic()
        self.ready_s = self._wait_ready()
        self.window = xdo(display, "search", "--sync", "--name", "Bullet").split()[-1]
        xdo(display, "windowfocus", "--sync", self.window)

    def _wait_ready(self) -> float:
        self.lines = []
        self.reader = threading.Thread(target=lambda: self.lines.extend(iter(self.proc.stderr.readline, "")),
                                       daemon=True)
        self.reader.start()
        deadline = time.monotonic() + READY_TIMEOUT_S
        while not any("ready" in line for line in self.lines):
            assert self.proc.poll() is None, "".join(self.lines)
            assert time.monotonic() < deadline, f"no 'ready' line within {READY_TIMEOUT_S} s: {self.lines}"
            time.sleep(0.05)
        return time.monotonic() - self.launch

    def key(self, name, hold_s=None):
        if hold_s is None:
            xdo(self.display, "key", name)
        else:
            xdo(self.display, "keydown", name)
            time.sleep(hold_s)
            xdo(self.display, "keyup", name)
        time.sleep(0.3)

    def drag(self, start_px, end_px, steps=20, modifier=None):
        if modifier:
            xdo(self.display, "keydown", modifier)
        xdo(self.display, "mousemove", "--window", self.window, *map(str, start_px))
        xdo(self.display, "mousedown", "1")
        for k in range(1, steps + 1):
            x = start_px[0] + (end_px[0] - start_px[0]) * k / steps
            y = start_px[1] + (end_px[1] - start_px[1]) * k / steps
            xdo(self.display, "mousemove", "--window", self.window, str(int(x)), str(int(y)))
            time.sleep(0.05)
        xdo(self.display, "mouseup", "1")
        if modifier:
            xdo(self.display, "keyup", modifier)
        time.sleep(0.5)

    def finish(self, timeout_s=30):
        self.proc.wait(timeout=timeout_s)
        self.reader.join(timeout=5)
        return self.proc.returncode, "".join(self.lines)

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


def _displacement(path):
    p = read_demo(path, 100.0)["p_board_m"]
    return p[-1] - p[0], p


def test_keys_and_drags_in_the_real_window_record_what_was_done(tmp_path):
    with xvfb() as display:
        rec = Recorder(tmp_path, display)
        try:
            # episode 1: a 1.0 s hold of Right then 0.5 s of Up, started and stopped by SPACE taps
            rec.key("space")
            rec.key("Right", hold_s=1.0)
            rec.key("Up", hold_s=0.5)
            rec.key("space")
            # episode 2: a mouse drag on the board, from the window centre (the board centre) right and down
            rec.key("space")
            cx, cy = WINDOW_W // 2, WINDOW_H // 2
            rec.drag((cx, cy), (cx + 150, cy + 100))
            shot = tmp_path / "window.png"
            screenshot(display, shot)
            rec.key("space")
            # episode 3: a press on the floor and a Ctrl-drag (camera) must not move the pen: not saved
            rec.key("space")
            rec.drag((20, WINDOW_H - 20), (200, WINDOW_H - 60))
            rec.drag((cx, cy), (cx - 120, cy - 80), modifier="ctrl")
            rec.key("space")
            rec.key("q")
            code, err = rec.finish()
        finally:
            rec.kill()
    assert code == 0, err
    assert "Traceback" not in err
    assert rec.ready_s < 30.0  # the 5 s target is measured by `benchmark teleop` on an idle machine
    files = sorted(p.name for p in rec.folder.glob("demo_*.npz"))
    assert files == ["demo_000.npz", "demo_001.npz"], err  # no tap lost: 3 starts, 3 stops, 2 episodes saved
    d1, _ = _displacement(rec.folder / "demo_000.npz")
    assert d1[0] == pytest.approx(0.08, rel=0.10), d1  # Right = +u, 1.0 s at 0.08 m/s
    assert d1[1] == pytest.approx(0.04, rel=0.15), d1  # Up = +v, 0.5 s
    _, p2 = _displacement(rec.folder / "demo_001.npz")
    assert 0.06 < p2[-1, 0] < 0.14 and -0.10 < p2[-1, 1] < -0.03, p2[-1]  # right and down on screen
    assert "not saved: the pen moved only" in err  # episode 3: nothing moved the pen
    meta = json.loads((rec.folder / "meta.json").read_text())
    assert [e["source"] for e in meta["episodes"]] == ["keyboard", "keyboard"]
    if os.environ.get("ROBOT_APP_SCREENSHOTS"):
        shutil.copy(shot, Path(os.environ["ROBOT_APP_SCREENSHOTS"]) / "teleop_window.png")


def test_closing_the_window_keeps_the_episode_in_progress(tmp_path):
    with xvfb() as display:
        rec = Recorder(tmp_path, display)
        try:
            rec.key("space")
            rec.key("Left", hold_s=0.6)
            xdo(display, "windowkill", rec.window)
            code, err = rec.finish()
        finally:
            rec.kill()
    assert code == 0, err
    assert "Traceback" not in err
    d, _ = _displacement(rec.folder / "demo_000_partial.npz")
    assert d[0] < -0.03
