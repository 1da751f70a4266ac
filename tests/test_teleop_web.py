"""The browser drawing pad: its server's security, its message parsing, and a stroke drawn with
pen pointer actions in a real headless Chromium, checked against the recorded demo."""

import json
import re
import signal
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
from sim_fixtures import write_default_calibration

from robot_app.benchmarks.harness import Recorder, chromium, missing_browser
from robot_app.geometry import point_to_polyline_distance
from robot_app.io.demos import read_demo
from robot_app.teleop.core import Command, PointerEvent
from robot_app.teleop.web import WebPad, parse_message

BOARD = (0.5, 0.4)


# ----- the server, without a browser ---------------------------------------------------------
@pytest.fixture
def pad():
    server = WebPad(BOARD)
    server.start()
    yield server
    server.close()


def _status(url, headers=None):
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers or {}), timeout=5) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def test_binds_loopback_and_refuses_requests_without_the_token(pad):
    assert pad.server.socket.getsockname()[0] == "127.0.0.1"
    base = pad.origin
    for path in ("/", "/pad.js", "/view.jpg", "/ws", "/?token=wrong", f"/pad.js?token={pad.token}x"):
        assert _status(base + path)[0] == 403, path
    status, body = _status(pad.url)
    assert status == 200 and b'<canvas id="board"' in body
    assert f"pad.js?token={pad.token}".encode() in body  # the page's own links carry the token
    assert _status(f"{base}/pad.js?token={pad.token}")[0] == 200
    assert _status(f"{base}/nothing?token={pad.token}")[0] == 404


def test_websocket_needs_the_token_and_the_pads_own_origin(pad):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    ws_url = f"ws://127.0.0.1:{pad.port}/ws"
    for url, origin in ((ws_url, pad.origin), (f"{ws_url}?token={pad.token}", "http://evil.example"),
                        (f"{ws_url}?token={pad.token}", None)):
        with pytest.raises(InvalidStatus) as e:
            connect(url, origin=origin, open_timeout=5).close()
        assert e.value.response.status_code == 403
    with connect(f"{ws_url}?token={pad.token}", origin=pad.origin, open_timeout=5) as ws:
        assert json.loads(ws.recv(timeout=5)) == {"type": "hello", "board_size_m": list(BOARD)}
        ws.send(json.dumps({"type": "command", "name": "start"}))
        ws.send(json.dumps({"type": "pointer", "kind": "down", "u": 0.1, "v": -0.05}))
        deadline = time.monotonic() + 5
        events = []
        while len(events) < 2 and time.monotonic() < deadline:
            events += pad.poll()
            time.sleep(0.01)
    assert events == [Command("start"), PointerEvent("down", (0.1, -0.05))]


@pytest.mark.parametrize("text", ["", "nonsense", "[1, 2]", '{"type": "command", "name": "format_disk"}',
                                  '{"type": "pointer", "kind": "teleport", "u": 0, "v": 0}', '{"type": 3}'])
def test_junk_messages_are_ignored(text):
    assert parse_message(text, BOARD) is None


@pytest.mark.parametrize("u, v", [(None, None), ("0.1", 0.0), (float("nan"), 0.0), (0.3, 0.0), (0.0, -0.21), (True, 0)])
def test_pointer_points_off_the_board_or_malformed_count_as_off_the_board(u, v):
    text = json.dumps({"type": "pointer", "kind": "move", "u": u, "v": v})
    assert parse_message(text, BOARD) == PointerEvent("move", None)


# ----- the whole mode in a real browser -------------------------------------------------------
def _start_recorder(tmp_path):
    cal = write_default_calibration(tmp_path / "board.json")
    rec = Recorder("browser", ["--skill", "pad", "--calibration", cal, "--demos-dir", tmp_path / "demos"], tmp_path)
    assert re.fullmatch(r"http://127\.0\.0\.1:\d+/\?token=\S+", rec.url), (rec.url, rec.stderr)
    return rec


@pytest.mark.skipif(bool(missing_browser()), reason=missing_browser() or "")
def _pen_readout_m(driver):
    """The pen position the page shows ("u 12.3 mm, v -4.5 mm"), in metres, or None before the first state."""
    from selenium.webdriver.common.by import By

    m = re.match(r"u (-?[\d.]+) mm, v (-?[\d.]+) mm", driver.find_element(By.ID, "pen").text)
    return None if m is None else np.array([float(m.group(1)), float(m.group(2))]) * 1e-3


