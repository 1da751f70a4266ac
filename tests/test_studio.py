"""The studio: its server's security, its pen-down placement, its pacing, and the whole loop in a
real headless Chromium (pen takes, learn, execute from a click, a push, touch), checked against
the files it writes and the live loop's own tick stamps."""

import json
import re
import signal
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
from sim_fixtures import write_default_calibration

from robot_app.benchmarks.harness import chromium, missing_browser
from robot_app.geometry import point_to_polyline_distance
from robot_app.studio.live import Pacer, step_towards
from robot_app.studio.server import StudioServer
from robot_app.studio.session import PageInput
from robot_app.teleop.core import Command, PointerEvent


# ----- pieces, without a browser ------------------------------------------------------------
@pytest.fixture
def server():
    received = []
    s = StudioServer(lambda: {"board_size_m": [0.5, 0.4]}, received.append)
    s.received = received
    s.start()
    yield s
    s.close()


def _status(url, headers=None):
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers or {}), timeout=5) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def test_the_server_binds_loopback_and_needs_the_token_everywhere(server):
    assert server.server.socket.getsockname()[0] == "127.0.0.1"
    base = f"http://127.0.0.1:{server.port}"
    for path in ("/", "/studio.js", "/field.png", "/view.jpg", "/ws", "/?token=wrong"):
        code, body = _status(base + path)
        assert code == 403 and b"Open the link the terminal printed" in body, path
    url = server.urls()[0]
    code, body = _status(url)
    assert code == 200 and b'id="board"' in body and f"studio.js?token={server.token}".encode() in body
    server.publish_file("/field.png", b"\x89PNG...", "image/png")
    assert _status(f"{base}/field.png?token={server.token}") == (200, b"\x89PNG...")


def test_websocket_origin_must_match_the_host_the_page_came_from(server):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    for host in ("127.0.0.1", "localhost"):
        ws_url = f"ws://{host}:{server.port}/ws?token={server.token}"
        with pytest.raises(InvalidStatus) as e:
            connect(ws_url, origin="http://evil.example", open_timeout=5).close()
        assert e.value.response.status_code == 403
        with connect(ws_url, origin=f"http://{host}:{server.port}", open_timeout=5) as ws:
            assert json.loads(ws.recv(timeout=5))["type"] == "hello"
            server.publish("takes", {"takes": []})
            assert json.loads(ws.recv(timeout=5)) == {"type": "takes", "takes": []}
            ws.send(json.dumps({"type": "mode", "name": "execute"}))
            deadline = time.monotonic() + 5
            while not server.received and time.monotonic() < deadline:
                time.sleep(0.01)
        assert server.received.pop() == {"type": "mode", "name": "execute"}


class _View:
    def __init__(self, pen):
        self.pen_board_m = np.asarray(pen, dtype=float)


def test_pen_down_places_the_pen_before_the_take_starts_and_keeps_the_moves_in_order():
    page = PageInput(lambda view: None)
    page.show(_View([0.0, 0.0]))
    down, moves = PointerEvent("down", (0.1, 0.05)), [PointerEvent("move", (0.1 + k * 0.01, 0.05)) for k in (1, 2)]
    for ev in (down, *moves, PointerEvent("up", (0.12, 0.05))):
        page.push(ev)
    assert page.poll() == [down]  # the hand drives there, no take yet
    assert page.busy and page.poll() == []
    page.show(_View([0.1, 0.0505]))  # the pen arrived (within PLACED_M)
    assert page.poll() == [Command("start"), *moves, PointerEvent("up", (0.12, 0.05)), Command("stop")]
    assert not page.busy
    page.leave.set()
    assert page.poll() == [Command("quit")]


def test_leaving_waits_for_the_take_in_progress():
    page = PageInput(lambda view: None)
    page.show(_View([0.1, 0.05]))
    page.push(PointerEvent("down", (0.1, 0.05)))
    page.leave.set()
    assert page.poll() == [PointerEvent("down", (0.1, 0.05)), Command("start")]
    page.push(PointerEvent("move", (0.11, 0.05)))
    assert page.poll() == [PointerEvent("move", (0.11, 0.05))]  # recording: no quit yet
    page.push(PointerEvent("up", (0.11, 0.05)))
    assert page.poll() == [PointerEvent("up", (0.11, 0.05)), Command("stop"), Command("quit")]


