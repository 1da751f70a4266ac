"""Ctrl-C and SIGTERM keep the contract: earlier files intact, partial data kept, no process or temp file left.

Every test waits for evidence of progress (a progress-bar count, a printed line, a file)
instead of a fixed sleep, so it holds on a loaded machine as on an idle one.
"""

import json
import os
import signal

import numpy as np
import pytest
from procs import Watch, cli, descendants, temp_files, wait_gone
from sim_fixtures import write_default_calibration

from robot_app.io.demos import (FIGURE_NAME, SCHEMA, SCHEMA_VERSION, DemoWriter, load_trajectories, read_demo,
                                 read_meta)

SIGNALS = [signal.SIGINT, signal.SIGTERM]
RATE_HZ = 100.0
INTO_EPISODE_SAMPLES = 20  # signal once the bar shows this many samples of the episode to interrupt


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    return write_default_calibration(tmp_path_factory.mktemp("cal") / "board.json")


def _snapshot(folder) -> dict:
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _old_skill(folder, n=5) -> dict:
    meta = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "sample_rate_hz": RATE_HZ, "skill": folder.name}
    with DemoWriter(folder, meta) as writer:
        for i in range(n):
            t = np.arange(30) / RATE_HZ
            writer.write_episode({"t_s": t, "q_rad": np.full((30, 7), i), "dq_rad_s": np.zeros((30, 7)),
                                  "tip_world_m": np.zeros((30, 3)), "p_board_m": np.column_stack([t, t * i]),
                                  "v_board_m_s": np.ones((30, 2))}, {"source": f"old {i}"})
    return _snapshot(folder)


def _interrupt(watch, sig, group=False):
    """Send `sig` (to the process group with `group`, as a terminal's Ctrl-C does), wait for the process;
    returns its stderr. Checks exit 130, no traceback, no process left."""
    pids = descendants(watch.proc.pid)
    if group:
        os.killpg(watch.proc.pid, sig)  # the process leads its own session (start_new_session)
    else:
        watch.proc.send_signal(sig)
    err = watch.finish(timeout_s=120)
    assert watch.proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err and "interrupted" in err
    assert wait_gone(pids | {watch.proc.pid}) == set(), "processes left running"
    return err


# ----- record -------------------------------------------------------------------------------
@pytest.mark.parametrize("sig", SIGNALS)
def test_killed_recording_leaves_readable_files(tmp_path, calibration, sig):
    args = ["record", "--source", "lasa:GShape", "--calibration", calibration, "--demos-dir", tmp_path / "demos",
            "--progress"]
    folder = tmp_path / "demos" / "GShape"
    watch = Watch(cli(tmp_path, *args))

    def into_second_episode(w):
        if not (folder / "meta.json").exists():  # written just after the first episode
            return False
        first = read_meta(folder)["episodes"][0]["samples"]
        return w.progress() >= first + INTO_EPISODE_SAMPLES

    watch.wait_for(into_second_episode, 300, "progress into the second episode")
    _interrupt(watch, sig)
    meta = json.loads((folder / "meta.json").read_text())
    flags = [e["partial"] for e in meta["episodes"]]  # on a loaded machine the signal may land in episode 3
    assert len(flags) >= 2 and flags[-1] and not any(flags[:-1])
    last = meta["episodes"][-1]
    partial = read_demo(folder / last["file"], RATE_HZ)
    assert last["file"] == f"demo_{len(flags) - 1:03d}_partial.npz"
    assert INTO_EPISODE_SAMPLES <= len(partial["t_s"]) == last["samples"]
    assert np.all(np.isfinite(partial["q_rad"]))
    trajs, _ = load_trajectories(folder)  # the learner sees only the complete episodes
    assert len(trajs) == len(flags) - 1
    assert temp_files(tmp_path / "demos") == []
    # recording again extends after the partial episode instead of overwriting it
    again = cli(tmp_path, "record", "--source", "lasa:GShape:1", *args[3:-1], "--quiet")
    _, err = again.communicate(timeout=300)
    assert again.returncode == 0, err
    assert (folder / f"demo_{len(flags):03d}.npz").exists() and (folder / last["file"]).exists()


