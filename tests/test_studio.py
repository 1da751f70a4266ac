"""The studio: its server's security, its pen-down placement, its pacing, and the whole loop in a
real headless Chromium (pen takes, learn, execute from a click, a push, touch), checked against
the files it writes and the live loop's own tick stamps."""

import json
import re
import time

import numpy as np
import pytest
from procs import http_status
from sim_fixtures import write_default_calibration

from robot_app.benchmarks.harness import chromium, missing_browser
from robot_app.geometry import point_to_polyline_distance
from robot_app.studio.live import Pacer, hand_step
from robot_app.studio.server import StudioServer
from robot_app.studio.session import PageInput, model_is_newer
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


def test_the_server_binds_loopback_and_needs_the_token_everywhere(server):
    assert server.server.socket.getsockname()[0] == "127.0.0.1"
    base = f"http://127.0.0.1:{server.port}"
    for path in ("/", "/studio.js", "/field.png", "/view.jpg", "/ws", "/?token=wrong"):
        code, body = http_status(base + path)
        assert code == 403 and b"the studio" in body and b"?token=" in body, path
    url = server.urls()[0]
    code, body = http_status(url)
    assert code == 200 and b'id="board"' in body and f"studio.js?token={server.token}".encode() in body
    server.publish_file("/field.png", b"\x89PNG...", "image/png")
    assert http_status(f"{base}/field.png?token={server.token}") == (200, b"\x89PNG...")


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


def test_learn_asks_before_replacing_a_newer_model_it_did_not_write(tmp_path):
    import os

    takes, model = tmp_path / "demos" / "s", tmp_path / "s.pt"
    takes.mkdir(parents=True)
    (takes / "demo_000.npz").write_bytes(b"x")
    assert not model_is_newer(model, takes, None)  # no model yet
    model.write_bytes(b"m")
    os.utime(takes / "demo_000.npz", (1000, 1000))
    os.utime(model, (2000, 2000))
    assert model_is_newer(model, takes, None)  # trained elsewhere after the takes: ask
    assert not model_is_newer(model, takes, 2000.0)  # the file this studio wrote: replace
    os.utime(takes / "demo_000.npz", (3000, 3000))
    assert not model_is_newer(model, takes, None)  # older than a take: out of date, replace


def test_lan_urls_for_all_interfaces():
    s = StudioServer(lambda: {}, lambda msg: None, host="0.0.0.0")
    try:
        urls = s.urls()
    finally:
        s.server.socket.close()
    assert urls[-1] == f"http://localhost:{s.port}/?token={s.token}"
    assert not any("0.0.0.0" in u for u in urls)


class _View:
    def __init__(self, recording):
        self.recording = recording


def test_page_events_reach_the_core_in_order_and_leaving_waits_for_the_take():
    page = PageInput(lambda view: None)
    page.show(_View(False))
    stroke = [PointerEvent("down", (0.1, 0.05), t_s=1.0), PointerEvent("move", (0.11, 0.05), t_s=1.02)]
    for ev in stroke:
        page.push(ev)
    page.leave.set()
    assert page.poll() == stroke  # pen down: no quit
    page.show(_View(True))
    page.push(PointerEvent("up", (0.11, 0.05), t_s=1.05))
    assert page.poll() == [PointerEvent("up", (0.11, 0.05), t_s=1.05)]  # the take is being finished
    page.show(_View(False))  # saved
    assert page.poll() == [Command("quit")]
    assert len(page.stamps.epoch_s) == len(page.stamps.cpu_s) == 2  # every poll after the first is a stamped tick


def test_tick_stamps_count_cpu_time_and_not_sleep():
    from robot_app.studio.live import TickStamps

    stamps = TickStamps()
    stamps.stamp()
    time.sleep(0.05)
    stamps.stamp()
    t0 = time.thread_time()
    while time.thread_time() - t0 < 0.03:
        pass
    stamps.stamp()
    assert len(stamps.epoch_s) == 2 and stamps.epoch_s[1] - stamps.epoch_s[0] >= 0.025
    assert stamps.cpu_s[0] < 0.02 and stamps.cpu_s[1] >= 0.03
    assert all(d >= 0 for d in stamps.delay_s)


def test_decimate_keeps_the_ends_and_vertices_at_least_the_spacing_apart():
    from robot_app.robot.paths import decimate

    line = np.column_stack([np.linspace(0, 0.1, 101), np.zeros(101)])  # 1 mm steps
    out = decimate(line, 0.0025)
    assert np.array_equal(out[0], line[0]) and np.array_equal(out[-1], line[-1])
    assert np.all(np.linalg.norm(np.diff(out[:-1], axis=0), axis=1) >= 0.0025 - 1e-12)
    assert len(out) == 35  # every third 1 mm vertex (3 mm >= 2.5 mm), then the end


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


