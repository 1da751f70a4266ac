"""Studio benchmark: the whole teach-learn-execute loop driven in headless Chromium as a person drives it.

``python -m robot_app benchmark studio [--out results/studio] [--runs 2] [--screenshots docs/img]``

In a real ``studio`` process (fresh folders, a touch calibration): three pen takes of a curved
stroke, Learn, then `--runs` executions from clicks near the takes' starts and one execution
pushed 5 cm off its path by a drag. Reported:

- click to field: from the Learn click to the field's image drawn on the page (the page's own
  clock), and the training time inside it;
- the live loop while learning (`loop_while`, from its own tick stamps): real-time factor,
  the longest gap between ticks, its longest tick CPU time and its CPU share (its own
  demand), and the share of the time other programs kept it waiting for a CPU (schedstat);
- each execution's real-time factor (simulated / wall time of its paced loop) and overruns;
- push recovery: how far the drag pulled the pen off the field's own path, and the time from
  the release until the field had brought it to the goal;
- the machine's load average (2 cores shared with other work).

Targets (the studio's): click to field <= 15 s, real-time factor >= 0.95, no tick over 50 ms.
"""

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

OUT_DIR = Path("results/studio")
BOARD_SIZE_M = (0.5, 0.4)  # the default board (the benchmark calibrates it)
TAKE_OFFSETS_M = (0.0, 0.012, -0.012)  # the three takes' starts differ in v by this
PUSH_M = 0.05  # the drag pulls the pen this far (+v) from where it is, m
TARGETS = {"click_to_field_s": 15.0, "realtime_factor": 0.95, "tick_max_ms": 50.0}
SCREENSHOT_SCALE_PERCENT = 60  # docs screenshots are scaled down to this and quantised (small PNGs)


def add_parser(suites):
    p = suites.add_parser("studio", help="the studio driven in Chromium: click-to-field time, real time, pushes")
    p.add_argument("--out", default=str(OUT_DIR), help="results folder (default: results/studio)")
    p.add_argument("--runs", type=int, default=2, help="executions from clicks besides the pushed one (default: 2)")
    p.add_argument("--screenshots", help="also write studio_learned.png and studio_execute.png (small) here")
    p.set_defaults(run=main)


# ----- driving the page (shared with tests/test_studio.py) --------------------------------------
def stroke_m(offset_v: float, n: int = 30) -> np.ndarray:
    """A curved stroke (n, 2) board m from about (-0.12, 0.08 + offset_v) to about (0.07, -0.06)."""
    s = np.linspace(0.0, 1.0, n)
    u = -0.12 + 0.19 * s
    v = 0.08 + offset_v * (1 - s) - 0.14 * s + 0.05 * np.sin(np.pi * s)
    return np.column_stack([u, v])


class StudioProcess:
    """``python -m robot_app studio`` in `work` as a user runs it; `url` is the first printed link."""

    def __init__(self, work, calibration, skill: str = "s", extra=()):
        from robot_app.benchmarks.harness import REPO

        work = Path(work)
        self.trace = work / "trace.json"
        self.launch = time.monotonic()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "robot_app", "studio", "--skill", skill, "--calibration", str(calibration),
             "--demos-dir", str(work / "demos"), "--models-dir", str(work / "models"), "--runs-dir",
             str(work / "runs"), "--trace", str(self.trace), *extra],
            cwd=work, env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        self.lines = []
        self._reader = threading.Thread(target=lambda: self.lines.extend(iter(self.proc.stderr.readline, "")),
                                        daemon=True)
        self._reader.start()
        self.url = self.proc.stdout.readline().strip().partition("open ")[2]
        self.ready_s = time.monotonic() - self.launch

    @property
    def stderr(self) -> str:
        return "".join(self.lines)

    def finish(self, timeout_s: float = 120.0):
        """Ctrl-C, as a person ends it; ``(exit code, all stderr)``."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        self.proc.wait(timeout=timeout_s)
        self._reader.join(timeout=5)
        return self.proc.returncode, self.stderr

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def board_rect(driver):
    """The canvas's box in the viewport (CSS px: left, top, width, height, viewport height), in view."""
    board = driver.find_element("id", "board")
    return driver.execute_script("arguments[0].scrollIntoView({block: 'center'});"
                                 "const r = arguments[0].getBoundingClientRect();"
                                 "return [r.left, r.top, r.width, r.height, window.innerHeight];", board)


