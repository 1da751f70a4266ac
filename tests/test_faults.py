"""Fault injection: a file-size limit (EFBIG, RLIMIT_FSIZE in the child) and a full disk (ENOSPC, a small
tmpfs) while each writer runs (learn, record, execute, all with --force over old files): one error line,
the old files byte for byte, no temporary left."""

import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from procs import REPO
from sim_fixtures import write_default_calibration
from test_interrupt import _old_skill
from test_learn_cli import write_skill
from test_model_safety import TINY

FSIZE_LIMIT_BYTES = 2048  # every writer's first file is larger
FREE_BYTES = 4096  # what the full tmpfs leaves free


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    from report_fixtures import tiny_model_file

    tmp = tmp_path_factory.mktemp("faults")
    return {"cal": write_default_calibration(tmp / "board.json"), "skill": write_skill(tmp / "demos" / "stroke"),
            "model": tiny_model_file(tmp / "tiny.pt")}


def _old_files(kind, target: Path, cell) -> None:
    """Put the old data the writer would replace into `target` (a folder)."""
    if kind == "learn":
        for name, data in (("m.pt", b"old model"), ("m.train.csv", b"old log\n")):
            (target / name).write_bytes(data)
    elif kind == "record":
        _old_skill(target / "GShape")
    else:
        run = target / "R"
        run.mkdir()
        (run / "summary.json").write_text('{"old": "run"}\n')
        (run / "log.npz").write_bytes(b"old log")


def _argv(kind, target: Path, cell) -> list:
    if kind == "learn":
        return ["learn", str(cell["skill"]), "-o", str(target / "m.pt"), "--force", *TINY]
    if kind == "record":
        return ["record", "--source", "lasa:GShape:0", "--force", "--calibration", str(cell["cal"]),
                "--demos-dir", str(target), "--quiet"]
    return ["execute", str(cell["model"]), "--allow-uncertified", "--calibration", str(cell["cal"]), "--runs-dir",
            str(target), "--name", "R", "--force", "--no-video", "--quiet", "--time-limit", "0.3",
            "--start", "0.03,0.02"]


def _snapshot(folder: Path) -> dict:
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.endswith(".lock")}


def _run(argv, cwd, fsize=None) -> subprocess.CompletedProcess:
    def limits():
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if fsize is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))

    env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONDONTWRITEBYTECODE": "1"}
    return subprocess.run([sys.executable, "-m", "robot_app", *argv], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600, preexec_fn=limits)


def _assert_one_line_and_intact(r, target, before, name):
    err = r.stderr.strip()
    assert r.returncode == 2, r.stderr[-2000:]
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    assert name in err and "files that were in place before are unchanged" in err, err
    assert _snapshot(target) == before
    left = [p for p in target.rglob(".*") if not p.name.endswith(".lock")]
    assert left == [], left


@pytest.fixture
def full_tmpfs(tmp_path):
    mount = tmp_path / "fs"
    mount.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.decode().strip()[:80]})")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


def _fill(mount: Path) -> None:
    """Leave about `FREE_BYTES` free on the file system of `mount`."""
    st = os.statvfs(mount)
    filler = st.f_bavail * st.f_frsize - FREE_BYTES
    with open(mount / "filler", "wb") as f:
        f.write(b"\0" * filler)


WRITERS = ["learn", "record", "execute"]


@pytest.mark.parametrize("kind", WRITERS)
def test_a_file_size_limit_is_one_line_and_keeps_the_old_files(cell, tmp_path, kind):
    target = tmp_path / "out"
    target.mkdir()
    _old_files(kind, target, cell)
    before = _snapshot(target)
    r = _run(_argv(kind, target, cell), tmp_path, fsize=FSIZE_LIMIT_BYTES)
    _assert_one_line_and_intact(r, target, before, "File too large (EFBIG)")


@pytest.mark.parametrize("kind", WRITERS)
def test_a_full_disk_is_one_line_and_keeps_the_old_files(cell, tmp_path, full_tmpfs, kind):
    _old_files(kind, full_tmpfs, cell)
    _fill(full_tmpfs)
    before = _snapshot(full_tmpfs)
    r = _run(_argv(kind, full_tmpfs, cell), tmp_path)
    _assert_one_line_and_intact(r, full_tmpfs, before, "No space left on device (ENOSPC)")
