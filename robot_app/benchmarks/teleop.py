"""Teleop benchmark: both front ends driven as a person drives them, measured from their traces.

``python -m robot_app benchmark teleop [--out results/teleop] [--holds 5] [--taps 20]``

For the PyBullet window (Xvfb + xdotool) and the browser pad (headless Chromium + Selenium),
each in a real ``record`` process with ``--trace``:

- launch to ready: from starting the process to its ``ready`` line;
- real-time factor of the paced physics over the whole session (simulated / wall time);
- key holds (window): SPACE, Right held 1.0 s, SPACE, repeated; the pen's measured
  displacement in each saved demo against 1.0 s x the teleop speed;
- lost taps: every tap of SPACE (window) or click of Start/Stop/Quit (page) sent in the
  session, against those the session received (a run of `--taps` quick ones among them);
- a drawn stroke (a mouse drag in the window, a pen stroke on the page) at ~0.1 m/s:
  pointer-to-pen lag = for every pointer sample, the time from when it was sent (xdotool's
  call, the page's event timestamp) until the measured pen is within `REACHED_M` of it;
  path error = the largest distance from the recorded pen path (from the moment it reached the
  stroke's first point) to the pointer's polyline.

Strokes begun away from the pen: with the pad, `AWAY_STROKES`; in the window, the sequence of
the suite's loaded-machine test (a 1.0 s hold, three quick takes 150 ms apart, a 150-move arc
begun >= 10 cm from where the pen rests), run once idle and once with one core kept busy by a
child ``python -c "while True: pass"`` that the benchmark starts and kills; each row states
the load average at its time.

Targets (issue 9): real-time factor 1.00 +- 0.05, hold error <= 10 %, 0 lost taps of >= 20,
ready <= 5 s; the window's arc within 2 mm under the best affine map, standing still < 15 %.
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

OUT_DIR = Path("results/teleop")
TELEOP_SPEED_M_S = 0.08
HOLD_S = 1.0
REACHED_M = 1e-3  # the pen "reached" a pointer sample when within this distance, m
TAP_GAP_S = 0.35  # between taps, s
RATE_WINDOW_S = 3.0  # the page's message rates are counted over this long, s
STILL_M_S = 0.01  # a recorded sample slower than this stands still, m/s
TARGETS = {"rtf": 0.05, "hold_rel": 0.10, "ready_s": 5.0, "away_mm": 3.0, "arc_affine_mm": 2.0, "arc_still": 0.15}
ARC_MOVES = 150  # xdotool moves of the window's arc, 16 ms apart
QUICK_GAP_S = 0.15  # between the quick takes' keys, s
BUSY_LOOP = "while True: pass"  # the child that keeps one core busy for the loaded rows
TOL_M = 3e-3  # a stroke begun away from the pen: first / last sample and the path both ways within this (+ 1 px), m
# strokes begun away from the pen (board metres, nominal speed m/s); the pen rests at the board centre, and each
# begins >= 10 cm from where the last one ended; the second is a W at twice the 0.3 m/s cap
AWAY_STROKES = [([(-0.15, 0.08), (-0.12, 0.0), (-0.08, -0.05), (-0.02, -0.08)], 0.15),
                ([(0.05, 0.10), (0.08, -0.06), (0.11, 0.06), (0.14, -0.06), (0.17, 0.10)], 0.6),
                ([(-0.12, -0.15), (0.0, -0.10), (0.10, -0.14)], 0.1)]


def add_parser(suites):
    p = suites.add_parser("teleop", help="both teleop front ends driven as a person would: timing, holds, taps, lag")
    p.add_argument("--out", default=str(OUT_DIR), help="results folder (default: results/teleop)")
    from robot_app.argtypes import int_between

    p.add_argument("--holds", type=int_between(1, 100), default=5, help="1 s key holds in the window, 1-100 (default: 5)")
    p.add_argument("--taps", type=int_between(1, 1000), default=20,
                   help="taps / clicks per front end, 1-1000 (default: 20)")
    p.add_argument("--front-ends", choices=("both", "window", "pad"), default="both",
                   help="which front ends to drive (default: both)")
    p.set_defaults(run=main)


# ----- measures from a trace -------------------------------------------------------------------
def pointer_lag_s(sent_epoch_s, points_m, tick_epoch_s, pen_m, reached_m: float = REACHED_M) -> np.ndarray:
    """For every pointer sample, the time until the measured pen came within `reached_m` of it, s.

    Parameters
    ----------
    sent_epoch_s : array (N,)
        When each pointer sample was produced, epoch s.
    points_m : array (N, 2)
        Its board point, m.
    tick_epoch_s : array (T,)
        Tick times of the session, epoch s.
    pen_m : array (T, 2)
        The measured pen at each tick, m.

    Returns
    -------
    array (M,)
        Lags of the samples the pen reached (M <= N).
    """
    lags = []
    for t0, p in zip(sent_epoch_s, points_m):
        after = tick_epoch_s >= t0
        close = np.linalg.norm(pen_m - p, axis=1) < reached_m
        hit = np.flatnonzero(after & close)
        if len(hit):
            lags.append(tick_epoch_s[hit[0]] - t0)
    return np.asarray(lags)


def resample_by_arc_length(points, n: int) -> np.ndarray:
    """`n` points (n, 2) evenly spaced along a polyline (K, 2)."""
    pts = np.asarray(points, dtype=float)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    at = np.linspace(0.0, s[-1], n)
    return np.c_[np.interp(at, s, pts[:, 0]), np.interp(at, s, pts[:, 1])]


def affine_match_error_m(drawn_px, recorded_m, n: int = 300) -> float:
    """How far a recorded path is from the drawn one under the best affine map pixels -> board, m.

    The map starts from a least-squares fit of the two polylines matched by arc length and is
    refined (least squares) on the distances of each curve's points to the other curve. The
    result is the largest of those distances, both ways (every recorded point to the mapped
    drawing and every drawn point to the recording): an upper bound of the best map's.

    Parameters
    ----------
    drawn_px : array (N, 2)
        The pointer's pixels in the order they were sent.
    recorded_m : array (K, 2)
        The recorded pen path on the board, m.
    """
    from scipy.optimize import least_squares

    from robot_app.geometry import point_to_polyline_distance

    drawn, rec = np.asarray(drawn_px, dtype=float), np.asarray(recorded_m, dtype=float)
    a, b = resample_by_arc_length(drawn, n), resample_by_arc_length(rec, n)
    M0, *_ = np.linalg.lstsq(np.c_[a, np.ones(n)], b, rcond=None)

    def distances(m):
        mapped = np.c_[drawn, np.ones(len(drawn))] @ m.reshape(3, 2)
        return np.r_[point_to_polyline_distance(b, mapped), point_to_polyline_distance(mapped, rec)]

    fit = least_squares(distances, M0.ravel())
    return float(distances(fit.x).max())


def still_fraction(p_board_m, rate_hz: float, still_m_s: float = STILL_M_S) -> float:
    """Share of a recording's sample intervals in which the pen moved slower than `still_m_s`."""
    speed = np.linalg.norm(np.diff(np.asarray(p_board_m, dtype=float), axis=0), axis=1) * rate_hz
    return float(np.mean(speed < still_m_s))