@pytest.mark.parametrize("sig", SIGNALS)
def test_interrupted_force_record_keeps_the_old_demos(tmp_path, calibration, sig):
    folder = tmp_path / "demos" / "GShape"
    old = _old_skill(folder)
    watch = Watch(cli(tmp_path, "record", "--source", "lasa:GShape", "--force", "--calibration", calibration,
                      "--demos-dir", tmp_path / "demos", "--progress"))
    watch.wait_for(lambda w: w.progress() >= INTO_EPISODE_SAMPLES, 300, "progress into the first new episode")
    err = _interrupt(watch, sig)
    assert _snapshot(folder) == old  # every old demo and meta.json, byte for byte
    kept = tmp_path / "demos" / "GShape.interrupted"
    assert str(kept) in err
    meta = read_meta(kept)
    assert [e["file"] for e in meta["episodes"]] == ["demo_000_partial.npz"]
    assert len(read_demo(kept / "demo_000_partial.npz", RATE_HZ)["t_s"]) >= INTO_EPISODE_SAMPLES
    assert temp_files(tmp_path / "demos") == []  # no .GShape.replaced-*, no .tmp


def test_force_session_commits_or_restores(tmp_path):
    """In process: a --force session that ends normally replaces the demos; one that raises restores them."""
    folder = tmp_path / "s"
    _old_skill(folder, 3)
    (folder / FIGURE_NAME).write_bytes(b"the old demos' figure")  # `show` drew it from the old demos
    old = _snapshot(folder)
    meta = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "sample_rate_hz": RATE_HZ, "skill": "s"}
    t = np.arange(30) / RATE_HZ
    arrays = {"t_s": t, "q_rad": np.zeros((30, 7)), "dq_rad_s": np.zeros((30, 7)), "tip_world_m": np.zeros((30, 3)),
              "p_board_m": np.column_stack([t, -t]), "v_board_m_s": np.ones((30, 2))}
    with pytest.raises(KeyboardInterrupt):
        with DemoWriter(folder, meta, force=True) as writer:
            writer.write_episode(arrays, {"source": "new"})
            assert [e["source"] for e in read_meta(folder)["episodes"]] == ["new"]
            raise KeyboardInterrupt
    assert _snapshot(folder) == old and writer.kept_in == tmp_path / "s.interrupted"
    with DemoWriter(folder, meta, force=True) as writer:
        writer.write_episode(arrays, {"source": "new"})
    assert [e["source"] for e in read_meta(folder)["episodes"]] == ["new"]
    assert [p.name for p in sorted(folder.iterdir())] == ["demo_000.npz", "meta.json"]  # no stale figure
    assert temp_files(tmp_path) == []


# ----- learn --------------------------------------------------------------------------------
@pytest.mark.parametrize("sig, when", [(signal.SIGINT, "training"), (signal.SIGTERM, "certificate")])
def test_interrupted_learn_force_keeps_the_old_model(tmp_path, sig, when):
    old = {tmp_path / "m.pt": b"old model", tmp_path / "m.train.csv": b"old log", tmp_path / "m.png": b"old figure"}
    for p, data in old.items():
        p.write_bytes(data)
    quick = ["--iterations", "5", "--set", "train.warmup_iterations=0"]  # reach the certificate soon
    args = ["learn", "--lasa", "GShape", "--force", "-o", "m.pt", "--progress", *(quick if when == "certificate" else [])]
    watch = Watch(cli(tmp_path, *args))
    if when == "training":
        watch.wait_for(lambda w: w.progress() >= 1, 300, "training progress")
    else:  # the certificate follows the last of the 5 iterations, in each candidate's process
        watch.wait_for(lambda w: w.progress() >= 5, 600, "the end of training")
    _interrupt(watch, sig)
    assert {p: p.read_bytes() for p in old} == old
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith(".lock")) == ["m.png", "m.pt", "m.train.csv"]  # no temporaries (the empty lock file stays)