def to_viewport(points_m, rect, board_size_m=BOARD_SIZE_M) -> tuple:
    """Board points (K, 2) m -> viewport pixels (K, 2) int, and the board points those pixels stand for.

    The page maps its drawing area onto the whole board, aspect kept and centred; this is the
    same map worked out from the canvas's box, independently of the page's code.
    """
    left, top, width, height, inner_h = rect
    px_per_m = min(width / board_size_m[0], height / board_size_m[1])
    centre = np.array([left + width / 2, top + height / 2])
    px = np.round(centre + np.column_stack([points_m[:, 0], -points_m[:, 1]]) * px_per_m).astype(int)
    if px[:, 1].max() >= inner_h or px[:, 1].min() < 0:
        raise RuntimeError("the stroke is outside the viewport")
    return px, (px - centre) / px_per_m * np.array([1, -1])


def draw(driver, points_m, kind: str = "pen", settle_s: float = 1.2) -> np.ndarray:
    """Pointer down at the first point, wait `settle_s` (the pen is placed), draw through the rest, up.

    `kind` is ``"pen"`` or ``"touch"``. Returns the board points (K, 2) m the drawn pixels stand for.
    """
    from selenium.webdriver.common.actions import interaction
    from selenium.webdriver.common.actions.action_builder import ActionBuilder
    from selenium.webdriver.common.actions.pointer_input import PointerInput

    px, sent = to_viewport(np.asarray(points_m, dtype=float), board_rect(driver))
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


def click(driver, point_m, kind: str = "pen") -> np.ndarray:
    """A click (pen) or tap (touch) at a board point; the board point clicked."""
    return draw(driver, np.asarray([point_m, point_m]), kind=kind, settle_s=0.05)[0]


def text(driver, element_id: str) -> str:
    return driver.find_element("id", element_id).text


def wait_for(driver, condition, timeout_s: float) -> None:
    from selenium.webdriver.support.ui import WebDriverWait

    from selenium.common.exceptions import TimeoutException

    try:
        WebDriverWait(driver, timeout_s, poll_frequency=0.05).until(lambda d: condition())
    except TimeoutException:
        raise RuntimeError(f"the page did not get there in {timeout_s:g} s; #status says "
                           f"{text(driver, 'status')!r}, #phase {text(driver, 'phase')!r}") from None


def executions_started(driver) -> int:
    """How many executions the page has seen start (call before the click that starts the next)."""
    return driver.execute_script("return window.studioStats.started.length")


def wait_execution(driver, started_before: int, timeout_s: float = 90.0) -> str:
    """Wait for the end of the execution a click started; its end status (``converged ...``, ...).

    `started_before` is `executions_started` before the click. The execution is followed by its
    run id, so a status about another run (a save finishing) is not taken for its end.
    """
    started = "return window.studioStats.started"
    wait_for(driver, lambda: len(driver.execute_script(started)) > started_before
             or text(driver, "status").startswith("cannot"), 30)
    if len(driver.execute_script(started)) <= started_before:
        raise RuntimeError(text(driver, "status"))
    run_id = driver.execute_script(started)[started_before]
    ended = f"return window.studioStats.ended[{int(run_id)}]"
    wait_for(driver, lambda: driver.execute_script(ended) is not None, timeout_s)
    return driver.execute_script(ended)


def wait_run_folder(runs_root, n: int, timeout_s: float = 120.0) -> Path:
    """The n-th saved run folder (1-based), once its report is written."""
    deadline = time.monotonic() + timeout_s
    while True:
        done = sorted(f.parent for f in Path(runs_root).glob("studio_*/report.html"))
        if len(done) >= n:
            return done[n - 1]
        if time.monotonic() > deadline:
            raise RuntimeError(f"run {n} was not saved within {timeout_s:g} s")
        time.sleep(0.2)