def pointer_still_fraction(t_s, p_m, rate_hz: float, still_m_s: float = STILL_M_S) -> float:
    """`still_fraction` of the pointer itself, from its stamped samples (N,), (N, 2) m.

    Read as the core reads it: across a gap longer than ``core.HOLD_GAP_S`` the pointer stood
    at the earlier sample until just before the later one; it is sampled at `rate_hz`.
    """
    from robot_app.teleop.core import HOLD_GAP_S

    t, p = np.asarray(t_s, dtype=float), np.asarray(p_m, dtype=float)
    gap = np.flatnonzero(np.diff(t) > HOLD_GAP_S)
    t = np.insert(t, gap + 1, t[gap + 1] - HOLD_GAP_S)
    p = np.insert(p, gap + 1, p[gap], axis=0)
    at = np.arange(t[0], t[-1], 1.0 / rate_hz)
    return still_fraction(np.c_[np.interp(at, t, p[:, 0]), np.interp(at, t, p[:, 1])], rate_hz, still_m_s)


def _trace(path) -> dict:
    t = json.loads(Path(path).read_text())
    t["tick_epoch_s"] = np.asarray(t["ticks"]["epoch_s"])
    t["pen_m"] = np.asarray(t["ticks"]["pen_board_m"]).reshape(-1, 2)
    return t