def test_the_pacer_sleeps_to_the_wall_clock_and_drops_a_backlog():
    now = [0.0]
    slept = []
    pacer = Pacer(0.01, max_lag_s=0.2, clock=lambda: now[0], sleep=lambda s: (slept.append(s), now.__setitem__(0, now[0] + s)))
    for _ in range(3):
        now[0] += 0.002  # 2 ms of work per 10 ms tick
        pacer.wait()
    assert np.allclose(slept, [0.01, 0.008, 0.008]) and pacer.overruns == 0
    now[0] += 0.5  # a stall
    pacer.wait()
    assert pacer.overruns == 1
    now[0] += 0.002
    pacer.wait()
    assert np.isclose(slept[-1], 0.008)  # back on time after the dropped backlog


def test_step_towards_caps_the_step():
    assert np.allclose(step_towards(np.zeros(2), [0.3, 0.4], 0.1), [0.06, 0.08])
    assert np.allclose(step_towards(np.zeros(2), [0.03, 0.04], 0.1), [0.03, 0.04])


# ----- the whole studio in a real browser -------------------------------------------------------
BOARD = (0.5, 0.4)
TAKE_OFFSETS_M = (0.0, 0.012, -0.012)  # the three takes' starts differ in v by this


def stroke_m(offset_v: float, n: int = 30) -> np.ndarray:
    """A curved stroke (n, 2) board m from about (-0.12, 0.08) to the goal (0.07, -0.06)."""
    s = np.linspace(0.0, 1.0, n)
    u = -0.12 + 0.19 * s
    v = 0.08 + offset_v * (1 - s) - 0.14 * s + 0.05 * np.sin(np.pi * s)
    return np.column_stack([u, v])


class Studio:
    """``python -m robot_app studio`` run as a user runs it; `url` is the printed link."""

    def __init__(self, tmp_path, skill="s"):
        import os
        import subprocess
        import sys
        import threading

        from robot_app.benchmarks.harness import REPO

        cal = write_default_calibration(tmp_path / "board.json")
        self.trace = tmp_path / "trace.json"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "robot_app", "studio", "--skill", skill, "--calibration", str(cal),
             "--demos-dir", str(tmp_path / "demos"), "--models-dir", str(tmp_path / "models"),
             "--runs-dir", str(tmp_path / "runs"), "--trace", str(self.trace)],
            cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        self.lines = []
        threading.Thread(target=lambda: self.lines.extend(iter(self.proc.stderr.readline, "")), daemon=True).start()
        self.url = self.proc.stdout.readline().strip().partition("open ")[2]

    def finish(self, timeout_s=60.0):
        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(timeout=timeout_s)
        return self.proc.returncode, "".join(self.lines)

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def _board_rect(driver):
    """The canvas's box in the viewport (CSS px: left, top, width, height), scrolled fully into view."""
    from selenium.webdriver.common.by import By

    board = driver.find_element(By.ID, "board")
    return driver.execute_script("arguments[0].scrollIntoView({block: 'center'});"
                                 "const r = arguments[0].getBoundingClientRect();"
                                 "return [r.left, r.top, r.width, r.height, window.innerHeight];", board)


def _to_viewport(points_m, rect) -> tuple:
    """Board points (K, 2) m -> whole viewport pixels (K, 2), and the board points those pixels are.

    The page maps its drawing area onto the whole board, aspect kept and centred; this is
    the same map worked out from the canvas's box, independently of the page's code.
    """
    left, top, width, height, inner_h = rect
    px_per_m = min(width / BOARD[0], height / BOARD[1])
    centre = np.array([left + width / 2, top + height / 2])
    px = np.round(centre + np.column_stack([points_m[:, 0], -points_m[:, 1]]) * px_per_m).astype(int)
    assert px[:, 1].max() < inner_h and px[:, 1].min() >= 0, "the stroke is outside the viewport"
    return px, (px - centre) / px_per_m * np.array([1, -1])


