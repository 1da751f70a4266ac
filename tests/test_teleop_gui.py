"""The PyBullet teleop window used as a person uses it: real key presses and mouse drags
sent with xdotool to the real window on a virtual X display, then the demo files checked."""

import json
import os
import subprocess
import sys
import time

import numpy as np

import pytest
from sim_fixtures import write_default_calibration

from robot_app.benchmarks.harness import REPO, Recorder, free_display, missing_x_tools, screenshot, xdo, xvfb
from robot_app.benchmarks.teleop import (affine_match_error_m, arc_px, pointer_still_fraction, quick_takes_xdo,
                                         still_fraction)
from robot_app.io.demos import read_demo
from robot_app.teleop.run import WINDOW_SIZE_PX, WINDOW_TITLE

WINDOW_W, WINDOW_H = WINDOW_SIZE_PX

pytestmark = pytest.mark.skipif(bool(missing_x_tools()), reason=f"needs {', '.join(missing_x_tools())} (Debian: "
                                                                   "xvfb, xdotool, x11-utils, imagemagick)")


class Window:
    """A `record --source keyboard --gui` process on a display, its window found and focused."""

    def __init__(self, tmp_path, display):
        self.display, self.folder = display, tmp_path / "demos" / "kb"
        cal = write_default_calibration(tmp_path / "board.json")
        self.trace = tmp_path / "trace.json"
        self.rec = Recorder("keyboard", ["--gui", "--skill", "kb", "--calibration", cal, "--demos-dir",
                                         tmp_path / "demos", "--trace", self.trace], tmp_path, display)
        self.window = xdo(display, "search", "--sync", "--name", WINDOW_TITLE).split()[-1]
        xdo(display, "windowfocus", "--sync", self.window)

    def key(self, name, hold_s=None):
        if hold_s is None:
            xdo(self.display, "key", name)
        else:  # one xdotool process, so the hold lasts exactly hold_s at the X server
            xdo(self.display, "keydown", name, "sleep", str(hold_s), "keyup", name)
        time.sleep(0.3)

    def wait_for(self, text, timeout_s=60.0):
        """Until the session has said `text` on the terminal (a take is saved once its path is drawn)."""
        self.rec.wait_for_count(text, 1, timeout_s)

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


@pytest.fixture
def display():
    """A private Xvfb display; the test is skipped, with the reason, where none can be started."""
    try:
        with xvfb() as name:
            yield name
    except RuntimeError as e:
        if "did not start" in str(e) or "no free X display" in str(e):
            pytest.skip(f"no X server could be started: {e}")
        raise


def _stamped_holds(trace):
    """``[(key, X-server seconds from press to release)]`` of the movement keys, from a session trace."""
    down, holds = {}, []
    for i in json.loads(trace.read_text())["inputs"]:
        if i["event"] == "KeyEvent" and i["key"] in ("left", "right", "up", "down"):
            if i["kind"] == "down":
                down[i["key"]] = i["t_s"]
            elif i["kind"] == "up" and i["key"] in down:
                holds.append((i["key"], i["t_s"] - down.pop(i["key"])))
    return holds


def _displacement(path):
    p = read_demo(path, 100.0)["p_board_m"]
    return p[-1] - p[0], p


def test_keys_and_drags_in_the_real_window_record_what_was_done(tmp_path, display):
    win = Window(tmp_path, display)
    try:
        # episode 1: a 1.0 s hold of Right then 0.5 s of Up, started and stopped by SPACE taps
        win.key("space")
        win.key("Right", hold_s=1.0)
        win.key("Up", hold_s=0.5)
        win.key("space")
        # episode 2: a mouse drag on the board, from the window centre (the board centre) right and down;
        # pen on paper: the press starts the episode (the pen is placed there first), the release saves it
        cx, cy = WINDOW_W // 2, WINDOW_H // 2
        win.drag((cx, cy), (cx + 150, cy + 100))
        shot = tmp_path / "window.png"
        screenshot(display, shot)
        # episode 3: a press on the floor and a Ctrl-drag (camera) must not move the pen: not saved
        win.key("space")
        win.drag((20, WINDOW_H - 20), (200, WINDOW_H - 60))
        win.drag((cx, cy), (cx - 120, cy - 80), modifier="ctrl")
        xdo(display, "click", "4")  # the wheel zooms the camera only
        xdo(display, "click", "5")
        win.key("space")
        win.key("q")
        code, err = win.rec.finish()
    finally:
        win.rec.kill()
    assert code == 0, err
    assert "Traceback" not in err
    files = sorted(p.name for p in win.folder.glob("demo_*.npz"))
    assert files == ["demo_000.npz", "demo_001.npz"], err  # no tap lost: 2 starts, 2 stops, a stroke, 2 episodes saved
    d1, _ = _displacement(win.folder / "demo_000.npz")
    assert d1[0] == pytest.approx(0.08, rel=0.10), d1  # Right = +u, 1.0 s at 0.08 m/s
    assert 0.02 < d1[1] < 0.06, d1  # Up = +v (a 0.5 s hold: the direction; speed is checked on Right)
    _, p2 = _displacement(win.folder / "demo_001.npz")
    assert 0.06 < p2[-1, 0] < 0.14 and -0.10 < p2[-1, 1] < -0.03, p2[-1]  # right and down on screen
    assert np.linalg.norm(p2[0]) < 3e-3, p2[0]  # from the press, not from where episode 1 left the pen
    assert "not saved: the pen moved only" in err  # episode 3: nothing moved the pen
    meta = json.loads((win.folder / "meta.json").read_text())
    assert [e["source"] for e in meta["episodes"]] == ["keyboard", "mouse"]
    assert shot.stat().st_size > 10_000  # the screen was captured (README's picture comes from benchmark teleop)


