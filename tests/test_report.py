"""The run report: what it computes (V rises, per-start series) and the page a short real run gets.

Then the report and the index in a real browser (headless Chromium from file://), as a person
opens them; skipped, with the reason printed, where Chromium, ChromeDriver or Selenium is missing.

The run: an untrained Lyapunov DS with y_dot = -y (stable for any g) from two starts, one
close to the goal (converges) and one far with a push (stopped by the time limit: a failure
the page must flag), with its review video.
"""

import json
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from report_fixtures import SPEED_SCALE, full_page_screenshot, tiny_model_file
from sim_fixtures import write_default_calibration

from robot_app.benchmarks.harness import chromium, missing_browser
from robot_app.cli import main
from robot_app.errors import UserError
from robot_app.ds import load_model
from robot_app.modes.execute import ExecuteRequest, run_execute
from robot_app.report import data
from robot_app.report.build import placement_of
from robot_app.sim.executor import FIELD, PUSH, Push

pytestmark = pytest.mark.xdist_group("report")  # one worker builds the module's runs (`pytest --dist loadgroup`)

NEAR, FAR = (0.05, 0.0), (-0.12, 0.08)  # board m; the model's goal is (0.02, -0.01)
TIME_LIMIT_S = 2.5  # NEAR converges in ~1.7 s, FAR (0.17 m away, pushed) cannot


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """A short real run with video, report and index: (folder, summary)."""
    tmp = tmp_path_factory.mktemp("report")
    cal = write_default_calibration(tmp / "board.json")
    model = tiny_model_file(tmp / "tiny.pt")
    req = ExecuteRequest(model_path=model, starts=(NEAR, FAR), calibration_path=cal, runs_root=tmp / "runs",
                         name="short", allow_uncertified=True, progress=False, time_limit_s=TIME_LIMIT_S, speed_scale=SPEED_SCALE,
                         pushes=(Push(0.5, 0.0, -0.04, 1),), workers=2)
    summary = run_execute(req, print_fn=lambda *_: None)
    return tmp / "runs" / "short", summary


class _Page(HTMLParser):
    """Tags and attributes of a page (img sources, data-seek values, table cells with their classes)."""

    def __init__(self):
        super().__init__()
        self.imgs, self.seeks, self.cells, self.links, self.videos, self.scripts = [], [], [], [], [], []
        self._cell = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a["src"])
        if "data-seek" in a:
            self.seeks.append(float(a["data-seek"]))
        if tag in ("a", "link") and "href" in a:
            self.links.append(a["href"])
        if tag in ("video", "script") and "src" in a:
            (self.videos if tag == "video" else self.scripts).append(a["src"])
        if tag == "td":
            self._cell = [a.get("class") or "", ""]

    def handle_data(self, text):
        if self._cell is not None:
            self._cell[1] += text

    def handle_endtag(self, tag):
        if tag == "td" and self._cell is not None:
            self.cells.append(tuple(self._cell))
            self._cell = None


def _parse(path) -> _Page:
    p = _Page()
    p.feed(Path(path).read_text())
    return p


# ----- pure parts -----------------------------------------------------------------------------
def test_v_rises_finds_a_bump_outside_pushes_only():
    t = np.linspace(0.0, 4.0, 401)
    V = np.exp(-t)
    bump = (t > 1.0) & (t < 1.5)
    V[bump] *= 1 + 0.2 * np.sin(np.pi * (t[bump] - 1.0) / 0.5)  # rises, then falls back
    far = np.full_like(t, 0.1)
    rises = data.v_rises(t, V, np.zeros_like(t, dtype=bool), far)
    assert len(rises) == 1
    r = rises[0]
    # dV/dt = V (0.4 pi cos(2 pi (t - 1)) / (1 + 0.2 sin(..)) - 1) > 0 from t = 1 to ~1.09 s
    assert 1.0 <= r["t_from_s"] <= 1.02 and 1.07 < r["t_to_s"] < 1.11
    k0, k1 = np.searchsorted(t, [r["t_from_s"], r["t_to_s"]])
    assert r["rise_rel"] == pytest.approx(V[k1] / V[k0] - 1)
    # the same bump during a push, or inside the goal tolerance, is not a finding
    assert data.v_rises(t, V, bump | np.roll(bump, 1), far) == []
    assert data.v_rises(t, V, np.zeros_like(bump), np.where(bump | np.roll(bump, 1), 1e-4, 0.1)) == []
    # a monotone decrease, and a rise below the relative tolerance, give nothing
    assert data.v_rises(t, np.exp(-t), np.zeros_like(bump), far) == []
    wiggle = np.exp(-t) * (1 + 1e-5 * np.sin(40 * t))
    assert data.v_rises(t, wiggle, np.zeros_like(bump), far) == []


