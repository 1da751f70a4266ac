"""What a kill -9 leaves, and how the next command recovers it; one ``record --force`` at a time;
checks that refuse before any work (another calibration, --trace in the skill, FIFOs, values out of
range, a hand-written index, a skill on another file system, Ctrl-C while importing).

Real processes where the case is a kill or a race; every wait is on evidence (a file, a count)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from procs import REPO, Watch, cli, temp_files
from sim_fixtures import write_default_calibration
from test_interrupt import _old_skill, _snapshot

from robot_app.cli import main
from robot_app.errors import UserError
from robot_app.io.demos import SCHEMA, SCHEMA_VERSION, DemoWriter, read_demo, read_meta

RATE_HZ = 100.0


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    return write_default_calibration(tmp_path_factory.mktemp("cal") / "board.json")


def dead_pid() -> int:
    """The pid of a process that has ended (for leftovers crafted by hand)."""
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def kill9(watch) -> int:
    watch.proc.send_signal(signal.SIGKILL)
    watch.finish(timeout_s=60)
    return watch.proc.pid


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    return err


def _hidden(folder) -> list:
    return sorted(p.name for p in Path(folder).iterdir() if p.name.startswith(".") and not p.name.endswith(".lock"))


# ----- record --force killed, and two at once ---------------------------------------------------
def test_kill9_of_record_force_is_undone_by_the_next_command(tmp_path, calibration, capsys):
    folder = tmp_path / "demos" / "GShape"
    old = _old_skill(folder)
    watch = Watch(cli(tmp_path, "record", "--source", "lasa:GShape", "--force", "--calibration", calibration,
                      "--demos-dir", tmp_path / "demos", "--quiet"))
    aside = tmp_path / "demos" / f".GShape.replaced-{watch.proc.pid}"
    watch.wait_for(lambda w: (folder / "demo_000.npz").exists() and aside.is_dir(), 300, "the first new episode")
    pid = kill9(watch)
    assert aside.is_dir() and _snapshot(folder) != old  # what the kill left: the old demos aside
    assert main(["show", str(folder), "-o", str(tmp_path / "s.png")]) == 0
    err = capsys.readouterr().err
    assert f"undid an interrupted record --force (pid {pid}): the old demos are back" in err
    assert _snapshot(folder) == old
    kept = tmp_path / "demos" / "GShape.interrupted"
    assert str(kept) in err and read_demo(kept / "demo_000.npz", RATE_HZ)["t_s"].size > 0
    assert _hidden(tmp_path / "demos") == [] and temp_files(folder) == []


def test_two_record_force_into_one_skill_one_is_refused(tmp_path, calibration):
    folder = tmp_path / "demos" / "Angle"
    _old_skill(folder)
    args = ["record", "--force", "--calibration", calibration, "--demos-dir", tmp_path / "demos", "--skill", "Angle",
            "--quiet"]
    first = Watch(cli(tmp_path, *args, "--source", "lasa:Angle"))
    first.wait_for(lambda w: (tmp_path / "demos" / f".Angle.replaced-{w.proc.pid}").is_dir(), 300,
                   "the first session's replacement")
    second = cli(tmp_path, *args, "--source", "lasa:GShape")
    _, err = second.communicate(timeout=300)
    assert second.returncode == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert f"another record --force (pid {first.proc.pid}) is replacing it now" in err
    assert first.finish(timeout_s=600) is not None and first.proc.returncode == 0, first.text[-2000:]
    sources = {e["source"] for e in read_meta(folder)["episodes"]}
    assert sources == {f"lasa:Angle:{i}" for i in range(len(read_meta(folder)["episodes"]))}  # one session only
    assert _hidden(tmp_path / "demos") == []


# ----- execute --force killed; a swap stopped half way; a half-written video ----------------------
@pytest.fixture(scope="module")
def run_cell(tmp_path_factory, calibration):
    from report_fixtures import tiny_model_file

    tmp = tmp_path_factory.mktemp("runs")
    model = tiny_model_file(tmp / "tiny.pt")
    common = ["execute", str(model), "--allow-uncertified", "--calibration", str(calibration), "--runs-dir",
              str(tmp / "runs"), "--no-video", "--quiet", "--time-limit", "0.3", "--start", "0.03,0.02"]
    assert main([*common, "--name", "R"]) == 0
    return tmp, common


def test_kill9_of_execute_force_is_cleaned_by_the_next_command(run_cell, capsys):
    tmp, common = run_cell
    runs, before = tmp / "runs", _snapshot(tmp / "runs" / "R")
    watch = Watch(cli(tmp, *common[:-1], "0.04,0.01", "--name", "R", "--force", "--time-limit", "30"))
    staging = runs / f".R.new-{watch.proc.pid}"
    watch.wait_for(lambda w: staging.is_dir(), 300, "the staging folder")
    pid = kill9(watch)
    assert staging.is_dir()
    capsys.readouterr()
    assert main(["report", str(runs / "R")]) == 0
    err = capsys.readouterr().err
    assert f"deleted the unfinished run of an interrupted execute --force (pid {pid}); the old run is kept" in err
    after = _snapshot(runs / "R")
    assert after[Path("summary.json")] == before[Path("summary.json")] and _hidden(runs) == []


def test_a_swap_stopped_half_way_is_finished_and_half_written_files_deleted(run_cell, capsys):
    tmp, _ = run_cell
    runs, pid = tmp / "runs", dead_pid()
    os.rename(runs / "R", runs / f".S.new-{pid}")  # a complete run, as a killed swap leaves it
    (runs / f".S.old-{pid}").mkdir()
    (runs / f".S.old-{pid}" / "summary.json").write_text("the old run")
    assert main(["report", str(runs / "S")]) == 0
    assert "finished an interrupted execute --force" in capsys.readouterr().err
    assert json.loads((runs / "S" / "summary.json").read_text())["starts"] and _hidden(runs) == []
    (runs / "S" / ".video.mp4.k2j3h4.mp4").write_bytes(b"half a video")
    assert main(["report", str(runs / "S")]) == 0
    assert "deleted .video.mp4.k2j3h4.mp4, half written by a killed execute" in capsys.readouterr().err
    assert temp_files(runs / "S") == []
    os.rename(runs / "S", runs / "R")


# ----- learn killed: its staged files ------------------------------------------------------------
def test_kill9_of_learn_leaves_staged_files_the_next_learn_deletes(tmp_path, capsys):
    from test_model_safety import TINY

    # --figure: drawing it (seconds) comes after the staged model and log are written, before they move into place
    watch = Watch(cli(tmp_path, "learn", "--lasa", "GShape", "-o", "m.pt", "--figure", *TINY))
    watch.wait_for(lambda w: any(p.name.endswith(".staged") for p in tmp_path.iterdir()), 300, "a staged file")
    pid = kill9(watch)
    assert any(name.endswith(f".{pid}.staged") for name in _hidden(tmp_path))
    assert main(["learn", "--lasa", "GShape", "-o", str(tmp_path / "m.pt"), *TINY]) == 0
    assert f"deleted an unfinished new copy left by an interrupted writer (pid {pid})" in capsys.readouterr().err
    assert _hidden(tmp_path) == [] and (tmp_path / "m.pt").is_file()


def test_the_write_temporary_of_a_staged_file_is_deleted_only_once_its_writer_is_gone(tmp_path):
    from robot_app.io.atomic import recover_staged

    ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead, alive = int(ended.stdout), os.getpid()
    for pid in (dead, alive):
        (tmp_path / f"..m.pt.ab12.{pid}.staged.cd34.tmp").write_bytes(b"half a model")
    lines = recover_staged(tmp_path / "m.pt")
    assert lines == [f"{tmp_path / 'm.pt'}: deleted a half-written new copy left by an interrupted writer (pid {dead})"]
    assert [p.name for p in tmp_path.iterdir()] == [f"..m.pt.ab12.{alive}.staged.cd34.tmp"]


# ----- refused before any work ------------------------------------------------------------------
def test_recording_into_a_skill_of_another_calibration_is_refused(tmp_path):
    meta = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "sample_rate_hz": RATE_HZ,
            "calibration": {"path": "calibration/a.json", "sha256": "a" * 64}}
    _old_skill(tmp_path / "s", 1)
    with DemoWriter(tmp_path / "s2", meta) as w:
        t = np.arange(10) / RATE_HZ
        w.write_episode({"t_s": t, "q_rad": np.zeros((10, 7)), "dq_rad_s": np.zeros((10, 7)),
                         "tip_world_m": np.zeros((10, 3)), "p_board_m": np.column_stack([t, t]),
                         "v_board_m_s": np.ones((10, 2))}, {"source": "a"})
    other = {**meta, "calibration": {"path": "calibration/b.json", "sha256": "b" * 64}}
    with pytest.raises(UserError, match="skill recorded with another calibration .*a.json.* this session uses "
                                        ".*b.json.*use another --skill or --force"):
        DemoWriter(tmp_path / "s2", other)
    DemoWriter(tmp_path / "s2", other, force=True)  # --force replaces the skill: allowed


def test_trace_inside_the_skill_is_refused(tmp_path, calibration, capsys):
    _old_skill(tmp_path / "demos" / "s")
    before = _snapshot(tmp_path / "demos" / "s")
    assert main(["record", "--source", "keyboard", "--skill", "s", "--demos-dir", str(tmp_path / "demos"),
                 "--calibration", str(calibration), "--trace", str(tmp_path / "demos" / "s" / "meta.json")]) == 2
    assert "meta.json: is inside" in _one_line(capsys) and _snapshot(tmp_path / "demos" / "s") == before


def test_a_fifo_as_csv_or_demo_is_refused_not_waited_on(tmp_path, calibration):
    os.mkfifo(tmp_path / "stroke.csv")
    p = cli(tmp_path, "record", "--source", "stroke.csv", "--calibration", calibration, "--demos-dir", "demos")
    _, err = p.communicate(timeout=300)
    assert p.returncode == 2 and "stroke.csv: is a FIFO; expected a CSV file" in err and err.count("\n") == 1, err
    folder = tmp_path / "demos" / "s"
    _old_skill(folder, 2)
    (folder / "demo_001.npz").unlink()
    os.mkfifo(folder / "demo_001.npz")
    p = cli(tmp_path, "learn", folder, "-o", "m.pt", "--quiet")
    _, err = p.communicate(timeout=300)
    assert p.returncode == 2 and "demo_001.npz: is a FIFO" in err and err.count("\n") == 1, err


def test_demo_values_beyond_the_physical_range_are_refused_on_read(tmp_path):
    from robot_app.io.atomic import npz_bytes

    t = np.arange(20) / RATE_HZ
    arrays = {"t_s": t, "q_rad": np.zeros((20, 7)), "dq_rad_s": np.zeros((20, 7)), "tip_world_m": np.zeros((20, 3)),
              "p_board_m": np.column_stack([t, t]) * 1e300, "v_board_m_s": np.ones((20, 2))}
    (tmp_path / "d.npz").write_bytes(npz_bytes(arrays))
    with pytest.raises(UserError, match=r"d.npz: array 'p_board_m' reaches 1.9e\+299 m, beyond the physical range"):
        read_demo(tmp_path / "d.npz")


def test_a_csv_guide_faster_than_the_arm_is_refused(tmp_path, calibration, capsys):
    t = np.linspace(0, 0.002, 20)
    rows = "\n".join(f"{a:.6f},{0.1 * a / 0.002:.6f},0.0" for a in t)  # 0.1 m in 2 ms: 50 m/s
    (tmp_path / "fast.csv").write_text("t_s,u_m,v_m\n" + rows + "\n")
    assert main(["record", "--source", str(tmp_path / "fast.csv"), "--calibration", str(calibration),
                 "--demos-dir", str(tmp_path / "demos"), "--quiet"]) == 2
    assert "faster than the arm's pen follows (1 m/s)" in _one_line(capsys)
    assert not (tmp_path / "demos" / "fast").exists()


def test_report_index_replaces_only_an_index_it_wrote(run_cell, capsys):
    from robot_app.report.page import INDEX_MARKER

    tmp, _ = run_cell
    index = tmp / "runs" / "index.html"
    assert INDEX_MARKER in index.read_text()  # execute wrote it
    index.write_text("<html>my own notes</html>")
    assert main(["report", "--index", str(tmp / "runs")]) == 2
    assert "index.html: was not written by robot_app" in _one_line(capsys)
    assert index.read_text() == "<html>my own notes</html>"
    index.unlink()
    assert main(["report", "--index", str(tmp / "runs")]) == 0 and INDEX_MARKER in index.read_text()


# ----- file systems: another one under the skill; a read-only index folder ------------------------
@pytest.fixture
def tmpfs(tmp_path):
    """Mount a small tmpfs (as root), yield a function mounting one at a path; unmounted after."""
    mounted = []

    def mount(path, size="4m"):
        path.mkdir(parents=True, exist_ok=True)
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here ({r.stderr.decode().strip()[:80]})")
        mounted.append(path)
        return path

    yield mount
    for path in reversed(mounted):
        subprocess.run(["umount", "-l", str(path)], check=False)


def test_record_force_of_a_skill_on_another_file_system_is_refused_cleanly(tmp_path, calibration, tmpfs):
    folder = tmpfs(tmp_path / "demos" / "GShape")
    old = _old_skill(folder)
    p = cli(tmp_path, "record", "--source", "lasa:GShape:0", "--force", "--calibration", calibration,
            "--demos-dir", tmp_path / "demos", "--quiet")
    _, err = p.communicate(timeout=300)
    assert p.returncode == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert "cannot move the old demos aside for --force" in err and "nothing was changed" in err
    assert _snapshot(folder) == old and _hidden(tmp_path / "demos") == []


def test_a_read_only_index_folder_is_one_line(run_cell, tmp_path, capsys):
    tmp, _ = run_cell
    ro = tmp_path / "ro"
    ro.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m,ro", "tmpfs", str(ro)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a read-only tmpfs here ({r.stderr.decode().strip()[:80]})")
    try:
        assert main(["report", "--index", str(ro)]) == 2
        assert "Read-only file system (EROFS)" in _one_line(capsys)
    finally:
        subprocess.run(["umount", "-l", str(ro)], check=False)


# ----- Ctrl-C while the imports run ----------------------------------------------------------------
def _sigterm_caught(pid: int) -> bool:
    """Whether `pid` has a SIGTERM handler: robot_app installs one as its package starts to import."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("SigCgt:"):
                return bool(int(line.split()[1], 16) >> (signal.SIGTERM - 1) & 1)
    except OSError:
        pass
    return False


@pytest.mark.parametrize("delay_s", [0.0, 0.1, 0.3])
def test_ctrl_c_while_importing_is_interrupted_not_a_traceback(tmp_path, delay_s):
    p = cli(tmp_path, "learn", "--lasa", "GShape", "-o", "m.pt", "--quiet")
    deadline = time.monotonic() + 60
    while not _sigterm_caught(p.pid):
        assert p.poll() is None and time.monotonic() < deadline, "the package never started"
        time.sleep(0.002)
    time.sleep(delay_s)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and err.strip() == "interrupted", err[-2000:]
    assert not (tmp_path / "m.pt").exists() and _hidden(tmp_path) in ([], [".m.pt.lock"])


def test_the_package_imported_as_a_library_keeps_ctrl_c_as_keyboardinterrupt():
    code = "import signal, robot_app; print(signal.getsignal(signal.SIGINT) is signal.default_int_handler)"
    # SIGINT as a terminal leaves it: a shell's background job inherits it ignored, and Python then keeps it so
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": str(REPO)},
                         capture_output=True, text=True, timeout=60,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)).stdout
    assert out.strip() == "True"