def _draw(driver, points_m, kind="pen", settle_s=1.2):
    """Pointer down at the first point, wait (the pen is placed), draw through the rest, up.

    Returns the board points (K, 2) m that the pixels drawn stand for.
    """
    from selenium.webdriver.common.actions import interaction
    from selenium.webdriver.common.actions.action_builder import ActionBuilder
    from selenium.webdriver.common.actions.pointer_input import PointerInput

    px, sent = _to_viewport(np.asarray(points_m, dtype=float), _board_rect(driver))
    device = PointerInput(interaction.POINTER_PEN if kind == "pen" else interaction.POINTER_TOUCH, kind)
    actions = ActionBuilder(driver, mouse=device, duration=50)
    actions.pointer_action.move_to_location(int(px[0, 0]), int(px[0, 1]))
    actions.pointer_action.pointer_down()
    actions.pointer_action.pause(settle_s)
    for x, y in px[1:]:
        actions.pointer_action.move_to_location(int(x), int(y))
    actions.pointer_action.pointer_up()
    actions.perform()
    return sent


def _text(driver, element_id):
    from selenium.webdriver.common.by import By

    return driver.find_element(By.ID, element_id).text


def _wait(driver, what, timeout_s):
    from selenium.webdriver.support.ui import WebDriverWait

    WebDriverWait(driver, timeout_s, poll_frequency=0.05).until(lambda d: what())


def _click_execute(driver, point_m, kind="pen"):
    return _draw(driver, np.asarray([point_m, point_m]), kind=kind, settle_s=0.05)[0]


def _run_summaries(tmp_path):
    return sorted((tmp_path / "runs").glob("studio_s_*/summary.json"))


def _wait_run_saved(tmp_path, n, timeout_s=90):
    deadline = time.monotonic() + timeout_s
    while len(_run_summaries(tmp_path)) < n or not all((f.parent / "report.html").exists()
                                                      for f in _run_summaries(tmp_path)):
        assert time.monotonic() < deadline, "run folder not written"
        time.sleep(0.2)
    return _run_summaries(tmp_path)[n - 1].parent