def read_log(folder) -> dict:
    with np.load(Path(folder) / "log.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def loop_while(trace: dict, t0_epoch_s: float, t1_epoch_s: float) -> dict:
    """The live loops' ticks between two epoch times, from the loops' own stamps.

    ``realtime_factor``: simulated / wall time; ``tick_gap_max_ms``: the longest interval between
    two ticks; ``tick_cpu_max_ms``: the loop thread's longest tick CPU time (its own demand,
    which other programs do not inflate); ``cpu_share``: its CPU time over the window's wall
    time (below 1: it needs less than one core to keep real time); ``cpu_wait_fraction``: the
    share of the window it spent runnable but waiting for a CPU (Linux schedstat), i.e. how
    much other programs kept it off the CPU.
    """
    sim_s, delay_s, cpu_s, gaps, cpu = 0.0, 0.0, 0.0, [], []
    for lp in trace["loops"]:
        e, c, d = (np.asarray(lp[k], dtype=float) for k in ("epoch_s", "cpu_s", "delay_s"))
        inside = (e >= t0_epoch_s) & (e <= t1_epoch_s)
        sim_s += inside.sum() * lp["tick_s"]
        delay_s += float(np.nansum(d[inside]))
        cpu_s += float(c[inside].sum())
        if inside.sum() > 1:
            gaps.append(np.diff(e[inside]).max())
            cpu.append(c[inside].max())
    wall_s = t1_epoch_s - t0_epoch_s
    return {"wall_s": wall_s, "simulated_s": sim_s, "realtime_factor": sim_s / wall_s,
            "cpu_share": cpu_s / wall_s, "cpu_wait_fraction": delay_s / wall_s,
            "tick_gap_max_ms": 1e3 * max(gaps, default=np.nan), "tick_cpu_max_ms": 1e3 * max(cpu, default=np.nan)}


def push_recovery(folder) -> dict:
    """How far a run's pushes took the pen off the field's own path, and the release-to-goal time."""
    from robot_app.geometry import point_to_polyline_distance
    from robot_app.sim.executor import PUSH

    log = read_log(folder)
    summary = json.loads((Path(folder) / "summary.json").read_text())
    pushed = np.flatnonzero(log["phase"] == PUSH)
    if not len(pushed):
        return {"pushed": False}
    off = point_to_polyline_distance(log["p_board_m"][pushed], log["rollout_00_board_m"])
    st = summary["starts"][0]
    field_t0 = log["t_s"][np.flatnonzero(log["phase"] == 1)[0]]
    converged_at = field_t0 + st["time_to_converge_s"] if st["converged"] else None
    return {"pushed": True, "off_path_max_mm": float(off.max() * 1e3), "converged": bool(st["converged"]),
            "release_to_goal_s": None if converged_at is None else float(converged_at - log["t_s"][pushed[-1]]),
            "final_error_mm": st["final_error_mm"]}


# ----- the benchmark -----------------------------------------------------------------------------
def _session(work, calibration, runs: int, shots) -> dict:
    from robot_app.benchmarks.harness import chromium

    studio = StudioProcess(work, calibration)
    driver = chromium()
    row = {"ready_s": studio.ready_s, "load_start": os.getloadavg()}
    try:
        driver.get(studio.url)
        wait_for(driver, lambda: text(driver, "status") == "ready", 60)
        for k, dv in enumerate(TAKE_OFFSETS_M):
            draw(driver, stroke_m(dv))
            wait_for(driver, lambda: len(driver.find_elements("css selector", "#takes li")) == k + 1, 30)
        driver.find_element("id", "learn").click()
        wait_for(driver, lambda: driver.execute_script("return window.studioStats.fieldShownMs") is not None, 300)
        row["click_to_field_s"] = driver.execute_script(
            "return (window.studioStats.fieldShownMs - window.studioStats.learnClickMs) / 1e3")
        wait_for(driver, lambda: text(driver, "certificate").startswith(("passed", "failed:")), 300)  # drawn first
        row["certificate"] = text(driver, "certificate").splitlines()[0]
        if shots:
            screenshot(driver, shots["learned"])
        driver.find_element("id", "mode-execute").click()
        starts = [stroke_m(TAKE_OFFSETS_M[k % 3])[0] + np.array([0.03, -0.02 - 0.01 * k]) for k in range(runs)]
        statuses = []
        for k, s in enumerate(starts):
            before = executions_started(driver)
            click(driver, s)
            statuses.append(wait_execution(driver, before))
        before = executions_started(driver)
        click(driver, starts[0])  # a start known to be feasible
        wait_for(driver, lambda: text(driver, "phase") == "running" or text(driver, "status").startswith("cannot"), 30)
        if text(driver, "status").startswith("cannot"):
            raise RuntimeError(text(driver, "status"))
        time.sleep(0.4)
        pen = np.array(driver.execute_script("return pen"))
        draw(driver, np.asarray([pen + [0.0, PUSH_M], pen + [0.005, PUSH_M]]), settle_s=0.6)
        if shots:
            screenshot(driver, shots["execute"])
        statuses.append(wait_execution(driver, before))
        folders = [wait_run_folder(Path(work) / "runs", n) for n in range(1, runs + 2)]
    finally:
        driver.quit()
        code, err = studio.finish()
        studio.kill()
    if code != 0:
        raise RuntimeError(f"studio exited with {code}: {err[-2000:]}")
    trace = json.loads(studio.trace.read_text())
    learn = trace["learn"][0]
    row["train_s"] = learn.get("train_s")
    row["loop_while_learning"] = loop_while(trace, learn["start_epoch_s"], learn["end_epoch_s"])
    row["runs"] = []
    for f, status in zip(folders, statuses):
        summary = json.loads((f / "summary.json").read_text())
        row["runs"].append({"folder": f.name, "status": status, "converged": summary["all_converged"],
                            "final_error_mm": summary["max_final_error_mm"], **summary["live"]})
    row["push"] = push_recovery(folders[-1])
    row["load_end"] = os.getloadavg()
    return row


def format_table(row: dict) -> str:
    lw = row["loop_while_learning"]
    runs = row["runs"]
    rtf = [r["realtime_factor"] for r in runs]
    push = row["push"]
    lines = ["| click to field s | training s | certificate | loop RTF while learning | longest tick gap ms "
             "| longest tick CPU ms | loop CPU share % | loop waited for a CPU % "
             "| executions converged | execution RTF min / max | overruns | push off path mm | release to goal s "
             "| load avg start / end |",
             "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
             f"| {row['click_to_field_s']:.1f} | {row['train_s'] or float('nan'):.1f} | {row['certificate']} "
             f"| {lw['realtime_factor']:.3f} | {lw['tick_gap_max_ms']:.0f} | {lw['tick_cpu_max_ms']:.1f} "
             f"| {100 * lw['cpu_share']:.1f} | {100 * lw['cpu_wait_fraction']:.1f} "
             f"| {sum(r['converged'] for r in runs)} of {len(runs)} | {min(rtf):.3f} / {max(rtf):.3f} "
             f"| {sum(r['overruns'] for r in runs)} | {push.get('off_path_max_mm', float('nan')):.0f} "
             f"| {push.get('release_to_goal_s') or float('nan'):.1f} "
             f"| {row['load_start'][0]:.2f} / {row['load_end'][0]:.2f} |"]
    met = {"click to field": row["click_to_field_s"] <= TARGETS["click_to_field_s"],
           "real time": min([lw["realtime_factor"], *rtf]) >= TARGETS["realtime_factor"],
           "ticks": lw["tick_gap_max_ms"] <= TARGETS["tick_max_ms"],
           "tick CPU": lw["tick_cpu_max_ms"] <= TARGETS["tick_max_ms"]}
    lines.append("")
    lines.append("targets: " + ", ".join(f"{k} {'met' if v else 'MISSED'}" for k, v in met.items())
                 + f" (2 cores shared with other work; {os.cpu_count()} CPUs)")
    return "\n".join(lines)


def screenshot(driver, path) -> None:
    """The page from its top (header and status line in view) as PNG."""
    driver.execute_script("window.scrollTo(0, 0)")
    driver.save_screenshot(str(path))


def shrink_png(src, dst) -> None:
    """A screenshot scaled to `SCREENSHOT_SCALE_PERCENT` and quantised (ImageMagick), for the docs."""
    subprocess.run(["convert", str(src), "-resize", f"{SCREENSHOT_SCALE_PERCENT}%", "-colors", "128",
                    f"PNG8:{dst}"], check=True, timeout=60)


def main(args):
    from robot_app.benchmarks.harness import missing_browser
    from robot_app.errors import UserError
    from robot_app.io.atomic import write_bytes_atomic, write_json_atomic
    from robot_app.io.calibration import save_calibration
    from robot_app.robot.kinematics import PandaKinematics
    from robot_app.sim.calibrate import calibrate_board
    from robot_app.sim.scene import Scene, default_board

    if missing_browser():
        raise UserError(f"benchmark studio needs {missing_browser()}")
    if args.runs < 1:
        raise UserError(f"--runs {args.runs}: must be >= 1")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="robot_app_studio_") as tmp:
        work = Path(tmp)
        with Scene() as scene:
            save_calibration(work / "board.json", calibrate_board(scene, PandaKinematics(), default_board()))
        shots = {"learned": work / "learned.png", "execute": work / "execute.png"} if args.screenshots else None
        row = _session(work, work / "board.json", args.runs, shots)
        if shots:
            Path(args.screenshots).mkdir(parents=True, exist_ok=True)
            for name, src in shots.items():
                shrink_png(src, Path(args.screenshots) / f"studio_{name}.png")
    table = format_table(row)
    print(table)
    write_json_atomic(out / "results.json", {"row": row, "targets": TARGETS})
    write_bytes_atomic(out / "table.md", (f"Measured {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.\n\n"
                                          f"{table}\n").encode())
    print(f"wrote {out / 'results.json'}, {out / 'table.md'}")