# ----- video rendering ------------------------------------------------------------------------
# group: Ctrl-C as a terminal delivers it, SIGINT to every process of the group
@pytest.mark.parametrize("sig, force, group", [(signal.SIGINT, False, False), (signal.SIGTERM, True, False),
                                               (signal.SIGINT, False, True)])
def test_interrupted_video_stops_the_workers(tmp_path, calibration, sig, force, group):
    from test_execute_errors import _model_file

    model = _model_file(tmp_path / "m.pt")  # untrained, but Lyapunov-stable by construction
    runs = tmp_path / "runs"
    old = None
    if force:
        (runs / "r").mkdir(parents=True)
        (runs / "r" / "summary.json").write_text('{"old": true}')
        old = _snapshot(runs / "r")
    watch = Watch(cli(tmp_path, "execute", model, "--allow-uncertified", "--start", "0.03,0.02", "--time-limit", "2",
                      "--calibration", calibration, "--runs-dir", runs, "--name", "r", "--workers", "2",
                      "--progress", *(["--force"] if force else []), start_new_session=group))
    watch.wait_for(lambda w: any(runs.rglob(".video.mp4.*.mp4")) and w.progress() >= 1, 300,
                   "video frames being encoded")
    workers = descendants(watch.proc.pid)
    assert len(workers) >= 2  # the render processes (and multiprocessing's resource tracker)
    _interrupt(watch, sig, group)
    assert temp_files(runs) == []
    if force:
        assert _snapshot(runs / "r") == old  # the old run is intact, the new one discarded
    else:  # the run's log and summary were complete before the video: they stay
        assert json.loads((runs / "r" / "summary.json").read_text())["starts"]
        assert not (runs / "r" / "video.mp4").exists()
        with np.load(runs / "r" / "log.npz", allow_pickle=False) as z:
            assert len(z["t_s"]) > 0


# ----- grid runs ------------------------------------------------------------------------------
def test_terminal_ctrl_c_during_a_grid_run(tmp_path, calibration):
    from report_fixtures import tiny_model_file

    runs = tmp_path / "runs"
    watch = Watch(cli(tmp_path, "execute", tiny_model_file(tmp_path / "m.pt"), "--grid", "4", "--allow-uncertified",
                      "--time-limit", "4", "--calibration", calibration, "--runs-dir", runs, "--name", "g",
                      "--workers", "2", "--progress", start_new_session=True))
    watch.wait_for(lambda w: w.progress() >= 2, 300, "grid starts finishing")
    _interrupt(watch, signal.SIGINT, group=True)
    assert temp_files(runs) == [] and not (runs / "g").exists()


def test_a_sample_cut_short_by_an_interrupt_is_dropped_not_misaligned():
    """An interrupt between the per-array appends of one sample (the CI failure of
    `test_interrupted_force_record_keeps_the_old_demos`: q_rad one row behind t_s) leaves
    every array at the samples they all have."""
    from robot_app.sim.executor import RunLog
    from robot_app.sim.recorder import EpisodeBuffer

    buffer = EpisodeBuffer()
    full = {"t_s": 0.0, "q_rad": np.zeros(7), "dq_rad_s": np.zeros(7), "tip_world_m": np.zeros(3),
            "p_board_m": np.zeros(2), "v_board_m_s": np.zeros(2), "w_board_m": 0.0, "guide_board_m": np.zeros(2)}
    for k in range(3):
        buffer.append(**{**full, "t_s": 0.01 * k})
    buffer.append(t_s=0.03, q_rad=np.ones(7))  # interrupted after two of the eight appends
    arrays = buffer.arrays()
    assert len(buffer) == 3
    assert {len(a) for a in arrays.values()} == {3}
    np.testing.assert_array_equal(arrays["t_s"], [0.0, 0.01, 0.02])

    log = RunLog()
    for k in range(2):
        log.add(0.1 * k, 0, 1, np.zeros(7), np.zeros(7), tip_world=np.zeros(3), uvw=np.zeros(3))
    log.rows["t_s"].append(0.2)  # the next tick, interrupted after its first append
    log.rows["start"].append(0)
    assert len(log) == 2
    assert {len(a) for a in log.arrays().values()} == {2}