def _stroke_numbers(sent_s, points_m, trace, demo_path) -> dict:
    from robot_app.geometry import point_to_polyline_distance
    from robot_app.io.demos import read_demo

    lags = pointer_lag_s(np.asarray(sent_s), np.asarray(points_m), trace["tick_epoch_s"], trace["pen_m"])
    p = read_demo(demo_path)["p_board_m"]
    points_m = np.asarray(points_m)
    on_stroke = np.flatnonzero(np.linalg.norm(p - points_m[0], axis=1) < REACHED_M)  # from where the stroke begins
    path_err = point_to_polyline_distance(p[on_stroke[0]:], points_m).max()
    return {"lag_median_ms": float(np.median(lags) * 1e3), "lag_p95_ms": float(np.percentile(lags, 95) * 1e3),
            "lag_samples": f"{len(lags)}/{len(sent_s)}", "path_error_mm": float(path_err * 1e3)}


def stroke_fidelity(p_board_m, drawn_m) -> dict:
    """A recorded demo against the stroke drawn: distances in mm.

    ``first_mm`` / ``last_mm``: first / last sample to where the pointer went down / up;
    ``recorded_to_drawn_mm``: the largest distance of a sample to the drawn polyline;
    ``drawn_to_recorded_mm``: of a drawn point to the recorded polyline (something cut or lost).
    """
    from robot_app.geometry import point_to_polyline_distance

    p, drawn_m = np.asarray(p_board_m, dtype=float), np.asarray(drawn_m, dtype=float)
    return {"first_mm": float(np.linalg.norm(p[0] - drawn_m[0]) * 1e3),
            "last_mm": float(np.linalg.norm(p[-1] - drawn_m[-1]) * 1e3),
            "recorded_to_drawn_mm": float(point_to_polyline_distance(p, drawn_m).max() * 1e3),
            "drawn_to_recorded_mm": float(point_to_polyline_distance(drawn_m, p).max() * 1e3)}