def test_start_labels_are_placed_without_overlaps():
    """Ten starts within a few label sizes of each other (the demo starts of a skill): no two labels overlap."""
    from robot_app.report.figures import LABEL_BOX_PT, LABEL_OFFSET_PT, LABEL_RINGS, place_labels

    pts = np.random.default_rng(0).uniform(0, 40, size=(10, 2))  # points, 10 labels in a 40 x 40 pt patch
    texts = [str(i + 1) for i in range(10)]
    offsets = place_labels(pts, texts)
    boxes = [(x + dx, y + dy, x + dx + LABEL_BOX_PT[0] * len(t), y + dy + LABEL_BOX_PT[1])
             for (x, y), (dx, dy), t in zip(pts, offsets, texts)]
    for i in range(10):
        assert np.hypot(*offsets[i]) <= LABEL_OFFSET_PT * max(LABEL_RINGS) + 2 * LABEL_BOX_PT[0]  # near its point
        for j in range(i):
            a, b = boxes[i], boxes[j]
            assert not (a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]), (i, j)


def test_series_against_a_synthetic_log():
    dt = 1e-3
    t = np.arange(0, 1.0, dt)
    k = len(t)
    phase = np.full(k, FIELD)
    phase[:100] = 0  # approach
    phase[500:600] = PUSH
    p = np.column_stack([0.1 * np.cos(t), 0.1 * np.sin(t)])  # speed 0.1 m/s on a circle about the goal
    log = {"t_s": t, "start": np.zeros(k, dtype=np.int32), "phase": phase, "p_board_m": p, "w_board_m": 1e-4 * t,
           "dq_rad_s": np.tile([0.5, -1.0, 0, 0, 0, 0, 0], (k, 1)), "goal_board_m": np.zeros(2)}
    s = data.series(log, 0, np.full(7, 2.0))
    assert_allclose(s["t_s"], t[100:] - t[100])
    assert_allclose(s["distance_m"], 0.1)
    assert_allclose(s["speed_m_s"], 0.1, rtol=1e-4)
    assert_allclose(s["joint_ratio"], 0.5)
    assert s["push"].sum() == 100
    (a, b), = data.push_segments(log, 0)
    assert_allclose(a, p[500]) and assert_allclose(b, p[599])


# ----- the report of a real run ---------------------------------------------------------------
def test_report_page_of_a_short_run(short_run):
    folder, summary = short_run
    page = _parse(folder / "report.html")
    assert [s["converged"] for s in summary["starts"]] == [True, False]
    # every figure the page shows is a PNG in the run folder
    import matplotlib.image as mpimg

    assert {"report/overview.png", "report/time.png", "report/energy.png", "report/timing.png"} <= set(page.imgs)
    for src in page.imgs:
        assert mpimg.imread(folder / src).shape[0] > 100
    # offline: no absolute URLs, nothing outside the run folder but the index
    for ref in page.imgs + page.links + page.videos + page.scripts:
        assert not re.match(r"^[a-z]+://|^//", ref), ref
        assert ref in ("../index.html", "data:,") or (folder / ref).is_file(), ref
    assert page.videos == ["video.mp4"]
    # one chapter per start, in the middle of the first frame that shows it
    with np.load(folder / "log.npz") as z:
        t, start = z["t_s"], z["start"]
    fps = summary["video"]["fps"]
    first = [int(np.ceil((t[np.argmax(start == i)] - t[0]) * fps - 1e-9)) for i in range(2)]
    assert page.seeks == pytest.approx([(f + 0.5) / fps for f in first], abs=1e-3)
    assert first[0] == 0 and page.seeks[1] > 0.5
    # links to the run's files, the model and its training log; the training curve
    assert {"summary.json", "log.npz"} <= set(page.links)
    model = Path(summary["model"]["path"])
    assert any((folder / ref).resolve() == model.resolve() for ref in page.links)
    assert "report/training.png" in page.imgs or "No training curve" in (folder / "report.html").read_text()
    # the table: one row per start; the failed start's convergence cells are highlighted
    rows = [page.cells[i:i + 11] for i in range(0, len(page.cells), 11)]
    assert len(rows) == 2
    assert rows[0][3] == ("", "yes") and rows[1][3] == ("bad", "no")
    assert rows[1][5][0] == "bad" and float(rows[1][5][1]) == pytest.approx(summary["starts"][1]["final_error_mm"],
                                                                            abs=1e-3)