def test_closing_the_window_keeps_the_episode_in_progress(tmp_path, display):
    win = Window(tmp_path, display)
    try:
        win.key("space")
        win.key("Left", hold_s=0.6)
        xdo(display, "windowkill", win.window)
        code, err = win.rec.finish()
        out = win.rec.proc.stdout.read()
    finally:
        win.rec.kill()
    assert code == 0, err
    assert "Traceback" not in err
    assert out.startswith("recorded 1 demo(s) (1 partial, kept as demo_NNN_partial.npz) into "), out  # nothing else
    assert out.count("\n") == 1, out  # (PyBullet's GUI thread printed its GL vendor here)
    d, _ = _displacement(win.folder / "demo_000_partial.npz")
    assert d[0] < -0.03


def test_x_in_the_real_window_discards_and_unnamed_keys_do_nothing(tmp_path, display):
    win = Window(tmp_path, display)
    try:
        win.key("space")
        win.key("Right", hold_s=0.5)
        for name in ("Tab", "Delete", "Home"):  # PyBullet's X11 window reports these as BackSpace is: -1
            win.key(name)
        win.key("space")  # episode 1: saved despite them
        win.key("space")
        win.key("Up", hold_s=0.5)
        win.key("x")  # episode 2: discarded
        win.key("q")
        code, err = win.rec.finish()
    finally:
        win.rec.kill()
    assert code == 0, err
    assert "discarded the episode" in err, err
    assert sorted(p.name for p in win.folder.glob("demo_*.npz")) == ["demo_000.npz"], err  # no partial at Quit
    d, _ = _displacement(win.folder / "demo_000.npz")
    assert d[0] > 0.03 and abs(d[1]) < 0.01, d  # the Right episode, not the Up one


@pytest.fixture
def busy_core():
    """Another program keeps one core busy while the test runs."""
    proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    yield proc
    proc.kill()
    proc.wait()


def test_every_input_counts_in_the_window_on_a_loaded_machine(tmp_path, display, busy_core):
    win = Window(tmp_path, display)
    try:
        win.key("space")
        win.key("Right", hold_s=1.0)
        win.key("space")
        xdo(display, *quick_takes_xdo())  # three quick takes 150 ms apart, in one xdotool process (X server timing)
        time.sleep(0.5)
        drawn = arc_px(WINDOW_SIZE_PX)
        moves = [arg for x, y in drawn[1:] for arg in ("mousemove", "--window", win.window, str(x), str(y),
                                                       "sleep", "0.016")]
        xdo(display, "mousemove", "--window", win.window, *map(str, drawn[0]), "mousedown", "1", *moves, "mouseup",
            "1")
        win.wait_for("saved demo_004")
        win.key("q")
        code, err = win.rec.finish()
    finally:
        win.rec.kill()
    assert code == 0, err
    assert "Traceback" not in err
    files = sorted(win.folder.glob("demo_*.npz"))
    assert [f.name for f in files] == [f"demo_{i:03d}.npz" for i in range(5)], err  # 1 hold, 3 quick takes, 1 stroke
    # each hold moves the pen 0.08 m/s x its time at the X server (xdotool's 1.0 s and 0.4 s, stretched
    # by however long a busy machine kept xdotool from sending the release)
    holds = _stamped_holds(win.trace)
    assert [key for key, _ in holds] == ["right", "left", "left", "right"], holds
    for f, (key, hold_s) in zip(files[:4], holds):
        d, _ = _displacement(f)
        assert abs(d[0]) == pytest.approx(0.08 * hold_s, rel=0.10), (f.name, d, hold_s)
        assert np.sign(d[0]) == (1 if key == "right" else -1), (f.name, d)
    assert holds[0][1] == pytest.approx(1.0, abs=0.25)  # the X server saw about the hold xdotool made
    pen_before = read_demo(files[3], 100.0)["p_board_m"][-1]
    stroke = read_demo(files[4], 100.0)["p_board_m"]
    assert np.linalg.norm(stroke[0] - pen_before) > 0.10  # the stroke began away from the pen
    assert affine_match_error_m(drawn, stroke) < 0.002
    # the pen stands still < 15 % of the take beyond the pointer's own pauses (none in a steady drag;
    # a busy machine can keep xdotool from sending for a while, and the X server stamps that)
    moves = [i for i in json.loads(win.trace.read_text())["inputs"] if i["event"] == "PointerEvent"
             and i["kind"] in ("down", "move") and i["p_board_m"]]
    paused = pointer_still_fraction([i["t_s"] for i in moves], [i["p_board_m"] for i in moves], 100.0)
    assert still_fraction(stroke, 100.0) - paused < 0.15, paused


@pytest.mark.parametrize("display_name", ["", ":{free}", "no-such-host:3"])
def test_a_window_without_a_usable_display_is_one_error_line_and_exit_2(tmp_path, display_name):
    cal = write_default_calibration(tmp_path / "board.json")
    env = {**os.environ, "PYTHONPATH": str(REPO), "DISPLAY": display_name.format(free=free_display())}
    done = subprocess.run([sys.executable, "-m", "robot_app", "record", "--source", "keyboard", "--gui", "--skill",
                           "kb", "--calibration", str(cal)], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and done.stderr.startswith("error: --gui"), done.stderr
    assert "display" in done.stderr, done.stderr
    assert not (tmp_path / "demos").exists()