# ----- the window ----------------------------------------------------------------------------
def _window_run(work: Path, holds: int, taps: int, shot: Path) -> dict:
    from robot_app.benchmarks.harness import Recorder, xdo, xvfb
    from robot_app.io.demos import read_demo
    from robot_app.teleop.run import WINDOW_SIZE_PX, WINDOW_TITLE

    trace = work / "window_trace.json"
    with xvfb() as display:
        rec = Recorder("keyboard", ["--gui", "--skill", "kb", "--calibration", work / "board.json", "--demos-dir",
                                    work / "demos", "--trace", trace], work, display)
        try:
            window = xdo(display, "search", "--sync", "--name", WINDOW_TITLE).split()[-1]
            xdo(display, "windowfocus", "--sync", window)
            for _ in range(holds):
                xdo(display, "key", "space")
                time.sleep(0.3)
                xdo(display, "keydown", "Right", "sleep", str(HOLD_S), "keyup", "Right")  # one process: exact hold
                time.sleep(0.4)
                xdo(display, "key", "space")
                time.sleep(0.3)
                xdo(display, "keydown", "Left", "sleep", str(HOLD_S), "keyup", "Left")  # back, unrecorded
                time.sleep(0.3)
            for _ in range(taps):
                xdo(display, "key", "space")
                time.sleep(TAP_GAP_S)
            time.sleep(1.0)
            sent = _window_stroke(display, window, WINDOW_SIZE_PX, shot)
            xdo(display, "key", "q")
            code, err = rec.finish()
        finally:
            rec.kill()
    if code != 0:
        raise RuntimeError(f"window session exited {code}: {err}")
    t = _trace(trace)
    files = sorted((work / "demos" / "kb").glob("demo_*.npz"))
    du = [read_demo(f)["p_board_m"][:, 0] for f in files[:holds]]
    du = np.array([u[-1] - u[0] for u in du])
    spaces_sent = 2 * holds + taps + 2  # the holds' start/stop, the taps, the stroke's start/stop
    spaces = [i for i in t["inputs"] if i.get("key") == "space" and i["kind"] in ("down", "tap")]  # presses
    pointer = [i for i in t["inputs"] if i["event"] == "PointerEvent" and i["kind"] in ("down", "move")]
    right = [i["epoch_s"] for i in t["inputs"] if i.get("key") == "right"]
    row = {"front end": "PyBullet window (Xvfb, xdotool)", "ready_s": rec.ready_s, "rtf": t["realtime_factor"],
           "overruns": t["overruns"], "holds": len(du),
           "hold_error_pct_mean": float(np.mean(np.abs(du / (TELEOP_SPEED_M_S * HOLD_S) - 1)) * 100),
           "hold_error_pct_max": float(np.max(np.abs(du / (TELEOP_SPEED_M_S * HOLD_S) - 1)) * 100),
           "hold_seen_s": np.diff(right)[::2].tolist(), "taps_sent": spaces_sent, "taps_lost": spaces_sent - len(spaces)}
    if len(pointer) == len(sent):  # one X motion event per xdotool move: match them in order
        row.update(_stroke_numbers([s for s, _ in sent], [i["p_board_m"] for i in pointer], t, files[-1]))
        row["lag_from"] = "xdotool call"
    else:
        row.update(_stroke_numbers([i["epoch_s"] for i in pointer], [i["p_board_m"] for i in pointer], t, files[-1]))
        row["lag_from"] = f"window poll ({len(pointer)} events for {len(sent)} moves)"
    return row


def _window_stroke(display, window, size_px, shot):
    """A drag along an arc from the window centre at ~0.1 m/s; returns [(send epoch s, px)]."""
    from robot_app.benchmarks.harness import screenshot, xdo

    cx, cy = size_px[0] // 2, size_px[1] // 2
    xdo(display, "key", "space")
    time.sleep(0.3)
    xdo(display, "mousemove", "--window", window, str(cx), str(cy))
    sent = [(time.time(), (cx, cy))]
    xdo(display, "mousedown", "1")
    time.sleep(0.5)
    for a in np.linspace(0, np.pi, 40)[1:]:  # ~1535 px/m: 0.15 x 0.12 m, ~0.4 m in ~4.5 s
        px = (int(cx + 230 * np.sin(a)), int(cy - 90 * (1 - np.cos(a))))  # stays 2 cm inside the board
        sent.append((time.time(), px))
        xdo(display, "mousemove", "--window", window, *map(str, px))
        time.sleep(0.08)
    time.sleep(1.0)
    screenshot(display, shot, scale_percent=60)
    xdo(display, "mouseup", "1")
    xdo(display, "key", "space")
    time.sleep(0.5)
    return sent


def arc_px(window_size_px, n_moves: int = ARC_MOVES) -> np.ndarray:
    """A half-ellipse over the top, from left of the window centre (the board centre) to right of it.

    Returns
    -------
    array (n_moves + 1, 2)
        Window pixels, in drawing order.
    """
    cx, cy = window_size_px[0] // 2, window_size_px[1] // 2
    a = np.linspace(0.0, np.pi, n_moves + 1)
    return np.c_[cx - 75 - 115 * np.cos(a), cy + 40 - 90 * np.sin(a)].astype(int)