def test_v_along_the_executed_paths_is_the_models_energy(short_run):
    folder, summary = short_run
    run = data.load_run(folder)
    model = load_model(summary["model"]["path"])
    placement = placement_of(summary, model)
    energies = data.energy_along(run, model, placement, np.ones(7))
    for i, e in enumerate(energies):
        k = data.start_ticks(run.log, i)
        assert_allclose(e["V"], model.energy(placement.to_model(run.log["p_board_m"][k])))
        # y_dot = -y: V halves... decays like exp(-2 * speed_scale * t) once the ramp-in is over
        s = e["t_s"]
        sel = (s > 0.3) & (s < 0.45)
        rate = -np.polyfit(s[sel], np.log(e["V"][sel]), 1)[0]
        assert rate == pytest.approx(2 * SPEED_SCALE, rel=0.1)
    html = (folder / "report.html").read_text()
    found = sum(len(e["rises"]) for e in energies)
    if found:
        assert "V rose" in html and html.count("V rose by") == found
    else:
        assert "V decreased</span> along every executed path outside pushes" in html


def test_index_lists_runs_newest_first_and_report_rebuilds(short_run, capsys):
    folder, summary = short_run
    root = folder.parent
    (folder / "report.html").unlink()
    assert main(["report", str(folder)]) == 0
    assert (folder / "report.html").is_file()
    # a second run folder with an older summary: listed after the first
    import json
    import shutil

    older = root / "older"
    shutil.copytree(folder, older)
    s = json.loads((older / "summary.json").read_text())
    s["run"]["date_utc"] = "2000-01-01 00:00:00"
    (older / "summary.json").write_text(json.dumps(s))
    assert main(["report", "--index", str(root)]) == 0
    page = _parse(root / "index.html")
    assert [x for x in page.links if x.endswith("report.html")][::2] == ["short/report.html", "older/report.html"]
    assert page.imgs == ["short/report/thumb.png", "older/report/thumb.png"]
    assert ("bad", "1 / 2") in page.cells
    shutil.rmtree(older)
    assert main(["report", "--index", str(root)]) == 0
    assert "wrote" in capsys.readouterr().out


