"""The browser drawing pad: its server's security, its message parsing, and a stroke drawn with
pen pointer actions in a real headless Chromium, checked against the recorded demo."""

import json
import re
import signal
import time

import numpy as np
import pytest
from procs import http_status
from sim_fixtures import write_default_calibration

from robot_app.benchmarks.harness import Recorder, chromium, missing_browser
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


def test_binds_loopback_and_refuses_requests_without_the_token(pad):
    assert pad.server.socket.getsockname()[0] == "127.0.0.1"
    base = pad.origin
    for path in ("/", "/pad.js", "/view.jpg", "/ws", "/?token=wrong", f"/pad.js?token={pad.token}x"):
        status, body = http_status(base + path)
        assert status == 403, path
        assert b"Open the address that the recorder printed in its terminal" in body and b"?token=" in body
    status, body = http_status(pad.url)
    assert status == 200 and b'<canvas id="board"' in body
    assert f"pad.js?token={pad.token}".encode() in body  # the page's own links carry the token
    assert http_status(f"{base}/pad.js?token={pad.token}")[0] == 200
    assert http_status(f"{base}/nothing?token={pad.token}")[0] == 404


def test_websocket_needs_the_token_and_the_pads_own_origin(pad):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    ws_url = f"ws://127.0.0.1:{pad.port}/ws"
    # the Origin must be the page's own: http:// + the Host the upgrade was sent to (here 127.0.0.1:port)
    for url, origin in ((ws_url, pad.origin), (f"{ws_url}?token={pad.token}", "http://evil.example"),
                        (f"{ws_url}?token={pad.token}", f"http://localhost:{pad.port}"),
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


def test_access_urls_and_origin_rules():
    from robot_app.teleop import access

    lan = access.lan_addresses()
    assert all(not ip.startswith("127.") for ip in lan)
    assert access.page_urls("0.0.0.0", 8123, "T") == [f"http://{ip}:8123/?token=T" for ip in lan] + \
        ["http://localhost:8123/?token=T"]
    assert access.page_urls("192.0.2.7", 8123, "T") == ["http://192.0.2.7:8123/?token=T"]
    assert access.origin_matches_host("http://192.0.2.7:8123", "192.0.2.7:8123")
    assert access.origin_matches_host("http://LOCALHOST:8123", "localhost:8123")
    assert not access.origin_matches_host("http://192.0.2.7:8124", "192.0.2.7:8123")
    assert not access.origin_matches_host("https://192.0.2.7:8123", "192.0.2.7:8123")
    assert not access.origin_matches_host(None, "192.0.2.7:8123") and not access.origin_matches_host("http://a", None)
    assert access.token_ok("/x?token=T", "T") and not access.token_ok("/x?token=U", "T")
    assert not access.token_ok("//[?token=T", "T")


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


NEEDS_BROWSER = pytest.mark.skipif(bool(missing_browser()), reason=missing_browser() or "")


def _open_pad(driver, url):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    from robot_app.benchmarks.harness import watch_pointer

    driver.get(url)
    status = driver.find_element(By.ID, "status")
    WebDriverWait(driver, 30).until(lambda d: status.text == "ready" or d.find_element(By.ID, "pen").text != "–")
    board = driver.find_element(By.ID, "board")
    watch_pointer(driver, board)
    return status, board


def _px_per_m(driver, board):
    from robot_app.benchmarks.harness import board_px_per_m

    return board_px_per_m(driver, board, BOARD)


def _check_demo(path, drawn_m, px_per_m):
    """A demo against the drawn stroke: first and last sample within 3 mm of pen down and up, the path both
    ways within 3 mm + one CSS pixel."""
    from robot_app.benchmarks.teleop import TOL_M, stroke_fidelity

    got = stroke_fidelity(read_demo(path, 100.0)["p_board_m"], drawn_m)
    tol_mm = (TOL_M + 1.0 / px_per_m) * 1e3
    assert got["first_mm"] < TOL_M * 1e3 and got["last_mm"] < TOL_M * 1e3 and got["recorded_to_drawn_mm"] < tol_mm \
        and got["drawn_to_recorded_mm"] < tol_mm, (path.name, got)
    return got


@NEEDS_BROWSER
def test_pen_strokes_begun_away_from_the_pen_are_recorded_from_pen_down_to_pen_up(tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    from robot_app.benchmarks.harness import drawn_speed_m_s, pen_stroke
    from robot_app.benchmarks.teleop import AWAY_STROKES

    rec = _start_recorder(tmp_path)
    driver = chromium()
    drawn, speeds = [], []
    try:
        status, board = _open_pad(driver, rec.url)
        rest, _px_per_m_first = np.zeros(2), _px_per_m(driver, board)
        for k, (corners, speed) in enumerate(AWAY_STROKES):
            assert np.linalg.norm(np.subtract(corners[0], rest)) >= 0.10  # begun away from where the pen rests
            px_per_m = _px_per_m(driver, board)
            # slow strokes in 25 px moves; the W corner to corner (each WebDriver move costs 10-100 ms)
            drawn.append(pen_stroke(driver, board, corners, px_per_m, speed, step_px=25 if speed < 0.3 else None))
            speeds.append(drawn_speed_m_s(driver, px_per_m)[0])
            WebDriverWait(driver, 60).until(lambda d: status.text.startswith(f"saved demo_00{k}"))
            rest = drawn[-1][-1]
        take = driver.find_element(By.ID, "take").text
        shot = tmp_path / "pad.png"
        driver.save_screenshot(str(shot))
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
    # the W (0.6 m/s nominal; 0.47-0.77 measured on the page's own time stamps, slower when the machine is busy)
    assert speeds[1] > 0.3, speeds  # is drawn above the 0.3 m/s cap
    folder = tmp_path / "demos" / "pad"
    assert sorted(p.name for p in folder.glob("demo_*.npz")) == ["demo_000.npz", "demo_001.npz", "demo_002.npz"]
    for k, stroke in enumerate(drawn):  # no approach line, nothing cut, nothing lost at the end
        _check_demo(folder / f"demo_00{k}.npz", stroke, px_per_m)
    assert px_per_m == pytest.approx(_px_per_m_first, rel=1e-6)  # the layout kept the board's scale
    meta = json.loads((folder / "meta.json").read_text())
    assert [e["source"] for e in meta["episodes"]] == ["browser"] * 3
    assert meta["episodes"][1]["take"]["at_cap_fraction"] > 0.2  # the W was drawn at the cap
    assert "demo_002.npz" in take and "duration" in take and "peak speed" in take, take  # the page's last-take panel
    saved_lines = [line for line in err.splitlines() if line.startswith("saved demo_")]
    assert len(saved_lines) == 3 and all(" mm, peak " in line for line in saved_lines), err
    assert "warning: at the speed cap" in saved_lines[1], saved_lines  # the terminal says the W was slowed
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


def test_when_the_controlling_page_leaves_the_oldest_other_page_takes_control(pad):
    """A reloaded tab can connect before the old one has closed: it must not stay a watcher."""
    from websockets.sync.client import connect

    url, start = f"ws://127.0.0.1:{pad.port}/ws?token={pad.token}", json.dumps({"type": "command", "name": "start"})

    def received_within(seconds):
        deadline = time.monotonic() + seconds
        while not (got := pad.poll()) and time.monotonic() < deadline:
            time.sleep(0.01)
        return got

    with connect(url, origin=pad.origin, open_timeout=5) as old, \
            connect(url, origin=pad.origin, open_timeout=5) as reloaded:
        reloaded.send(start)
        assert received_within(0.5) == []  # the old page still controls: the new one watches
        old.close()
        deadline = time.monotonic() + 5
        while pad.clients > 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        reloaded.send(start)
        assert received_within(5) == [Command("start")]


@NEEDS_BROWSER
def test_the_pad_through_a_lan_address_records_and_a_second_tab_only_watches(tmp_path):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import WebDriverWait

    from robot_app.benchmarks.harness import pen_stroke
    from robot_app.teleop.access import lan_addresses

    lan = lan_addresses()
    if not lan:
        pytest.skip("this machine has no non-loopback IPv4 address")
    cal = write_default_calibration(tmp_path / "board.json")
    rec = Recorder("browser", ["--skill", "pad", "--calibration", cal, "--demos-dir", tmp_path / "demos",
                               "--host", "0.0.0.0"], tmp_path)
    folder = tmp_path / "demos" / "pad"
    driver = chromium()
    try:
        urls = rec.urls
        port = re.match(r"http://[^/]+:(\d+)/", urls[0]).group(1)
        token = urls[0].rpartition("token=")[2]
        assert urls == [f"http://{ip}:{port}/?token={token}" for ip in lan] + [f"http://localhost:{port}/?token={token}"]
        status, board = _open_pad(driver, urls[0])  # through the LAN address, as from a tablet
        first = driver.current_window_handle
        drawn = pen_stroke(driver, board, [(-0.12, 0.1), (-0.05, 0.0), (0.02, 0.08)], _px_per_m(driver, board), 0.15,
                           step_px=25)
        WebDriverWait(driver, 60).until(lambda d: status.text.startswith("saved demo_000"))
        # a second tab (through localhost) only watches: a notice, its strokes and keys do nothing
        driver.switch_to.new_window("tab")
        status2, board2 = _open_pad(driver, urls[-1])
        notice = driver.find_element(By.ID, "viewonly")
        WebDriverWait(driver, 10).until(lambda d: notice.is_displayed())
        assert "another page controls" in notice.text
        pen_stroke(driver, board2, [(0.1, -0.1), (0.15, 0.05)], _px_per_m(driver, board2), 0.3)
        ActionChains(driver).send_keys("r").perform()
        time.sleep(2.0)
        assert sorted(p.name for p in folder.glob("demo_*.npz")) == ["demo_000.npz"]
        # it takes control; the first tab then shows the notice
        driver.find_element(By.ID, "takecontrol").click()
        WebDriverWait(driver, 10).until(lambda d: not notice.is_displayed())
        driver.switch_to.window(first)
        WebDriverWait(driver, 10).until(lambda d: d.find_element(By.ID, "viewonly").is_displayed())
        driver.switch_to.window(driver.window_handles[-1])
        ActionChains(driver).send_keys("r").perform()  # R: redo deletes the demo saved last
        WebDriverWait(driver, 20).until(lambda d: not (folder / "demo_000.npz").exists())
        ActionChains(driver).send_keys(Keys.ESCAPE).perform()  # Esc: quit
        code, err = rec.finish()
        console = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    finally:
        driver.quit()
        rec.kill()
    assert code == 0, err
    assert console == []
    assert "redo: deleted demo_000.npz" in err
    meta = json.loads((folder / "meta.json").read_text())
    assert meta["episodes"] == [] and [e["file"] for e in meta["deleted_episodes"]] == ["demo_000.npz"]
    assert meta["deleted_episodes"][0]["source"] == "browser"
    assert len(drawn) > 2


def _wait_for_control(ws, timeout_s=30.0):
    """Read the page's messages until its state says it is the page in control."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = ws.recv(timeout=timeout_s)
        if isinstance(msg, str) and json.loads(msg).get("control"):
            return
    raise AssertionError(f"the page was not given control within {timeout_s:.0f} s")


def test_hostile_clients_do_not_disturb_the_recording_terminal(tmp_path):
    """Broken handshakes, a deeply nested message, an oversize one and a flood of 150k messages:
    no traceback, bounded memory, one summary line, and the session still ends normally."""
    import socket

    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    rec = _start_recorder(tmp_path)
    port, token = re.match(r"http://127\.0\.0\.1:(\d+)/\?token=(\S+)", rec.url).groups()
    ws_url, origin = f"ws://127.0.0.1:{port}/ws?token={token}", f"http://127.0.0.1:{port}"

    def rss_mb():
        return int(re.search(r"VmRSS:\s+(\d+)", open(f"/proc/{rec.proc.pid}/status").read()).group(1)) / 1024

    try:
        for k in range(80):  # broken clients: garbage, a handshake without its key, a cut request, a broken path
            with socket.create_connection(("127.0.0.1", int(port)), timeout=5) as s:
                s.sendall([b"\x16\x03\x01\x02\x00garbage\r\n\r\n",
                           f"GET /ws?token={token} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nOrigin: {origin}\r\n"
                           f"Upgrade: websocket\r\nConnection: Upgrade\r\n\r\n".encode(),
                           b"GET /ws?tok",
                           f"GET //[?token={token} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode()][k % 4])
                if k % 4 == 3:  # once 'process_request failed' and a traceback in the terminal; now a 403
                    assert s.recv(100).startswith(b"HTTP/1.1 403")
        with connect(ws_url, origin=origin, open_timeout=10) as ws:
            ws.send("[" * 2000 + "]" * 2000)  # deep nesting: once a RecursionError in the terminal
            ws.send('{"type": "pointer", "kind": "move", "u": ' + "[" * 1000 + "]" * 1000 + "}")
            ws.send(json.dumps({"type": "command", "name": "start"}))  # read after them: its state says they were read
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                msg = ws.recv(timeout=10)
                if isinstance(msg, str) and json.loads(msg).get("recording"):
                    break
            ws.send(json.dumps({"type": "command", "name": "discard"}))
        before = rss_mb()
        with connect(ws_url, origin=origin, open_timeout=10) as ws:  # a flood: dropped over the budget, then cut
            move = json.dumps({"type": "pointer", "kind": "move", "u": 0.01, "v": 0.02, "t_ms": 1.0})
            try:
                for _ in range(150_000):
                    ws.send(move)
            except ConnectionClosed:
                pass
        with connect(ws_url, origin=origin, open_timeout=10) as ws:  # the session took all that and is still live
            _wait_for_control(ws)
            ws.send(json.dumps({"type": "command", "name": "start"}))
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                msg = ws.recv(timeout=10)
                msg = json.loads(msg) if isinstance(msg, str) else None
                if isinstance(msg, dict) and msg.get("type") == "state" and msg["recording"]:
                    break
            grown = rss_mb() - before
            assert msg["recording"]
        with connect(ws_url, origin=origin, open_timeout=10) as ws:  # a message over the size bound closes it
            ws.send("x" * 100_000)
            with pytest.raises(ConnectionClosed) as closed:
                for _ in range(10_000):
                    ws.recv(timeout=10)
            assert closed.value.rcvd.code == 1009  # "message too big"
        with connect(ws_url, origin=origin, open_timeout=10) as ws:
            _wait_for_control(ws)  # the page before may still be closing on the server's side
            ws.send(json.dumps({"type": "command", "name": "quit"}))
            code, err = rec.finish()
    finally:
        rec.kill()
    assert code == 0, err
    assert "Traceback" not in err and "RecursionError" not in err, err
    assert grown < 15, f"RSS grew {grown:.0f} MB over 150k messages"
    summary = [line for line in err.splitlines() if line.startswith("pad: ignored ")]
    assert len(summary) == 1 and "nested too deep" in summary[0], err
    assert "over 1000/s" in summary[0], err
    assert len([line for line in err.splitlines() if line.startswith("pad: ")]) < 10, err  # said once per kind


def test_the_websocket_librarys_error_reports_are_counted_not_printed(capfd, monkeypatch):
    said = []
    monkeypatch.setattr(WebPad, "_http", lambda self, connection, request: 1 / 0)  # a failure inside the library
    server = WebPad(BOARD, say=said.append)
    server.start()
    try:
        for _ in range(5):
            assert http_status(server.url)[0] == 500
    finally:
        server.close()
    err = capfd.readouterr().err
    assert "Traceback" not in err and "ZeroDivisionError" not in err, err
    assert said[0].startswith("pad: broken connection (process_request failed)")
    assert said[-1] == "pad: ignored 5 x broken connection (process_request failed)"