def quick_takes_xdo() -> list:
    """xdotool arguments of three start/hold/stop takes 150 ms apart (Left, Left, Right held 0.4 s)."""
    args = []
    for key in ("Left", "Left", "Right"):
        args += ["key", "space", "sleep", str(QUICK_GAP_S), "keydown", key, "sleep", "0.4", "keyup", key, "sleep",
                 str(QUICK_GAP_S), "key", "space", "sleep", str(QUICK_GAP_S)]
    return args


def _window_away_run(work: Path, load: str) -> dict:
    """The loaded-machine sequence in the window (idle or with one core busy): one row of numbers."""
    from robot_app.benchmarks.harness import Recorder, xdo, xvfb
    from robot_app.io.demos import read_demo
    from robot_app.teleop.run import WINDOW_SIZE_PX, WINDOW_TITLE

    trace, demos = work / f"window_{load}_trace.json", work / f"demos_{load}"
    busy = subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) if load == "loaded" else None
    try:
        with xvfb() as display:
            rec = Recorder("keyboard", ["--gui", "--skill", "kb", "--calibration", work / "board.json", "--demos-dir",
                                        demos, "--trace", trace], work, display)
            try:
                window = xdo(display, "search", "--sync", "--name", WINDOW_TITLE).split()[-1]
                xdo(display, "windowfocus", "--sync", window)
                xdo(display, "key", "space", "sleep", "0.3", "keydown", "Right", "sleep", str(HOLD_S), "keyup",
                    "Right", "sleep", "0.3", "key", "space", "sleep", "0.3")
                xdo(display, *quick_takes_xdo())
                time.sleep(0.5)
                drawn = arc_px(WINDOW_SIZE_PX)
                moves = [a for x, y in drawn[1:] for a in ("mousemove", "--window", window, str(x), str(y),
                                                           "sleep", "0.016")]
                load_avg = os.getloadavg()
                xdo(display, "mousemove", "--window", window, *map(str, drawn[0]), "mousedown", "1", *moves,
                    "mouseup", "1")
                rec.wait_for_count("saved demo_", 5)
                xdo(display, "key", "q")
                code, err = rec.finish()
            finally:
                rec.kill()
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    if code != 0:
        raise RuntimeError(f"window session ({load}) exited {code}: {err}")
    inputs = json.loads(trace.read_text())["inputs"]
    files = sorted(demos.glob("kb/demo_*.npz"))
    right = [i["t_s"] for i in inputs if i.get("key") == "right" and i["kind"] in ("down", "up")][:2]
    hold_m = read_demo(files[0], 100.0)["p_board_m"][:, 0]
    stroke = read_demo(files[-1], 100.0)["p_board_m"]
    pen_before = read_demo(files[-2], 100.0)["p_board_m"][-1]
    pointer = [i for i in inputs if i["event"] == "PointerEvent" and i["kind"] in ("down", "move") and i["p_board_m"]]
    paused = pointer_still_fraction([i["t_s"] for i in pointer], [i["p_board_m"] for i in pointer], 100.0)
    return {"front end": "PyBullet window (Xvfb, xdotool)", "load": load, "cpu_count": os.cpu_count(),
            "load_average_1_5_15": load_avg, "hold_mm": float((hold_m[-1] - hold_m[0]) * 1e3),
            "hold_seen_s": float(right[1] - right[0]), "quick_takes_saved": len(files) - 2,
            "arc_from_pen_mm": float(np.linalg.norm(stroke[0] - pen_before) * 1e3),
            "arc_affine_mm": affine_match_error_m(drawn, stroke) * 1e3,
            "arc_still_pct": still_fraction(stroke, 100.0) * 100, "pointer_still_pct": paused * 100}


