"""Concurrent writers in real processes lose nothing: episodes into one skill, runs into one name."""

import json
import multiprocessing as mp

import numpy as np
import pytest
from procs import cli, temp_files
from sim_fixtures import write_default_calibration

from robot_app.io.demos import SCHEMA, SCHEMA_VERSION, DemoWriter, load_trajectories, read_demo, read_meta

WRITERS = 4
EPISODES = 6
RATE_HZ = 100.0


def _arrays(tag: float, K: int = 12) -> dict:
    t = np.arange(K) / RATE_HZ
    p = np.column_stack([t, np.full(K, tag * 1e-3)])  # within the board's physical range (the tag is in q_rad too)
    return {"t_s": t, "q_rad": np.full((K, 7), tag), "dq_rad_s": np.zeros((K, 7)), "tip_world_m": np.zeros((K, 3)),
            "p_board_m": p, "v_board_m_s": np.ones((K, 2))}


def _write_many(folder, writer_id, barrier):
    meta = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "sample_rate_hz": RATE_HZ, "skill": "s"}
    with DemoWriter(folder, meta) as writer:
        barrier.wait()
        for e in range(EPISODES):
            writer.write_episode(_arrays(writer_id * 100 + e), {"source": f"w{writer_id}e{e}"})


def test_writers_in_parallel_processes_lose_no_episode(tmp_path):
    folder = tmp_path / "demos" / "s"
    ctx = mp.get_context("fork")
    barrier = ctx.Barrier(WRITERS)
    procs = [ctx.Process(target=_write_many, args=(folder, w, barrier)) for w in range(WRITERS)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    meta = read_meta(folder)
    sources = sorted(e["source"] for e in meta["episodes"])
    assert sources == sorted(f"w{w}e{e}" for w in range(WRITERS) for e in range(EPISODES))
    files = sorted(e["file"] for e in meta["episodes"])
    assert files == [f"demo_{i:03d}.npz" for i in range(WRITERS * EPISODES)]  # distinct, no gap
    for e in meta["episodes"]:  # each file holds the episode its entry names
        w, k = map(int, e["source"][1:].split("e"))
        np.testing.assert_array_equal(read_demo(folder / e["file"])["q_rad"][0, 0], w * 100 + k)
    assert len(load_trajectories(folder)[0]) == WRITERS * EPISODES
    assert temp_files(folder) == []


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    return write_default_calibration(tmp_path_factory.mktemp("cal") / "board.json")


def test_two_recorders_into_one_skill_keep_both(tmp_path, calibration):
    args = ["record", "--calibration", calibration, "--demos-dir", tmp_path / "demos", "--skill", "both", "--quiet"]
    procs = [cli(tmp_path, *args, "--source", f"lasa:Angle:{i}") for i in (0, 1)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err
    folder = tmp_path / "demos" / "both"
    meta = json.loads((folder / "meta.json").read_text())
    assert sorted(e["source"] for e in meta["episodes"]) == ["lasa:Angle:0", "lasa:Angle:1"]
    assert sorted(e["file"] for e in meta["episodes"]) == ["demo_000.npz", "demo_001.npz"]
    trajs, _ = load_trajectories(folder)
    assert len(trajs) == 2 and not np.allclose(trajs[0].x[:5], trajs[1].x[:5])  # two different strokes
    assert temp_files(folder) == []


def test_two_executes_into_one_run_name(tmp_path, calibration):
    from test_execute_errors import _model_file

    model = _model_file(tmp_path / "m.pt")  # untrained, but Lyapunov-stable by construction
    common = ["execute", model, "--allow-uncertified", "--calibration", calibration, "--runs-dir", tmp_path / "runs",
              "--no-video", "--no-report", "--quiet", "--time-limit", "0.3"]  # the report under a lock: below
    # the default name: both runs succeed, in distinct folders
    procs = [cli(tmp_path, *common, "--start", f"0.0{i + 1},0.02") for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    starts = sorted(json.loads((tmp_path / "runs" / name / "summary.json").read_text())["starts"][0]["start_board_m"][0]
                    for name in ("m", "m_2"))
    assert starts == [0.01, 0.02]
    # one explicit name: one run wins, the other refuses with a clear message and changes nothing
    procs = [cli(tmp_path, *common, "--name", "same", "--start", f"0.0{i + 1},0.02") for i in range(2)]
    results = [(p.communicate(timeout=300)[1], p.returncode) for p in procs]
    codes = sorted(code for _, code in results)
    assert codes == [0, 2], results
    loser = next(err for err, code in results if code == 2).strip()
    assert loser.startswith("error: ") and "same: exists; pass --force" in loser and "\n" not in loser
    winner = next(i for i, (_, code) in enumerate(results) if code == 0)
    summary = json.loads((tmp_path / "runs" / "same" / "summary.json").read_text())
    assert summary["starts"][0]["start_board_m"][0] == [0.01, 0.02][winner]
    assert temp_files(tmp_path / "runs") == []


def test_a_force_run_writes_its_report_under_the_run_folders_lock(tmp_path, monkeypatch):
    """The report is written into this run's own folder while no other execute can swap one in.

    Before the fix the lock was released before the report: a second ``--force`` run could
    replace the folder meanwhile, and the first run's report vanished with the old folder
    (it printed ``wrote runs/R/report.html``; the index linked a missing page).
    """
    import robot_app.modes.execute as execute
    from report_fixtures import SPEED_SCALE, tiny_model_file

    from robot_app.errors import UserError
    from robot_app.io.lock import folder_lock

    cal = write_default_calibration(tmp_path / "board.json")
    model = tiny_model_file(tmp_path / "tiny.pt")
    seen = []

    def reports(folder, model, print_fn):
        with pytest.raises(UserError, match="writing it now"):
            with folder_lock(folder, wait=False):
                pass
        seen.append((folder, json.loads((folder / "summary.json").read_text())["starts"][0]["start_board_m"]))

    monkeypatch.setattr(execute, "write_reports", reports)
    for start in ((0.05, 0.0), (0.04, 0.01)):
        req = execute.ExecuteRequest(model_path=model, starts=(start,), calibration_path=cal, runs_root=tmp_path / "runs",
                                     name="R", force=True, allow_uncertified=True, progress=False, time_limit_s=0.3,
                                     speed_scale=SPEED_SCALE, video=False)
        execute.run_execute(req, print_fn=lambda *_: None)
    assert seen == [(tmp_path / "runs" / "R", [0.05, 0.0]), (tmp_path / "runs" / "R", [0.04, 0.01])]
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [".R.lock", "R"]