def test_the_pushing_hand_caps_speed_and_acceleration_and_arrives_at_rest():
    p, v, dt = np.zeros(2), np.zeros(2), 0.004
    speeds, path = [], [p]
    for _ in range(400):
        p, v = hand_step(p, v, [0.05, 0.0], dt, max_speed=0.2, max_accel=2.0)
        speeds.append(np.linalg.norm(v))
        path.append(p)
    assert np.allclose(p, [0.05, 0.0], atol=1e-6) and speeds[-1] == 0.0
    assert max(speeds) <= 0.2 + 1e-12
    assert np.max(np.abs(np.diff([0.0, *speeds]))) <= 2.0 * dt + 1e-12
    assert np.array(path)[:, 0].max() <= 0.05 + 1e-3  # overshoots the pointer by under 1 mm


# ----- the whole studio in a real browser -------------------------------------------------------
@pytest.mark.skipif(bool(missing_browser()), reason=missing_browser() or "")
def test_draw_learn_execute_push_and_touch_in_chromium(tmp_path):
    from robot_app.benchmarks.studio import (TAKE_OFFSETS_M, StudioProcess, click, draw, executions_started,
                                             loop_while, read_log, stroke_m, text, wait_execution, wait_for,
                                             wait_run_folder)
    from robot_app.io.demos import read_demo
    from robot_app.sim.executor import FIELD, PUSH

    studio = StudioProcess(tmp_path, write_default_calibration(tmp_path / "board.json"),
                           extra=["--video-size", "640x360", "--video-fps", "15"])  # the video on request: small
    assert re.fullmatch(r"http://127\.0\.0\.1:\d+/\?token=\S+", studio.url), studio.stderr
    driver = chromium()
    try:
        driver.get(studio.url)
        wait_for(driver, lambda: text(driver, "status") == "ready", 60)
        # a long status (a run saved under a long path) stays one line: the board does not move under the pen
        top = "return document.getElementById('board').getBoundingClientRect().top"
        before = driver.execute_script(top)
        driver.execute_script("setStatus('saved ' + '/a_long_folder'.repeat(40))")
        assert driver.execute_script(top) == before
        driver.execute_script("setStatus('ready')")
        # ----- three pen takes
        drawn = []
        for k, dv in enumerate(TAKE_OFFSETS_M):
            drawn.append(draw(driver, stroke_m(dv)))
            wait_for(driver, lambda: text(driver, "status").startswith(f"saved demo_{k:03d}"), 30)
            wait_for(driver, lambda: len(driver.find_elements("css selector", "#takes li")) == k + 1, 30)
        # a fourth, unwanted take goes with its delete button (the others keep their names)
        draw(driver, np.array([[0.1, 0.1], [0.12, 0.1], [0.14, 0.11]]))
        wait_for(driver, lambda: len(driver.find_elements("css selector", "#takes li")) == 4, 30)
        driver.find_elements("css selector", "#takes li button.delete")[3].click()
        wait_for(driver, lambda: len(driver.find_elements("css selector", "#takes li")) == 3, 30)
        assert sorted(f.name for f in (tmp_path / "demos" / "s").glob("demo_*.npz")) == \
            ["demo_000.npz", "demo_001.npz", "demo_002.npz"]
        # ----- learn
        driver.find_element("id", "learn").click()
        wait_for(driver, lambda: "passed" in text(driver, "certificate") or "failed:" in text(driver, "certificate"), 300)
        certificate = text(driver, "certificate")
        assert "passed" in certificate, certificate
        wait_for(driver, lambda: driver.execute_script("return window.studioStats.fieldShownMs") is not None, 30)
        assert (tmp_path / "models" / "s.pt").is_file() and (tmp_path / "models" / "s.train.csv").is_file()
        # ----- execute from a click a few cm from the first take's start
        driver.find_element("id", "mode-execute").click()
        clicked = click(driver, stroke_m(0.0)[0] + np.array([0.03, -0.02]))
        status = wait_execution(driver, 0)
        assert status.startswith("converged"), status
        first = wait_run_folder(tmp_path / "runs", 1)
        summary, log = json.loads((first / "summary.json").read_text()), read_log(first)
        np.testing.assert_allclose(summary["starts"][0]["start_board_m"], clicked, atol=1e-9)
        assert np.linalg.norm(log["p_board_m"][log["phase"] == FIELD][0] - clicked) <= 3e-3
        assert np.linalg.norm(log["p_board_m"][-1] - log["goal_board_m"]) <= 1e-3  # where the run ended (at rest)
        assert summary["all_converged"] and summary["max_final_error_mm"] <= 1.0
        assert first.name == "studio_s_001" and (first / "report.html").stat().st_size > 1000
        # ----- a push: a drag while it runs pulls the pen >= 2 cm off the field's path; it still converges
        started = executions_started(driver)
        click(driver, stroke_m(0.012)[0] + np.array([0.02, 0.0]))
        wait_for(driver, lambda: text(driver, "phase") == "running", 30)
        time.sleep(0.3)
        before = np.array(driver.execute_script("return pen"))
        time.sleep(0.1)
        pen = np.array(driver.execute_script("return pen"))
        # pull across the pen's motion (towards the board's centre): along it, a pull moves the pen on its own path
        heading = (pen - before) / max(np.linalg.norm(pen - before), 1e-9)
        across = np.array([-heading[1], heading[0]])
        across = across if across @ -pen >= 0 else -across
        draw(driver, np.asarray([pen + 0.05 * across, pen + 0.05 * across + 0.005 * heading]), settle_s=0.6)
        status = wait_execution(driver, started)
        assert status.startswith("converged"), status
        second = wait_run_folder(tmp_path / "runs", 2)
        log2, summary2 = read_log(second), json.loads((second / "summary.json").read_text())
        pushed = log2["phase"] == PUSH
        off_path = point_to_polyline_distance(log2["p_board_m"][pushed], log2["rollout_00_board_m"])
        assert off_path.max() >= 0.02, off_path.max()
        assert summary2["all_converged"] and len(summary2["pushes"]) == 1
        assert np.linalg.norm(log2["p_board_m"][-1] - log2["goal_board_m"]) <= 1e-3
        # ----- the goal dragged 3 cm left; then a tap (touch) starts an execution, which ends there
        goal = log2["goal_board_m"]
        new_goal = draw(driver, np.asarray([goal, goal + [-0.01, 0.0], goal + [-0.02, 0.0], goal + [-0.03, 0.0]]),
                        settle_s=0.2)[-1]
        wait_for(driver, lambda: text(driver, "status").startswith("goal moved"), 30)
        started = executions_started(driver)
        click(driver, stroke_m(-0.012)[0] + np.array([0.0, -0.03]), kind="touch")
        status = wait_execution(driver, started)
        assert status.startswith("converged"), status
        third = wait_run_folder(tmp_path / "runs", 3)
        log3 = read_log(third)
        np.testing.assert_allclose(log3["goal_board_m"], new_goal, atol=1e-9)
        assert np.linalg.norm(log3["p_board_m"][-1] - new_goal) <= 1e-3
        # ----- a finger draws a take
        driver.find_element("id", "mode-record").click()
        touch_drawn = draw(driver, stroke_m(0.02), kind="touch")
        wait_for(driver, lambda: text(driver, "status").startswith("saved demo_004"), 30)
        # ----- the first run's video, on request, rendered off the live loop
        driver.find_elements("css selector", "#runs li button.video")[0].click()
        wait_for(driver, lambda: driver.find_elements("css selector", "#runs li button.video")[0].text
                 == "video written", 600)
        assert (first / "video.mp4").stat().st_size > 10_000
        assert json.loads((first / "summary.json").read_text())["video"]["files"] == [str(first / "video.mp4")]
        console = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    finally:
        driver.quit()
        code, err = studio.finish()
        studio.kill()
    assert code == 0 and "Traceback" not in err, err
    assert console == []
    # the live loop kept real time while the model was learning (from the loop's own tick stamps)
    trace = json.loads(studio.trace.read_text())
    learn = trace["learn"][0]
    loop = loop_while(trace, learn["start_epoch_s"], learn["end_epoch_s"])
    print(f"while learning ({loop['wall_s']:.1f} s, loop priority raised: {trace['loop_priority_raised']}): {loop}")
    assert learn["passed"]
    # what the loop itself does, whatever else runs: under 50 ms of CPU per tick, under half a core
    assert loop["tick_cpu_max_ms"] < 50.0, loop
    assert loop["cpu_share"] < 0.5, loop
    # real time on the wall clock: where the loop could raise its priority over the training (it
    # kept 1.00 x, gaps <= 26 ms, with one core busy and in the full parallel suite), or where
    # nothing else took its CPU
    if trace["loop_priority_raised"] or loop["cpu_wait_fraction"] < 0.02:
        assert loop["realtime_factor"] >= 0.95 and loop["tick_gap_max_ms"] < 50.0, loop
    # the takes are the strokes drawn: first sample where the pen went down, every point near the drawn path
    for k, points in zip((0, 1, 2, 4), [*drawn, touch_drawn]):
        p = read_demo(tmp_path / "demos" / "s" / f"demo_{k:03d}.npz", 100.0)["p_board_m"]
        assert np.linalg.norm(p[0] - points[0]) <= 3e-3, k
        assert point_to_polyline_distance(p, points).max() <= 3e-3, k