# ----- the browser pad -------------------------------------------------------------------------
def _pad_run(work: Path, taps: int, shot: Path) -> tuple:
    """The pad's row of the main table and its rows of strokes begun away from the pen."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    from robot_app.benchmarks.harness import Recorder, chromium, watch_pointer

    trace = work / "pad_trace.json"
    rec = Recorder("browser", ["--skill", "pad", "--calibration", work / "board.json", "--demos-dir",
                               work / "demos", "--trace", trace], work)
    driver = chromium()
    try:
        driver.get(rec.url)
        status = driver.find_element(By.ID, "status")
        WebDriverWait(driver, 30).until(lambda d: status.text == "ready")
        watch_pointer(driver, driver.find_element(By.ID, "board"))
        rates = _page_rates(driver)
        for k in range(taps):
            driver.find_element(By.ID, "start" if k % 2 == 0 else "stop").click()
            time.sleep(TAP_GAP_S)
        time.sleep(1.0)
        _pad_stroke(driver)  # pen on paper: from where the pen rests; pen down starts the take, pen up saves it
        WebDriverWait(driver, 30).until(lambda d: status.text.startswith("saved demo_000"))
        away_from = time.time()
        away = _pad_away_strokes(driver, status, shot)
        driver.find_element(By.ID, "quit").click()
        code, err = rec.finish()
    finally:
        driver.quit()
        rec.kill()
    if code != 0:
        raise RuntimeError(f"pad session exited {code}: {err}")
    t = _trace(trace)
    commands = [i for i in t["inputs"] if i["event"] == "Command"]
    pointer = [i for i in t["inputs"] if i["event"] == "PointerEvent" and i["kind"] in ("down", "move")
               and i["p_board_m"] and i["epoch_s"] < away_from]
    folder = work / "demos" / "pad"
    row = {"front end": "browser pad (headless Chromium)", "ready_s": rec.ready_s, "rtf": t["realtime_factor"],
           "overruns": t["overruns"], "holds": 0, "hold_error_pct_mean": None, "hold_error_pct_max": None,
           "taps_sent": taps + 1, "taps_lost": taps + 1 - len(commands)}  # the clicks and Quit
    row.update(_stroke_numbers([i["stamp_epoch_s"] for i in pointer], [i["p_board_m"] for i in pointer], t,
                               folder / "demo_000.npz"))
    row.update(rates, lag_from="page event timestamp")
    return row, [_away_row("browser pad", k, a, folder / f"demo_{k + 1:03d}.npz") for k, a in enumerate(away)]


def _pad_away_strokes(driver, status, shot) -> list:
    """Draw `AWAY_STROKES` with a pen, each saved before the next; per stroke what was drawn and how fast."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    from robot_app.benchmarks.harness import board_px_per_m, drawn_speed_m_s, pen_stroke
    from robot_app.sim_defaults import BOARD_SIZE_M

    board = driver.find_element(By.ID, "board")
    size = BOARD_SIZE_M  # the benchmark's calibration is of the default board
    out, rest = [], np.zeros(2)
    driver.execute_script("window.drawn = []")  # the earlier stroke's events
    for k, (corners, speed) in enumerate(AWAY_STROKES):
        px_per_m = board_px_per_m(driver, board, size)
        drawn = pen_stroke(driver, board, corners, px_per_m, speed, step_px=25 if speed < 0.3 else None)
        real_speed, duration = drawn_speed_m_s(driver, px_per_m)
        WebDriverWait(driver, 60).until(lambda d: status.text.startswith(f"saved demo_{k + 1:03d}"))
        if k == 1:
            driver.save_screenshot(str(shot))  # the W and its numbers
        out.append({"drawn_m": drawn, "nominal_m_s": speed, "speed_m_s": real_speed, "duration_s": duration,
                    "from_pen_mm": float(np.linalg.norm(drawn[0] - rest) * 1e3), "px_m": 1.0 / px_per_m})
        rest = drawn[-1]
    return out


