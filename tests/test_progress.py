"""Progress on stderr: plain lines at most every 10 s when redirected, no carriage returns."""

import io
import subprocess
import sys

from robot_app import progress
from robot_app.progress import PLAIN_INTERVAL_S, format_eta, progress_bar
from procs import REPO


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_plain_progress_writes_one_line_per_interval_with_eta():
    clock, out = FakeClock(), io.StringIO()
    bar = progress_bar(100, "train energy", "it", stream=out, clock=clock)
    for _ in range(100):
        clock.t += 0.5  # 50 s of work in 100 steps
        bar.update()
        bar.set_postfix(loss="1.0e-02")
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert len(lines) == int(50 / PLAIN_INTERVAL_S)  # one line each full interval, none in between
    assert lines[0] == "train energy: 20/100 it (20 %), loss 1.0e-02, ETA 40 s"


def test_quiet_progress_writes_nothing():
    clock, out = FakeClock(), io.StringIO()
    bar = progress_bar(10, "x", "it", disable=True, stream=out, clock=clock)
    for _ in range(10):
        clock.t += 100
        bar.update()
    assert out.getvalue() == ""


def test_forced_bars_are_tqdm_even_into_a_file():
    out = io.StringIO()
    progress.set_style("bar")
    try:
        with progress_bar(3, "render video", "frame", stream=out) as bar:
            bar.update(3)
    finally:
        progress.set_style("auto")
    assert "render video" in out.getvalue() and "/3 [" in out.getvalue()  # tqdm's count


def test_format_eta():
    assert format_eta(42.2) == "42 s"
    assert format_eta(185) == "3 min 05 s"
    assert format_eta(float("inf")) == "?"


def test_learn_into_a_file_has_no_carriage_returns(tmp_path):
    err = tmp_path / "err"
    with open(err, "w") as f:
        proc = subprocess.run([sys.executable, "-m", "robot_app", "learn", "--lasa", "Angle", "-o", "m.pt",
                               "--iterations", "200", "--set", "train.warmup_iterations=100"],
                              cwd=tmp_path, stdout=subprocess.PIPE, stderr=f, text=True, timeout=300,
                              env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, err.read_text()
    assert "\r" not in err.read_text()
    assert "wrote" in proc.stdout
