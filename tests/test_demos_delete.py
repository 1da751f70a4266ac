"""`demos SKILL` lists a skill's demos; `--delete N[,M...]` removes some, all or nothing, never renumbering.

Concurrency and signals are tested with real processes: a writer adding episodes while the
CLI deletes, a `record` running beside a delete, a delete waiting for the lock and then
interrupted, and deletes killed (SIGKILL) between their steps, recovered by the next command.
"""

import hashlib
import json
import multiprocessing as mp
import os
import re
import signal
import subprocess
import sys

import numpy as np
import pytest
from procs import REPO, Watch, cli, temp_files

from robot_app.cli import main
from robot_app.io import demos as demoio
from robot_app.io.demos import SCHEMA, SCHEMA_VERSION, DemoWriter, read_demo, read_meta

RATE_HZ = 100.0
SOURCES = ["lasa:Angle:0", "strokes/s1.csv", "mouse", "browser"]  # episode i's source; the last one is partial


def _line(i: int, K: int) -> dict:
    """Episode `i`: a straight stroke along u of length 0.05 (i + 1) m at constant speed, K samples."""
    t = np.arange(K) / RATE_HZ
    speed = 0.05 * (i + 1) / t[-1]
    p = np.column_stack([speed * t, np.full(K, 0.01 * i)])
    return {"t_s": t, "q_rad": np.full((K, 7), float(i)), "dq_rad_s": np.zeros((K, 7)), "tip_world_m": np.zeros((K, 3)),
            "p_board_m": p, "v_board_m_s": np.column_stack([np.full(K, speed), np.zeros(K)])}


def _meta(skill="s") -> dict:
    return {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "sample_rate_hz": RATE_HZ, "skill": skill,
            "created_utc": "2026-01-01T00:00:00+00:00"}


def _skill(folder, n=len(SOURCES)):
    """A skill of `n` episodes (`_line`), the last one partial when n == len(SOURCES)."""
    with DemoWriter(folder, _meta(folder.name)) as writer:
        for i in range(n):
            writer.write_episode(_line(i, 20 + i), {"source": SOURCES[i % len(SOURCES)]}, partial=i == 3)
    return folder


def _snapshot(folder) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def _check_consistent(folder) -> dict:
    """meta.json lists exactly the demo files on disk; no index is used twice, deleted ones included."""
    meta = read_meta(folder)
    on_disk = {p.name for p in demoio.demo_files(folder, include_partial=True)}
    listed = [e["file"] for e in meta["episodes"]]
    deleted = [e["file"] for e in meta.get("deleted_episodes", [])]
    assert sorted(listed) == sorted(on_disk)
    assert not on_disk & set(deleted)
    indices = [demoio.demo_index(f) for f in listed + deleted]
    assert len(indices) == len(set(indices)), indices
    assert not (folder / demoio.DELETE_JOURNAL_NAME).exists()
    assert temp_files(folder) == []
    return meta


