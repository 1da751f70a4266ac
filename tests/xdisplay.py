"""A private X display (Xvfb) for tests that drive a real window with real X events (xdotool)."""

import contextlib
import os
import shutil
import subprocess
import time
from pathlib import Path

SCREEN = "1280x800x24"
START_TIMEOUT_S = 10.0


def missing_tools() -> list:
    return [t for t in ("Xvfb", "xdotool", "xdpyinfo") if shutil.which(t) is None]


def _free_display() -> int:
    for n in range(90, 200):
        if not Path(f"/tmp/.X{n}-lock").exists() and not Path(f"/tmp/.X11-unix/X{n}").exists():
            return n
    raise RuntimeError("no free X display number")


@contextlib.contextmanager
def xvfb():
    """Start Xvfb on a free display; yields its DISPLAY string; stops it afterwards."""
    n = _free_display()
    proc = subprocess.Popen(["Xvfb", f":{n}", "-screen", "0", SCREEN, "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    display = f":{n}"
    deadline = time.monotonic() + START_TIMEOUT_S
    while subprocess.run(["xdpyinfo", "-display", display], capture_output=True).returncode != 0:
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError(f"Xvfb {display} did not start")
        time.sleep(0.1)
    try:
        yield display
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


def screenshot(display: str, path) -> None:
    """The whole screen as PNG (ImageMagick's import)."""
    subprocess.run(["import", "-display", display, "-window", "root", str(path)], check=True, timeout=30)