def _log(folder):
    with np.load(folder / "log.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.skipif(bool(missing_browser()), reason=missing_browser() or "")
def test_draw_learn_execute_push_and_touch_in_chromium(tmp_path):
    from robot_app.sim.executor import FIELD, PUSH

    studio = Studio(tmp_path)
    assert re.fullmatch(r"http://127\.0\.0\.1:\d+/\?token=\S+", studio.url), "".join(studio.lines)
    driver = chromium()
    try:
        driver.get(studio.url)
        _wait(driver, lambda: _text(driver, "status") == "ready", 60)
        # ----- three pen takes
        drawn = []
        for k, dv in enumerate(TAKE_OFFSETS_M):
            drawn.append(_draw(driver, stroke_m(dv)))
            _wait(driver, lambda: _text(driver, "status").startswith("saved demo_"), 30)
            _wait(driver, lambda: len(driver.find_elements("css selector", "#takes li")) == k + 1, 30)
        assert len(driver.find_elements("css selector", "#takes li button.delete")) == 3
        # ----- learn
        driver.find_element("id", "learn").click()
        t_click = time.time()
        _wait(driver, lambda: "passed" in _text(driver, "certificate") or "failed:" in _text(driver, "certificate"), 240)
        certificate = _text(driver, "certificate")
        _wait(driver, lambda: driver.execute_script("return window.studioStats.fieldShownMs") is not None, 30)
        click_to_field_s = (driver.execute_script("return window.studioStats.fieldShownMs - "
                                                  "window.studioStats.learnClickMs") or 0) / 1e3
        assert "passed" in certificate, certificate
        assert (tmp_path / "models" / "s.pt").is_file() and (tmp_path / "models" / "s.train.csv").is_file()
        learned_shot = tmp_path / "learned.png"
        driver.save_screenshot(str(learned_shot))
        # ----- execute from a click a few cm from the first take's start
        driver.find_element("id", "mode-execute").click()
        start = stroke_m(0.0)[0] + np.array([0.03, -0.02])
        clicked = _click_execute(driver, start)
        _wait(driver, lambda: _text(driver, "status") == "running", 20)
        _wait(driver, lambda: _text(driver, "status").startswith(("converged", "did not")), 60)
        assert _text(driver, "status").startswith("converged"), _text(driver, "status")
        first = _wait_run_saved(tmp_path, 1)
        summary = json.loads((first / "summary.json").read_text())
        log = _log(first)
        field = log["phase"] == FIELD
        np.testing.assert_allclose(summary["starts"][0]["start_board_m"], clicked, atol=1e-9)
        assert np.linalg.norm(log["p_board_m"][field][0] - clicked) <= 3e-3
        goal = log["goal_board_m"]
        assert np.linalg.norm(log["p_board_m"][-1] - goal) <= 1e-3  # where the run ended (held at rest)
        assert summary["all_converged"] and summary["max_final_error_mm"] <= 1.0
        assert (first / "report.html").stat().st_size > 1000
        # ----- a push: a drag while it runs pulls the pen >= 2 cm off the field's path; it still converges
        second_start = stroke_m(0.012)[0] + np.array([0.02, 0.0])
        _click_execute(driver, second_start)
        _wait(driver, lambda: _text(driver, "phase") == "running", 30)
        time.sleep(0.4)
        pen = np.array(driver.execute_script("return pen"))
        pull_to = pen + np.array([0.0, 0.05])
        _draw(driver, np.asarray([pull_to, pull_to + [0.005, 0.0]]), settle_s=0.6)
        execute_shot = tmp_path / "execute.png"
        driver.save_screenshot(str(execute_shot))
        _wait(driver, lambda: _text(driver, "status").startswith(("converged", "did not")), 60)
        assert _text(driver, "status").startswith("converged"), _text(driver, "status")
        second = _wait_run_saved(tmp_path, 2)
        log2, summary2 = _log(second), json.loads((second / "summary.json").read_text())
        pushed = log2["phase"] == PUSH
        assert pushed.any()
        off_path = point_to_polyline_distance(log2["p_board_m"][pushed], log2["rollout_00_board_m"])
        assert off_path.max() >= 0.02, off_path.max()
        assert summary2["all_converged"] and len(summary2["pushes"]) >= 1
        assert np.linalg.norm(log2["p_board_m"][-1] - log2["goal_board_m"]) <= 1e-3
        # ----- touch: a tap starts an execution, a finger draws a take
        _click_execute(driver, stroke_m(-0.012)[0] + np.array([0.0, -0.03]), kind="touch")
        _wait(driver, lambda: _text(driver, "status") == "running", 20)
        _wait(driver, lambda: _text(driver, "status").startswith(("converged", "did not")), 60)
        assert _text(driver, "status").startswith("converged"), _text(driver, "status")
        driver.find_element("id", "mode-record").click()
        touch_drawn = _draw(driver, stroke_m(0.02), kind="touch")
        _wait(driver, lambda: _text(driver, "status").startswith("saved demo_003"), 30)
        console = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    finally:
        driver.quit()
        code, err = studio.finish() if studio.proc.poll() is None else (studio.proc.returncode, "".join(studio.lines))
        studio.kill()
    assert code == 0 and "Traceback" not in err, err
    assert console == []
    # the takes are the strokes drawn: first sample where the pen went down, every point on the drawn path
    from robot_app.io.demos import read_demo

    for k, points in enumerate([*drawn, touch_drawn]):
        p = read_demo(tmp_path / "demos" / "s" / f"demo_{k:03d}.npz", 100.0)["p_board_m"]
        assert np.linalg.norm(p[0] - points[0]) <= 3e-3, k
        assert point_to_polyline_distance(p, points).max() <= 3e-3, k
    # the live loop kept real time while the model was learning (the loop's own tick stamps)
    trace = json.loads(studio.trace.read_text())
    learn = trace["learn"][0]
    assert learn["start_epoch_s"] >= t_click - 5 and learn["passed"]
    ticks = [(np.array(lp["epoch_s"]), np.array(lp["work_s"]), lp["tick_s"]) for lp in trace["loops"]]
    inside = [(e[(e >= learn["start_epoch_s"]) & (e <= learn["end_epoch_s"])], w[(e >= learn["start_epoch_s"])
               & (e <= learn["end_epoch_s"])], dt) for e, w, dt in ticks]
    n_ticks = sum(len(e) for e, _, _ in inside)
    sim_s = sum(len(e) * dt for e, _, dt in inside)
    wall_s = learn["end_epoch_s"] - learn["start_epoch_s"]
    work_max_s = max(w.max() for e, w, _ in inside if len(w))
    print(f"learning {wall_s:.1f} s (click to field {click_to_field_s:.1f} s): {n_ticks} ticks, real-time factor "
          f"{sim_s / wall_s:.3f}, longest tick work {work_max_s * 1e3:.1f} ms")
    assert sim_s / wall_s >= 0.95
    assert work_max_s < 0.05
    assert learned_shot.stat().st_size > 10_000 and execute_shot.stat().st_size > 10_000