def _run(capsys, argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


# ----- listing ------------------------------------------------------------------------------
def test_list_rows_match_independent_figures(tmp_path):
    folder = _skill(tmp_path / "demos" / "s")
    rows = demoio.list_demos(folder)
    assert [r["index"] for r in rows] == [0, 1, 2, 3]
    assert [r["file"] for r in rows] == ["demo_000.npz", "demo_001.npz", "demo_002.npz", "demo_003_partial.npz"]
    assert [r["partial"] for r in rows] == [False, False, False, True]
    assert [r["source"] for r in rows] == SOURCES
    assert [r["kind"] for r in rows] == ["lasa", "csv", "mouse", "browser"]
    for i, r in enumerate(rows):
        K = 20 + i
        assert r["samples"] == K and r["problem"] is None
        assert r["duration_s"] == pytest.approx((K - 1) / RATE_HZ)
        assert r["path_length_m"] == pytest.approx(0.05 * (i + 1), rel=1e-9)  # a straight line
        assert r["peak_speed_m_s"] == pytest.approx(0.05 * (i + 1) / ((K - 1) / RATE_HZ), rel=1e-9)
    json.dumps(rows)  # plain rows, for a page to send as they are


def test_list_cli_prints_one_row_per_demo_and_flags_a_damaged_file(tmp_path, capsys):
    folder = _skill(tmp_path / "demos" / "s")
    (folder / "demo_001.npz").write_bytes(b"garbage")
    code, out, err = _run(capsys, ["demos", "s", "--demos-dir", tmp_path / "demos"])
    assert code == 0, err
    lines = out.splitlines()
    assert "4 demo(s) (1 partial) at 100 Hz" in lines[0] and "next recording becomes demo_004.npz" in lines[0]
    rows = {int(line.split()[0]): line for line in lines[2:]}
    assert sorted(rows) == [0, 1, 2, 3]
    assert rows[0].split()[1:7] == ["demo_000.npz", "lasa", "no", "20", "0.19", "50.0"]
    assert rows[3].split()[1:3] == ["demo_003_partial.npz", "browser"] and " yes " in rows[3]
    assert "unreadable" in rows[1] and "zip signature" in rows[1]
    code2, out2, _ = _run(capsys, ["demos", folder])  # a path instead of a name
    assert code2 == 0 and out2.splitlines()[2:] == lines[2:]


def test_list_errors_are_one_line(tmp_path, capsys):
    code, out, err = _run(capsys, ["demos", "nope", "--demos-dir", tmp_path])
    assert code == 2 and err.count("\n") == 1 and f"{tmp_path / 'nope'}: demo folder not found" in err
    (tmp_path / "empty").mkdir()
    code, out, err = _run(capsys, ["demos", "empty", "--demos-dir", tmp_path])
    assert code == 2 and err.count("\n") == 1 and "meta.json: missing" in err


# ----- deleting -----------------------------------------------------------------------------
def test_delete_one_leaves_the_others_byte_for_byte(tmp_path, capsys):
    folder = _skill(tmp_path / "demos" / "s")
    before = _snapshot(folder)
    old_meta = read_meta(folder)
    code, out, err = _run(capsys, ["demos", "s", "--demos-dir", tmp_path / "demos", "--delete", "1"])
    assert code == 0, err
    assert "deleted demo_001.npz" in out and "left: 0, 2, 3" in out and "demo_004.npz" in out
    after = _snapshot(folder)
    assert "demo_001.npz" not in after
    assert {k: v for k, v in before.items() if k not in ("demo_001.npz", "meta.json")} == \
           {k: v for k, v in after.items() if k != "meta.json"}
    meta = _check_consistent(folder)
    assert meta["episodes"] == [e for e in old_meta["episodes"] if e["file"] != "demo_001.npz"]
    (gone,) = meta["deleted_episodes"]
    assert gone["file"] == "demo_001.npz" and gone["source"] == SOURCES[1] and gone["deleted_utc"]
    assert {k: meta[k] for k in ("schema", "sample_rate_hz", "skill", "created_utc")} == \
           {k: old_meta[k] for k in ("schema", "sample_rate_hz", "skill", "created_utc")}


def test_indices_are_never_reused_and_learn_selects_by_file_index(tmp_path):
    from robot_app.modes.learn import load_demonstrations

    folder = _skill(tmp_path / "s", n=3)
    demoio.delete_demos(folder, [1])
    demoio.delete_demos(folder, [2])  # the last one: its index must not come back either
    with DemoWriter(folder, _meta()) as writer:
        new = writer.write_episode(_line(5, 30), {"source": "mouse"})
    assert new.name == "demo_003.npz"
    meta = _check_consistent(folder)
    assert [e["file"] for e in meta["deleted_episodes"]] == ["demo_001.npz", "demo_002.npz"]  # kept by the writer
    trajectories, _, provenance, names = load_demonstrations(folder, demos=[3])
    assert names == [str(folder / "demo_003.npz")] and provenance["demo_files"] == ["demo_003.npz"]
    np.testing.assert_array_equal(trajectories[0].x, _line(5, 30)["p_board_m"])
    with pytest.raises(demoio.UserError, match=r"has complete demos 0, 3, not 1 \(indices are the NNN"):
        load_demonstrations(folder, demos=[1])


def test_show_and_execute_starts_follow_file_indices_after_a_gap(tmp_path):
    from types import SimpleNamespace

    from robot_app.board_model import model_demos
    from robot_app.modes.show import summarize

    folder = _skill(tmp_path / "s", n=3)
    demoio.delete_demos(folder, [1])
    rows, _ = summarize(folder)
    assert [(r["file"], r["source"]) for r in rows] == [("demo_000.npz", SOURCES[0]), ("demo_002.npz", SOURCES[2])]
    model = SimpleNamespace(provenance={"source": str(folder), "demos": [2, 1, 0]})  # trained before 1 went
    starts = model_demos(model)
    assert len(starts) == 2  # the deleted demo is skipped; the others keep their order and their stroke
    np.testing.assert_array_equal(starts[0], _line(2, 22)["p_board_m"])
    np.testing.assert_array_equal(starts[1], _line(0, 20)["p_board_m"])


def test_record_force_starts_the_numbering_again(tmp_path):
    folder = _skill(tmp_path / "s", n=3)
    demoio.delete_demos(folder, [2])
    with DemoWriter(folder, _meta(), force=True) as writer:  # record --force replaces the skill
        assert writer.write_episode(_line(0, 20), {"source": "mouse"}).name == "demo_000.npz"
    meta = _check_consistent(folder)
    assert "deleted_episodes" not in meta and [e["file"] for e in meta["episodes"]] == ["demo_000.npz"]


def test_delete_all_leaves_a_valid_empty_skill(tmp_path, capsys):
    folder = _skill(tmp_path / "demos" / "s")
    code, out, err = _run(capsys, ["demos", folder, "--delete", "3,0,2,1"])
    assert code == 0, err
    assert "deleted demo_000.npz, demo_001.npz, demo_002.npz, demo_003_partial.npz" in out
    assert "left: none" in out
    meta = _check_consistent(folder)
    assert meta["episodes"] == [] and len(meta["deleted_episodes"]) == 4
    code, out, err = _run(capsys, ["demos", folder])
    assert code == 0 and "0 demo(s)" in out and "4 deleted" in out and "(no demos)" in out
    code, _, err = _run(capsys, ["learn", folder, "-o", tmp_path / "m.pt"])
    assert code == 2 and "contains no complete demo_NNN.npz" in err and err.count("\n") == 1
    with DemoWriter(folder, _meta()) as writer:
        assert writer.write_episode(_line(0, 20), {"source": "mouse"}).name == "demo_004.npz"


BAD_INDICES = [  # --delete value, what the error line names
    ("7", "no demo 7"),
    ("0,9", "no demo 9"),
    ("-1", "'-1' is not a demo index"),
    ("1,1", "demo index 1 given more than once"),
    ("x", "'x' is not a demo index"),
    ("1,,2", "'' is not a demo index"),
    ("1.5", "'1.5' is not a demo index"),
    ("", "'' is not a demo index"),
    ("0x1", "'0x1' is not a demo index"),
    ("1,2,", "'' is not a demo index"),
]


@pytest.mark.parametrize("text, problem", BAD_INDICES)
def test_bad_index_deletes_nothing_and_is_one_line(tmp_path, capsys, text, problem):
    folder = _skill(tmp_path / "demos" / "s")
    before = _snapshot(folder)
    code, out, err = _run(capsys, ["demos", "s", "--demos-dir", tmp_path / "demos", "--delete", text])
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith(f"error: {folder}: ") and problem in err, err
    assert "nothing deleted" in err
    assert _snapshot(folder) == before


@pytest.mark.parametrize("indices", [[-1], [True], [1.0], ["1"], [], [0, 7], [2, 2], 1, "1", None])
def test_library_refuses_bad_indices_whole(tmp_path, indices):
    folder = _skill(tmp_path / "s")
    before = _snapshot(folder)
    with pytest.raises(demoio.UserError, match=f"^{re.escape(str(folder))}: .*nothing deleted$"):
        demoio.delete_demos(folder, indices)
    assert _snapshot(folder) == before


def test_damaged_demo_can_be_deleted_but_damaged_meta_refuses(tmp_path, capsys):
    folder = _skill(tmp_path / "s")
    (folder / "demo_002.npz").write_bytes(b"PK\x03\x04 truncated")
    assert [f.name for f in demoio.delete_demos(folder, [2])] == ["demo_002.npz"]
    _check_consistent(folder)
    (folder / "meta.json").write_text("{not json")
    before = _snapshot(folder)
    code, _, err = _run(capsys, ["demos", folder, "--delete", "0"])
    assert code == 2 and "meta.json: not valid JSON" in err and err.count("\n") == 1
    assert _snapshot(folder) == before


# ----- concurrency (real processes) ---------------------------------------------------------
def _keep_writing(folder, started, stop, minimum_after_stop):
    """Write episodes (source ``e<k>``) until `stop` is set, then `minimum_after_stop` more."""
    k = 0
    with DemoWriter(folder, _meta()) as writer:
        while not stop.is_set() or minimum_after_stop > 0:
            minimum_after_stop -= stop.is_set()
            writer.write_episode(_line(k % 5, 12), {"source": f"e{k}"})
            k += 1
            if k == 3:
                started.set()


def test_delete_beside_a_writing_process_loses_and_corrupts_nothing(tmp_path):
    folder = tmp_path / "demos" / "s"
    ctx = mp.get_context("fork")
    started, stop = ctx.Event(), ctx.Event()
    writer = ctx.Process(target=_keep_writing, args=(folder, started, stop, 5))
    writer.start()
    try:
        assert started.wait(60)
        watch = Watch(cli(tmp_path, "demos", "s", "--demos-dir", tmp_path / "demos", "--delete", "0,2"))
        err = watch.finish(timeout_s=120)
        assert watch.proc.returncode == 0, err
        assert writer.is_alive(), "the writer ended before the delete; nothing was concurrent"
    finally:
        stop.set()
        writer.join(60)
    assert writer.exitcode == 0
    meta = _check_consistent(folder)
    deleted = {e["file"]: e["source"] for e in meta["deleted_episodes"]}
    assert deleted == {"demo_000.npz": "e0", "demo_002.npz": "e2"}
    sources = [e["source"] for e in meta["episodes"]] + list(deleted.values())
    assert sorted(sources) == sorted(f"e{k}" for k in range(len(sources)))  # none lost, none twice
    for e in meta["episodes"]:  # each file still holds the episode its entry names
        k = int(e["source"][1:])
        assert read_demo(folder / e["file"])["q_rad"][0, 0] == k % 5
        assert demoio.demo_index(e["file"]) == k  # no renumbering, no reuse


HOLD_LOCK = """
import sys
from robot_app.io.lock import folder_lock
with folder_lock(sys.argv[1]):
    print("holding", flush=True)
    sys.stdin.readline()
"""


def test_delete_waits_for_the_lock_and_an_interrupt_while_waiting_deletes_nothing(tmp_path):
    folder = _skill(tmp_path / "demos" / "s")
    before = _snapshot(folder)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, str(folder)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert holder.stdout.readline() == "holding\n"
        waiting = [Watch(cli(tmp_path, "demos", folder, "--delete", i)) for i in ("1", "2")]
        for w in waiting:
            w.wait_for(lambda w: "waiting for it to finish" in w.text, 60, "the waiting notice")
        assert _snapshot(folder) == before  # both wait; nothing deleted while the lock is held
        waiting[0].proc.send_signal(signal.SIGINT)
        err = waiting[0].finish(timeout_s=60)
        assert waiting[0].proc.returncode == 130 and "interrupted" in err and "Traceback" not in err
        assert _snapshot(folder) == before
        holder.stdin.write("\n")
        holder.stdin.flush()
        err = waiting[1].finish(timeout_s=60)
        assert waiting[1].proc.returncode == 0, err
    finally:
        holder.kill()
        holder.wait()
    assert sorted(_snapshot(folder)) == ["demo_000.npz", "demo_001.npz", "demo_003_partial.npz", "meta.json"]
    _check_consistent(folder)


def test_delete_while_record_runs_is_serialised(tmp_path):
    from sim_fixtures import write_default_calibration

    cal = write_default_calibration(tmp_path / "board.json")
    rec = Watch(cli(tmp_path, "record", "--source", "lasa:Angle", "--skill", "a", "--calibration", cal,
                    "--demos-dir", tmp_path / "demos", "--quiet"))
    folder = tmp_path / "demos" / "a"
    rec.wait_for(lambda w: (folder / "demo_000.npz").exists(), 300, "the first episode")
    delete = Watch(cli(tmp_path, "demos", folder, "--delete", "0"))
    err = delete.finish(timeout_s=120)
    assert delete.proc.returncode == 0 and "Traceback" not in err, err
    err = rec.finish(timeout_s=300)
    assert rec.proc.returncode == 0, err
    meta = _check_consistent(folder)
    assert [e["file"] for e in meta["deleted_episodes"]] == ["demo_000.npz"]
    assert meta["deleted_episodes"][0]["source"] == "lasa:Angle:0"
    assert [e["file"] for e in meta["episodes"]] == [f"demo_{i:03d}.npz" for i in range(1, 7)]
    assert [e["source"] for e in meta["episodes"]] == [f"lasa:Angle:{i}" for i in range(1, 7)]


# ----- interrupts (real processes) ----------------------------------------------------------
KILLED_DELETE = """
import os, pathlib, signal, sys
import robot_app.io.atomic as atomic
from robot_app.io import demos
step, folder = sys.argv[1], pathlib.Path(sys.argv[2])
real_replace, real_unlink, unlinked = os.replace, pathlib.Path.unlink, []

def die():
    os.kill(os.getpid(), signal.SIGKILL)

def replace(src, dst):
    if step == "journal" and str(dst).endswith(demos.DELETE_JOURNAL_NAME):
        die()  # the journal's temporary is written, not yet renamed
    real_replace(src, dst)
    if step == "meta" and str(dst).endswith(demos.META_NAME):
        die()  # meta.json rewritten, the journal still there

def unlink(self, missing_ok=False):
    real_unlink(self, missing_ok=missing_ok)
    unlinked.append(self.name)
    if step == "first-file" and demos.ANY_DEMO_RE.match(self.name):
        die()  # one of the files removed, meta.json not yet rewritten

atomic.os.replace = replace
pathlib.Path.unlink = unlink
demos.delete_demos(folder, [0, 2])
"""


@pytest.mark.parametrize("step, decided", [("journal", False), ("first-file", True), ("meta", True)])
def test_delete_killed_between_steps_recovers_on_the_next_command(tmp_path, capsys, step, decided):
    folder = _skill(tmp_path / "demos" / "s")
    before = _snapshot(folder)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    child = subprocess.run([sys.executable, "-c", KILLED_DELETE, step, str(folder)], env=env, capture_output=True,
                           text=True, timeout=120)
    assert child.returncode == -signal.SIGKILL, child.stderr
    left_behind = (folder / demoio.DELETE_JOURNAL_NAME).exists() or temp_files(folder)
    assert left_behind, "the kill came too late to test anything"
    code, out, err = _run(capsys, ["demos", folder])  # the next command, a plain listing
    assert code == 0, err
    _check_consistent(folder)
    listed = [int(line.split()[0]) for line in out.splitlines()[2:]]
    if decided:  # the journal was written: the delete is completed
        assert listed == [1, 3]
        assert {k: v for k, v in _snapshot(folder).items() if k != "meta.json"} == \
               {k: v for k, v in before.items() if k in ("demo_001.npz", "demo_003_partial.npz")}
        assert [e["file"] for e in read_meta(folder)["deleted_episodes"]] == ["demo_000.npz", "demo_002.npz"]
    else:  # killed before the decision: the folder is exactly as it was
        assert listed == [0, 1, 2, 3]
        assert _snapshot(folder) == before


def test_a_recording_completes_a_killed_delete_before_its_episode(tmp_path):
    folder = _skill(tmp_path / "demos" / "s")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    child = subprocess.run([sys.executable, "-c", KILLED_DELETE, "first-file", str(folder)], env=env,
                           capture_output=True, text=True, timeout=120)
    assert child.returncode == -signal.SIGKILL and (folder / demoio.DELETE_JOURNAL_NAME).exists()
    with DemoWriter(folder, _meta()) as writer:
        assert writer.write_episode(_line(1, 20), {"source": "mouse"}).name == "demo_004.npz"
    meta = _check_consistent(folder)
    assert [e["file"] for e in meta["episodes"]] == ["demo_001.npz", "demo_003_partial.npz", "demo_004.npz"]
    assert [e["file"] for e in meta["deleted_episodes"]] == ["demo_000.npz", "demo_002.npz"]


DEFERRED_DELETE = """
import pathlib, signal, sys, time
from robot_app.cli import main
real_unlink = pathlib.Path.unlink

def slow_unlink(self, missing_ok=False):
    if self.name == "demo_000.npz":
        print("unlinking", self.name, flush=True)
        deadline = time.monotonic() + 60
        while not signal.sigpending() and time.monotonic() < deadline:
            time.sleep(0.01)  # until the parent's signal has arrived, held back (not yet delivered)
        print("pending", sorted(map(int, signal.sigpending())), flush=True)
    elif self.name.startswith("demo_"):
        print("unlinking", self.name, flush=True)
    real_unlink(self, missing_ok=missing_ok)

pathlib.Path.unlink = slow_unlink
sys.exit(main(["demos", sys.argv[1], "--delete", "0,1,2"]))
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_during_a_delete_finishes_it_first(tmp_path, sig):
    folder = _skill(tmp_path / "demos" / "s")
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-c", DEFERRED_DELETE, str(folder)], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    watch = Watch(proc)
    watch.wait_for(lambda w: "unlinking demo_000.npz" in w.out, 60, "the first file's removal")
    proc.send_signal(sig)
    err = watch.finish(timeout_s=60)
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err, err
    assert f"pending [{int(sig)}]" in watch.out and "unlinking demo_002.npz" in watch.out  # held to the end
    assert [p.name for p in demoio.demo_files(folder, True)] == ["demo_003_partial.npz"]
    _check_consistent(folder)