def _away_row(front_end: str, k: int, stroke: dict, demo_path) -> dict:
    from robot_app.io.demos import read_demo

    demo = read_demo(demo_path)
    row = {"front end": front_end, "stroke": k + 1, "drawn_m_s": stroke["speed_m_s"],
           "from_pen_mm": stroke["from_pen_mm"], "px_mm": stroke["px_m"] * 1e3,
           "duration_ratio": float((demo["t_s"][-1] - demo["t_s"][0]) / stroke["duration_s"])}
    row.update(stroke_fidelity(demo["p_board_m"], stroke["drawn_m"]))
    return row


def _page_rates(driver, seconds: float = RATE_WINDOW_S) -> dict:
    """Pen states and camera frames the page received per second, over `seconds`."""
    before = driver.execute_script("return Object.assign({}, window.padStats)")
    time.sleep(seconds)
    after = driver.execute_script("return Object.assign({}, window.padStats)")
    return {"page_states_hz": (after["states"] - before["states"]) / seconds,
            "page_frames_hz": (after["frames"] - before["frames"]) / seconds}


def _pad_stroke(driver):
    """A pen stroke along an arc from the board centre at ~0.1 m/s."""
    from selenium.webdriver.common.actions import interaction
    from selenium.webdriver.common.actions.action_builder import ActionBuilder
    from selenium.webdriver.common.actions.pointer_input import PointerInput
    from selenium.webdriver.common.by import By

    board = driver.find_element(By.ID, "board")
    pen = PointerInput(interaction.POINTER_PEN, "pen")
    actions = ActionBuilder(driver, mouse=pen, duration=80)
    actions.pointer_action.move_to(board, 0, 0)
    actions.pointer_action.pointer_down()
    for a in np.linspace(0, np.pi, 40)[1:]:
        actions.pointer_action.move_to(board, int(240 * np.sin(a)), int(-90 * (1 - np.cos(a))))  # inside the board
    actions.pointer_action.pointer_up()
    actions.perform()


# ----- table ---------------------------------------------------------------------------------
def _fmt(v, spec):
    return "—" if v is None else format(v, spec)


def _rates(row) -> str:
    if "page_states_hz" not in row:
        return "— (the window draws at up to 30 Hz)"
    return f"{row['page_states_hz']:.1f} / {row['page_frames_hz']:.1f}"


def format_table(rows) -> str:
    head = ("| front end | launch to ready s | real-time factor | hold error mean / max % | lost taps | "
            "pointer-to-pen lag median / p95 ms | stroke path error mm | lag measured from | live pen / camera Hz |")
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        lines.append(f"| {r['front end']} | {r['ready_s']:.1f} | {r['rtf']:.3f} ({r['overruns']} overruns) | "
                     f"{_fmt(r['hold_error_pct_mean'], '.1f')} / {_fmt(r['hold_error_pct_max'], '.1f')} "
                     f"({r['holds']} holds) | {r['taps_lost']} of {r['taps_sent']} | "
                     f"{r['lag_median_ms']:.0f} / {r['lag_p95_ms']:.0f} ({r['lag_samples']}) | "
                     f"{r['path_error_mm']:.2f} | {r['lag_from']} | {_rates(r)} |")
    return "\n".join(lines)


def format_away_table(rows) -> str:
    """Strokes begun away from the pen: how close each demo is to what was drawn (targets: 3 mm, + 1 px for the path)."""
    lines = ["| front end | stroke | begun from the pen mm | drawn at m/s | first sample to pen down mm | "
             "last sample to pen up mm | recorded to drawn max mm | drawn to recorded max mm | 1 px mm | "
             "recorded / drawn duration |", "|" + "---|" * 10]
    for r in rows:
        lines.append(f"| {r['front end']} | {r['stroke']} | {r['from_pen_mm']:.0f} | {r['drawn_m_s']:.2f} | "
                     f"{r['first_mm']:.2f} | {r['last_mm']:.2f} | {r['recorded_to_drawn_mm']:.2f} | "
                     f"{r['drawn_to_recorded_mm']:.2f} | {r['px_mm']:.2f} | {r['duration_ratio']:.2f} |")
    return "\n".join(lines)