def test_a_pen_stroke_drawn_in_chromium_is_recorded_by_the_robot(tmp_path):
    from selenium.webdriver.common.actions import interaction
    from selenium.webdriver.common.actions.action_builder import ActionBuilder
    from selenium.webdriver.common.actions.pointer_input import PointerInput
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    rec = _start_recorder(tmp_path)
    driver = chromium()
    try:
        driver.get(rec.url)
        status = driver.find_element(By.ID, "status")
        WebDriverWait(driver, 30).until(lambda d: status.text == "ready")
        driver.find_element(By.ID, "start").click()
        WebDriverWait(driver, 10).until(lambda d: status.text.startswith("recording"))
        board = driver.find_element(By.ID, "board")
        width, height = driver.execute_script("const r = arguments[0].getBoundingClientRect();"
                                              "return [r.width, r.height];", board)
        # an arc from the board centre, as offsets from the element's centre in CSS pixels
        angles = np.linspace(0.0, np.pi / 2, 25)
        offsets = np.column_stack([140 * np.sin(angles), -90 * (1 - np.cos(angles)) - 60 * angles]).astype(int)
        pen = PointerInput(interaction.POINTER_PEN, "pen")
        actions = ActionBuilder(driver, mouse=pen, duration=50)
        actions.pointer_action.move_to(board, 0, 0)
        actions.pointer_action.pointer_down()
        for dx, dy in offsets[1:]:
            actions.pointer_action.move_to(board, int(dx), int(dy))
        actions.pointer_action.pointer_up()
        actions.perform()
        # the robot's pen catches up with the last point, as the page's readout shows (not a fixed sleep: under load it lags)
        px_per_m = min(width / BOARD[0], height / BOARD[1])
        drawn_board_m = np.column_stack([offsets[:, 0], -offsets[:, 1]]) / px_per_m
        WebDriverWait(driver, 20).until(lambda d: _pen_readout_m(d) is not None
                                        and np.linalg.norm(_pen_readout_m(d) - drawn_board_m[-1]) < 1e-3)
        driver.find_element(By.ID, "view")  # the camera view element is on the page
        shot = tmp_path / "pad.png"
        driver.save_screenshot(str(shot))
        driver.find_element(By.ID, "stop").click()
        WebDriverWait(driver, 10).until(lambda d: status.text.startswith("saved demo_"))
        frame_w = driver.execute_script("return document.getElementById('view').naturalWidth")
        driver.find_element(By.ID, "quit").click()
        code, err = rec.finish()
        time.sleep(0.5)  # the session's last state messages have arrived: they must not undo "session ended"
        ended_status = status.text
        start_disabled = driver.find_element(By.ID, "start").get_attribute("disabled")
        console = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    finally:
        driver.quit()
        rec.kill()
    assert code == 0, err
    assert console == []
    assert ended_status == "session ended" and start_disabled, ended_status
    assert frame_w == 320  # a JPEG of the arm arrived from the simulation's camera
    # the page maps its whole drawing area onto the board, aspect kept and centred (drawn_board_m above)
    demo = read_demo(tmp_path / "demos" / "pad" / "demo_000.npz", 100.0)
    p = demo["p_board_m"]
    moving = np.linalg.norm(p - p[0], axis=1) > 1e-3
    dist = point_to_polyline_distance(p[moving], drawn_board_m)
    assert dist.max() < 2e-3, dist.max()  # the robot's pen followed the drawn stroke within 2 mm
    assert np.linalg.norm(p[-1] - drawn_board_m[-1]) < 2e-3
    meta = json.loads((tmp_path / "demos" / "pad" / "meta.json").read_text())
    assert meta["episodes"][0]["source"] == "browser"
    assert shot.stat().st_size > 10_000


def test_ctrl_c_in_the_terminal_keeps_the_episode_in_progress(tmp_path):
    from websockets.sync.client import connect

    rec = _start_recorder(tmp_path)
    port, token = re.match(r"http://127\.0\.0\.1:(\d+)/\?token=(\S+)", rec.url).groups()
    try:
        with connect(f"ws://127.0.0.1:{port}/ws?token={token}", origin=f"http://127.0.0.1:{port}") as ws:
            ws.send(json.dumps({"type": "pointer", "kind": "down", "u": -0.05, "v": 0.0, "t_ms": 1000}))
            for k in range(1, 31):  # 3 cm up in 0.3 s, the pointer held down after it
                ws.send(json.dumps({"type": "pointer", "kind": "move", "u": -0.05, "v": 0.001 * k, "t_ms": 1000 + 10 * k}))
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:  # wait until the robot has drawn it
                msg = ws.recv(timeout=5)
                if isinstance(msg, str) and json.loads(msg).get("type") == "state":
                    state = json.loads(msg)
                    if state["recording"] and np.linalg.norm(np.subtract(state["pen"], [-0.05, 0.03])) < 0.5e-3:
                        break
            rec.proc.send_signal(signal.SIGINT)
            code, err = rec.finish()
    finally:
        rec.kill()
    assert code == 130, err
    assert "Traceback" not in err
    demo = read_demo(tmp_path / "demos" / "pad" / "demo_000_partial.npz", 100.0)
    np.testing.assert_allclose(demo["p_board_m"][-1], [-0.05, 0.03], atol=2e-3)


def test_a_tab_closed_while_recording_keeps_the_episode_after_the_grace_time(pad, monkeypatch):
    import robot_app.teleop.web as web
    from robot_app.teleop.realtime import LiveView

    monkeypatch.setattr(web, "TAB_GONE_S", 0.2)
    view = LiveView(t_s=1.0, q_rad=np.zeros(7), pen_board_m=np.zeros(2), hand_board_m=np.zeros(2), recording=True,
                    episode_s=1.0, episode_id=1, ink_board_m=np.zeros((3, 2)), saved=0, status="recording")
    pad.show(view)
    pad.last_client_s = time.monotonic()  # the page just went away
    assert pad.poll() == []
    time.sleep(0.3)
    assert pad.poll() == [Command("partial")]
    assert pad.poll() == []  # once
