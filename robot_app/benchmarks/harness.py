"""Driving the interactive front ends as a person does, for tests and `benchmark teleop`.

- `xvfb`: a private virtual X display; `xdo` sends real X events (xdotool) to it;
  `screenshot` grabs it.
- `chromium`: Debian's headless Chromium under Selenium.
- `Recorder`: a ``record`` process of an interactive source, its terminal lines collected
  and its ``ready`` line awaited (the launch-to-ready time measured).
"""

import contextlib
import importlib.util
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

SCREEN = "1280x800x24"
X_START_TIMEOUT_S = 10.0
READY_TIMEOUT_S = 60.0
CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--window-size=1280,900")
REPO = Path(__file__).resolve().parents[2]


# ----- X -------------------------------------------------------------------------------------
def missing_x_tools() -> list:
    return [t for t in ("Xvfb", "xdotool", "xdpyinfo", "import") if shutil.which(t) is None]


def free_display() -> int:
    """The number of an X display that no server uses here."""
    for n in range(90, 200):
        if not Path(f"/tmp/.X{n}-lock").exists() and not Path(f"/tmp/.X11-unix/X{n}").exists():
            return n
    raise RuntimeError("no free X display number")


@contextlib.contextmanager
def xvfb():
    """Start Xvfb on a display it picks itself (``-displayfd``: no race between parallel tests);
    yields its DISPLAY string; stops it afterwards."""
    read_fd, write_fd = os.pipe()
    proc = subprocess.Popen(["Xvfb", "-displayfd", str(write_fd), "-screen", "0", SCREEN, "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, pass_fds=(write_fd,))
    os.close(write_fd)
    try:
        with os.fdopen(read_fd) as numbers:
            ready, _, _ = select.select([numbers], [], [], X_START_TIMEOUT_S)
            number = numbers.readline().strip() if ready else ""
        if not number.isdigit():
            raise RuntimeError(f"Xvfb did not start (no display number within {X_START_TIMEOUT_S:g} s)")
        yield f":{number}"
    finally:
        proc.terminate()
        proc.wait(timeout=5)


def xdo(display: str, *args) -> str:
    """Run one xdotool command on `display`; its stdout."""
    out = subprocess.run(["xdotool", *args], env={**os.environ, "DISPLAY": display}, capture_output=True, text=True,
                         timeout=30)
    if out.returncode != 0:
        raise RuntimeError(f"xdotool {' '.join(args)}: {out.stderr.strip()}")
    return out.stdout.strip()


def screenshot(display: str, path, scale_percent: int = 100) -> None:
    """The whole screen as PNG (ImageMagick's import), optionally scaled down."""
    subprocess.run(["import", "-display", display, "-window", "root", "-resize", f"{scale_percent}%", str(path)],
                   check=True, timeout=30)


# ----- the browser ---------------------------------------------------------------------------
def missing_browser() -> str:
    """Why no browser can be driven here, or '' if one can."""
    for tool in (CHROMIUM, CHROMEDRIVER):
        if shutil.which(tool) is None:
            return f"{tool} not installed (Debian: chromium, chromium-driver)"
    if importlib.util.find_spec("selenium") is None:
        return "selenium not installed"
    return ""


def chromium():
    """A new headless Chromium (its own empty profile) with console logs kept."""
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    options = Options()
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={tempfile.mkdtemp(prefix='robot_app_chromium_')}")
    options.binary_location = CHROMIUM
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))


def resample_polyline(points, step: float) -> np.ndarray:
    """Points along a polyline (M, 2) every `step` of arc length, its corners kept, (K, 2)."""
    points = np.asarray(points, dtype=float)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    at = np.union1d(np.arange(0.0, s[-1], step), s)
    return np.column_stack([np.interp(at, s, points[:, 0]), np.interp(at, s, points[:, 1])])


def pen_stroke(driver, element, points_board_m, px_per_m: float, speed_m_s: float, step_px: float = None):
    """Draw a stroke with a pen (Pointer Events, pointerType "pen") on a board element, as a person would.

    Parameters
    ----------
    points_board_m : array (M, 2)
        The stroke's corners in board metres (u right, v up, origin at the element's centre).
    px_per_m : float
        CSS pixels per board metre.
    speed_m_s : float
        Nominal drawing speed; each move lasts its length / speed (WebDriver's pointer move
        duration: the browser fills in the pointer events along it).
    step_px : float, optional
        Moves of at most this many CSS pixels (default: one move per corner; each WebDriver
        action costs ~10-100 ms, so short moves cannot be drawn fast).

    Returns
    -------
    array (K, 2)
        The points drawn, board metres (whole CSS pixels, as sent).
    """
    from selenium.webdriver.common.actions import interaction
    from selenium.webdriver.common.actions.action_builder import ActionBuilder
    from selenium.webdriver.common.actions.pointer_input import PointerInput

    corners_px = np.asarray(points_board_m) * px_per_m * [1, -1]
    px = np.rint(corners_px if step_px is None else resample_polyline(corners_px, step_px)).astype(int)
    px = px[np.r_[True, np.any(np.diff(px, axis=0) != 0, axis=1)]]
    cx, cy = driver.execute_script("const r = arguments[0].getBoundingClientRect();"
                                   "return [r.left + r.width / 2, r.top + r.height / 2];", element)
    at = np.rint(px + [cx, cy]).astype(int)  # viewport pixels: the element's centre, even if partly hidden
    pen = PointerInput(interaction.POINTER_PEN, "pen")
    actions = ActionBuilder(driver, mouse=pen, duration=0)
    pen.create_pointer_move(duration=0, x=int(at[0, 0]), y=int(at[0, 1]), origin="viewport")
    pen.create_pointer_down(button=0)
    for a, b in zip(at[:-1], at[1:]):
        ms = max(1, int(round(np.linalg.norm(b - a) / px_per_m / speed_m_s * 1e3)))
        pen.create_pointer_move(duration=ms, x=int(b[0]), y=int(b[1]), origin="viewport")
    pen.create_pointer_up(button=0)
    actions.perform()
    return (at - [cx, cy]) * [1, -1] / px_per_m