def format_window_away_table(rows) -> str:
    """The window's strokes begun away from the pen and its quick takes, idle and with one core busy."""
    lines = ["| front end | machine | cores, load average 1 min at the stroke | 1.0 s hold mm (want 80 +- 8) | "
             "quick takes saved (of 3) | arc begun from the pen mm | arc vs drawn pixels, best affine mm (want < 2) | "
             "pen standing still % (pointer's own pauses %) (want < 15 beyond them) |", "|" + "---|" * 8]
    for r in rows:
        lines.append(f"| {r['front end']} | {r['load']} | {r['cpu_count']}, {r['load_average_1_5_15'][0]:.2f} | "
                     f"{r['hold_mm']:.1f} (held {r['hold_seen_s']:.2f} s at the X server) | "
                     f"{r['quick_takes_saved']} | {r['arc_from_pen_mm']:.0f} | {r['arc_affine_mm']:.2f} | "
                     f"{r['arc_still_pct']:.1f} ({r['pointer_still_pct']:.1f}) |")
    return "\n".join(lines)


def main(args):
    from robot_app.benchmarks.harness import missing_browser, missing_x_tools
    from robot_app.errors import UserError
    from robot_app.io.atomic import write_bytes_atomic, write_json_atomic
    from robot_app.io.calibration import save_calibration
    from robot_app.sim.calibrate import calibrate_board
    from robot_app.robot.kinematics import PandaKinematics
    from robot_app.sim.scene import Scene, default_board

    if missing_x_tools() or missing_browser():
        raise UserError(f"benchmark teleop needs {missing_x_tools() or missing_browser()}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    rows, away, window_away = [], [], []
    with tempfile.TemporaryDirectory(prefix="robot_app_teleop_") as tmp:
        work = Path(tmp)
        with Scene() as scene:
            save_calibration(work / "board.json", calibrate_board(scene, PandaKinematics(), default_board()))
        if args.front_ends in ("both", "window"):
            print("window: holds, taps, a drag ...", file=sys.stderr)
            rows.append(_window_run(work, args.holds, args.taps, out / "window.png"))
            shutil.copy(work / "window_trace.json", out / "window_trace.json")  # for a closer look (not committed)
            for load in ("idle", "loaded"):
                print(f"window, {load}: a hold, three quick takes, an arc begun away from the pen ...", file=sys.stderr)
                window_away.append(_window_away_run(work, load))
        if args.front_ends in ("both", "pad"):
            print("browser pad: clicks, a pen stroke, strokes begun away from the pen ...", file=sys.stderr)
            row, pad_away = _pad_run(work, args.taps, out / "pad.png")
            rows.append(row)
            away.extend(pad_away)
            shutil.copy(work / "pad_trace.json", out / "pad_trace.json")
    load = os.getloadavg()
    table = format_table(rows)
    if window_away:
        table += ("\n\nThe window, idle and with one core kept busy by `python -c \"while True: pass\"` (the load "
                  "average is the whole machine's, other programs included):\n\n" + format_window_away_table(window_away))
    if away:
        table += "\n\nStrokes begun away from the pen (pen down places it, unrecorded):\n\n" + format_away_table(away)
    print(table)
    write_json_atomic(out / "results.json", {"rows": rows, "away_rows": away, "window_away_rows": window_away,
                                             "load_average_1_5_15": load,
                                             "load_average_at_start_1_5_15": load0, "cpu_count": os.cpu_count(),
                                             "targets": TARGETS})
    write_bytes_atomic(out / "table.md", (f"Measured {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} on "
                                          f"{os.cpu_count()} cores, load average {load0[0]:.2f} at the start and "
                                          f"{load[0]:.2f} at the end (other programs ran beside it)."
                                          f"\n\n{table}\n").encode())
    print(f"wrote {out / 'results.json'}, {out / 'table.md'} and the screenshots")