def test_report_of_a_folder_that_is_not_a_run(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "summary.json" in err and "\n" not in err


def _summary_folders(root, summaries) -> None:
    import json

    for name, summary in summaries.items():
        (root / name).mkdir()
        (root / name / "summary.json").write_text(json.dumps(summary))


def test_index_skips_summaries_of_another_shape(tmp_path, capsys):
    _summary_folders(tmp_path, {"list": {"starts": [1]}, "grid": {"starts": [], "grid": {}}, "none": {"starts": None},
                                "ok": {"starts": [{"converged": True}], "run": {"date_utc": 20260101}}})
    assert main(["report", "--index", str(tmp_path)]) == 0, capsys.readouterr().err
    page = _parse(tmp_path / "index.html")
    assert [c for c in page.cells if c[1].endswith(" / 1")] == [("", "1 / 1")]  # the one readable run only


def test_index_leaves_out_the_staging_folder_of_a_force_run(tmp_path):
    ok = {"starts": [{"converged": True}]}
    _summary_folders(tmp_path, {"ok": ok, ".ok.new-1234": ok, ".ok.old-99": ok})  # execute --force mid-run
    assert main(["report", "--index", str(tmp_path)]) == 0
    text = (tmp_path / "index.html").read_text()
    assert "1 run" in text and ".ok.new" not in text and ".ok.old" not in text


def test_index_links_a_thumbnail_only_to_an_existing_report(tmp_path):
    _summary_folders(tmp_path, {"ok": {"starts": [{"converged": True}]}})
    (tmp_path / "ok" / "report").mkdir()
    (tmp_path / "ok" / "report" / "thumb.png").write_bytes(b"\x89PNG")  # figures written, report.html not
    assert main(["report", "--index", str(tmp_path)]) == 0
    page = _parse(tmp_path / "index.html")
    assert page.imgs == ["ok/report/thumb.png"]
    assert [x for x in page.links if x.endswith("report.html")] == []


def _complete_summary() -> dict:
    """A summary holding every field the report reads, one start."""
    start = {"index": 0, "label": "demo 1", "start_board_m": [0.1, 0.2], "converged": True, "time_to_converge_s": 1.5,
             "final_error_mm": 0.4, "max_deviation_from_rollout_mm": 0.2, "max_off_plane_mm": 0.01,
             "peak_joint_speed_ratio": None, "min_joint_margin_rad": 0.3}
    return {"schema": "robot_app.run", "model": {"path": "m.pt"}, "calibration": {"path": "board.json"},
            "placement": {"scale_m_per_unit": 0.001, "goal_board_m": [0.3, 0.2]}, "config": {"goal_tol_mm": 1.0},
            "all_converged": True, "max_final_error_mm": 0.4, "max_deviation_from_rollout_mm": 0.2,
            "max_off_plane_mm": 0.01, "simulated_s": 3.0, "control_loop_wall_s": 1.0, "starts": [start]}


def test_summary_check_accepts_a_complete_summary_and_names_what_is_missing():
    assert data.summary_problem(_complete_summary()) is None
    s = _complete_summary()
    del s["calibration"]["path"]
    assert data.summary_problem(s) == "has no field 'calibration.path'"
    s = _complete_summary()
    s["placement"]["goal_board_m"] = [0.3]
    assert data.summary_problem(s) == "field 'placement.goal_board_m' is not a [u, v]"
    s = _complete_summary()
    s["starts"][0]["converged"] = "yes"
    with pytest.raises(UserError, match=r"s\.json: field 'starts\[0\]\.converged' is not a bool"):
        data.check_summary("s.json", s)


@pytest.mark.parametrize("edit", [lambda s: s.pop("model"), lambda s: s["starts"][0].pop("label"),
                                  lambda s: s.update(starts=[7]), lambda s: s.update(config=None)])
def test_report_of_a_summary_missing_fields_is_one_line(tmp_path, capsys, edit):
    s = _complete_summary()
    edit(s)
    (tmp_path / "summary.json").write_text(json.dumps(s))
    np.savez(tmp_path / "log.npz", t_s=np.zeros(1))
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {tmp_path / 'summary.json'}: ") and "\n" not in err, err
    assert "can read" in err, err


def test_report_refuses_a_run_folder_an_execute_is_writing(tmp_path, capsys):
    from robot_app.io.lock import folder_lock

    run = tmp_path / "R"
    run.mkdir()
    (run / "summary.json").write_text(json.dumps(_complete_summary()))
    with folder_lock(run):  # as an execute (or its --force replacement) holds it
        assert main(["report", str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: {run}: an execute is writing it now; wait for it to finish or choose another name", err
    assert not (run / "report.html").exists()


@pytest.mark.parametrize("log_bytes", [b"", b"PK\x03\x04 truncated", b"not a zip at all"])
def test_report_of_a_run_with_a_damaged_log_is_one_line(tmp_path, capsys, log_bytes):
    (tmp_path / "summary.json").write_text(json.dumps(_complete_summary()))
    (tmp_path / "log.npz").write_bytes(log_bytes)
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {tmp_path / 'log.npz'}: not a readable") and "\n" not in err, err


def _swatch_rgb(frame) -> np.ndarray:
    """The caption strip's start colour swatch of a decoded 1280 x 720 frame (its centre pixel)."""
    from robot_app.sim.review import video_layout

    cap_h = video_layout(1280, 720, (0.5, 0.4)).caption[3]
    return frame[cap_h // 2, 8 + (cap_h - 12) // 2].astype(int)


def test_each_chapter_seek_lands_on_the_first_frame_of_its_start(short_run):
    """Seek the file to each chapter's time as a player does (the frame whose display interval holds it), read
    the frame's index from its timestamp, compare with the log, and see the start's colour in its caption."""
    import av

    from robot_app.report.figures import start_colours

    folder, summary = short_run
    page = _parse(folder / "report.html")
    with np.load(folder / "log.npz") as z:
        t, start = z["t_s"], z["start"]
    fps = summary["video"]["fps"]
    with av.open(str(folder / "video.mp4")) as c:
        stream = c.streams.video[0]
        decoded = [(float(f.pts * stream.time_base), f.to_ndarray(format="rgb24")) for f in c.decode(stream)]
    times = np.array([ts for ts, _ in decoded])
    colours = [np.array(col[:3]) * 255 for col in start_colours(len(summary["starts"]))]
    for i, seek in enumerate(page.seeks):
        f = int(np.flatnonzero(times <= seek + 1e-9)[-1])  # the frame shown at `seek`
        assert f == int(round(times[f] * fps))  # its index, from its timestamp
        shown_tick = np.flatnonzero(t <= t[0] + f / fps + 1e-9)[-1]
        assert start[shown_tick] == i  # the log: frame f shows start i ...
        if f > 0:  # ... and the frame before still shows the start before
            assert start[np.flatnonzero(t <= t[0] + (f - 1) / fps + 1e-9)[-1]] == i - 1
            assert np.abs(_swatch_rgb(decoded[f - 1][1]) - colours[i - 1]).max() <= 30
        assert np.abs(_swatch_rgb(decoded[f][1]) - colours[i]).max() <= 30


# ----- in a real browser ----------------------------------------------------------------------
MISSING = missing_browser()
if MISSING:
    print(f"skipping the browser tests: {MISSING}")
needs_chromium = pytest.mark.skipif(bool(MISSING), reason=MISSING or "chromium available")

LOAD_TIMEOUT_S = 60  # the machine is shared: allow a slow first load
SEEK_TOL_S = 1e-3  # currentTime after a seek is the requested time


@pytest.fixture(scope="module")
def browser():
    driver = chromium()
    driver.set_page_load_timeout(LOAD_TIMEOUT_S)
    yield driver
    driver.quit()


def _console_errors(driver) -> list:
    return [e for e in driver.get_log("browser") if e.get("level") == "SEVERE"]


def _images(driver) -> list:
    """(src, naturalWidth) of every <img>, once each has finished loading."""
    from selenium.webdriver.support.ui import WebDriverWait

    WebDriverWait(driver, LOAD_TIMEOUT_S).until(
        lambda d: d.execute_script("return Array.from(document.images).every(i => i.complete)"))
    return driver.execute_script("return Array.from(document.images).map(i => [i.getAttribute('src'), i.naturalWidth])")


def _file_duration_s(path) -> float:
    """The video's duration from its decoded frames (PyAV): frames / frame rate."""
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        frames = sum(1 for _ in c.decode(s))
        return frames / float(s.average_rate)


@needs_chromium
def test_report_in_chromium(short_run, browser, tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    folder, summary = short_run
    browser.get((folder / "report.html").resolve().as_uri())
    imgs = _images(browser)
    assert len(imgs) >= 4 and all(w > 0 for _, w in imgs), imgs
    WebDriverWait(browser, LOAD_TIMEOUT_S).until(
        lambda d: d.execute_script("return document.getElementById('review').readyState") >= 2)
    duration = browser.execute_script("return document.getElementById('review').duration")
    fps = summary["video"]["fps"]
    assert duration == pytest.approx(_file_duration_s(folder / "video.mp4"), abs=1.0 / fps)
    chapters = browser.find_elements(By.CSS_SELECTOR, "[data-seek]")
    assert len(chapters) == len(summary["starts"])
    import cv2

    from robot_app.report.figures import start_colours

    colours = [np.array(col[:3]) * 255 for col in start_colours(len(chapters))]
    for el in reversed(chapters):  # the last start first: a real jump
        target = float(el.get_attribute("data-seek"))
        el.click()
        WebDriverWait(browser, LOAD_TIMEOUT_S).until(
            lambda d: not d.execute_script("return document.getElementById('review').seeking"))
        now = browser.execute_script("return document.getElementById('review').currentTime")
        assert now == pytest.approx(target, abs=SEEK_TOL_S)
        i = chapters.index(el)  # what the page shows there: the start's own colour in the caption strip
        shot = cv2.imdecode(np.frombuffer(browser.find_element(By.ID, "review").screenshot_as_png, np.uint8), 1)
        frame = cv2.resize(shot[..., ::-1], (1280, 720), interpolation=cv2.INTER_AREA)
        assert np.abs(_swatch_rgb(frame) - colours[i]).max() <= 40, i
    assert _console_errors(browser) == []
    shot = tmp_path / "report.png"
    full_page_screenshot(browser, shot)
    assert shot.stat().st_size > 10_000


@needs_chromium
def test_index_in_chromium(short_run, browser, tmp_path):
    from selenium.webdriver.common.by import By

    folder, _ = short_run
    browser.get((folder.parent / "index.html").resolve().as_uri())
    imgs = _images(browser)
    assert imgs and all(w > 0 for _, w in imgs), imgs
    link = browser.find_element(By.CSS_SELECTOR, f'a[href="{folder.name}/report.html"]')
    assert browser.find_element(By.CSS_SELECTOR, f'a[href="{folder.name}/video.mp4"]')
    rows = browser.find_elements(By.CSS_SELECTOR, "#runs tr")[1:]
    box = browser.find_element(By.ID, "filter")
    box.send_keys("no-such-run-xyz")  # the filter box hides rows that do not match ...
    assert not any(r.is_displayed() for r in rows)
    box.clear()
    box.send_keys(folder.name)  # ... and shows those that do
    assert any(r.is_displayed() for r in rows)
    box.clear()
    box.send_keys(" ")
    assert _console_errors(browser) == []
    shot = tmp_path / "index.png"
    full_page_screenshot(browser, shot)
    assert shot.stat().st_size > 5_000
    link.click()  # the link opens the run's report
    assert browser.current_url.endswith(f"{folder.name}/report.html")
    assert _console_errors(browser) == []


@pytest.fixture(scope="module")
def grid_video_run(tmp_path_factory):
    """A 2 x 2 grid run with one video per start: (folder, summary)."""
    tmp = tmp_path_factory.mktemp("gridvideo")
    cal = write_default_calibration(tmp / "board.json")
    model = tiny_model_file(tmp / "tiny.pt")
    req = ExecuteRequest(model_path=model, grid=2, calibration_path=cal, runs_root=tmp / "runs", name="grid",
                         allow_uncertified=True, progress=False, time_limit_s=TIME_LIMIT_S, speed_scale=SPEED_SCALE,
                         video=True, video_per_start=True, workers=2,
                         video_size=(640, 360), video_fps=15)  # what is checked (files, chapters, durations) needs no more
    return tmp / "runs" / "grid", run_execute(req, print_fn=lambda *_: None)


@needs_chromium
def test_grid_run_with_a_video_per_start_plays_each_start_from_its_chapter(grid_video_run, browser):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    folder, summary = grid_video_run
    n = len(summary["starts"])
    files = [folder / data.per_start_video_name(i) for i in range(n)]
    assert n >= 2 and [Path(f).name for f in summary["video"]["files"]] == [f.name for f in files]
    browser.get((folder / "report.html").resolve().as_uri())
    chapters = browser.find_elements(By.CSS_SELECTOR, "[data-seek]")
    assert [el.get_attribute("data-src") for el in chapters] == [f.name for f in files]
    fps = summary["video"]["fps"]
    for el, path in reversed(list(zip(chapters, files))):  # the last start first: a real switch
        el.click()
        WebDriverWait(browser, LOAD_TIMEOUT_S).until(lambda d: d.execute_script(
            "var v = document.getElementById('review'); return v.readyState >= 2 && !v.seeking"))
        src, duration, now = browser.execute_script(
            "var v = document.getElementById('review'); return [v.getAttribute('src'), v.duration, v.currentTime]")
        assert src == path.name
        assert duration == pytest.approx(_file_duration_s(path), abs=1.0 / fps)
        assert now == pytest.approx(0.0, abs=SEEK_TOL_S)
    assert _console_errors(browser) == []