def board_px_per_m(driver, element, board_size_m) -> float:
    """CSS pixels per board metre of a drawing area that shows the whole board, aspect kept and centred."""
    width, height = driver.execute_script("const r = arguments[0].getBoundingClientRect(); return [r.width, r.height];",
                                          element)
    return min(width / board_size_m[0], height / board_size_m[1])


def watch_pointer(driver, element) -> None:
    """Keep the page's own pointermove events while pressed (time stamp, position) for `drawn_speed_m_s`."""
    driver.execute_script("window.drawn = []; arguments[0].addEventListener('pointermove', "
                          "e => { if (e.buttons) window.drawn.push([e.timeStamp, e.clientX, e.clientY]); });", element)


def drawn_speed_m_s(driver, px_per_m: float) -> tuple:
    """``(speed m/s, duration s)`` of what was drawn since the last call, from the page's event time stamps."""
    pts = np.array(driver.execute_script("const d = window.drawn; window.drawn = []; return d;"), dtype=float)
    length_px = np.linalg.norm(np.diff(pts[:, 1:], axis=0), axis=1).sum()
    duration_s = (pts[-1, 0] - pts[0, 0]) / 1e3
    return length_px / px_per_m / duration_s, duration_s


# ----- a recording process -------------------------------------------------------------------
class Recorder:
    """``python -m robot_app record --source SOURCE ...`` run as a user runs it.

    Its stderr lines are collected in `lines`; the constructor returns once a line contains
    ``ready`` (`ready_s` = seconds since launch); for the browser, `url` is the printed link.
    """

    def __init__(self, source: str, args, cwd, display: str = None):
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        if display:
            env["DISPLAY"] = display
        self.launch = time.monotonic()
        self.proc = subprocess.Popen([sys.executable, "-m", "robot_app", "record", "--source", source, *map(str, args)],
                                     cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        self.lines, self.url = [], None
        self._reader = threading.Thread(target=lambda: self.lines.extend(iter(self.proc.stderr.readline, "")),
                                        daemon=True)
        self._reader.start()
        self.out_lines = []  # the pad's stdout after its first line (more "open URL" lines, the result line)
        self._out_reader = threading.Thread(target=lambda: self.out_lines.extend(iter(self.proc.stdout.readline, "")),
                                            daemon=True)
        if source == "browser":
            self.url = self.proc.stdout.readline().strip().partition("open ")[2]
            self._out_reader.start()
        self.ready_s = self._wait_ready()

    @property
    def urls(self) -> list:
        """Every URL the pad printed (one per address of the machine with --host 0.0.0.0)."""
        rest = [line.strip().partition("open ")[2] for line in self.out_lines if line.startswith("open ")]
        return [self.url] + rest

    def _wait_ready(self) -> float:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while not any("ready" in line for line in self.lines):
            if self.proc.poll() is not None:
                raise RuntimeError(f"record exited with {self.proc.returncode}: {''.join(self.lines)}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"no 'ready' line within {READY_TIMEOUT_S} s: {''.join(self.lines)}")
            time.sleep(0.02)
        return time.monotonic() - self.launch

    @property
    def stderr(self) -> str:
        return "".join(self.lines)

    def wait_for_count(self, text: str, count: int = 1, timeout_s: float = 60.0) -> None:
        """Until `text` has appeared `count` times on the terminal (a take is saved once its path is drawn)."""
        deadline = time.monotonic() + timeout_s
        while self.stderr.count(text) < count:
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"{text!r} not seen {count} times: {self.stderr}")
            time.sleep(0.05)

    def finish(self, timeout_s: float = 30.0):
        """Wait for the exit; ``(exit code, all stderr)``."""
        self.proc.wait(timeout=timeout_s)
        self._reader.join(timeout=5)
        if self._out_reader.is_alive():
            self._out_reader.join(timeout=5)
        return self.proc.returncode, self.stderr

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
