"""The paced teleop loop on the real simulator, driven by a scripted front end and a fake clock."""

import json

import numpy as np
import pytest
from sim_fixtures import default_calibration, kinematics

from robot_app.io.demos import DemoWriter, read_demo
from robot_app.sim.recorder import RecordConfig
from robot_app.teleop.core import Command, KeyEvent, PointerEvent
from robot_app.teleop.realtime import RealtimeConfig, TeleopSession

TICK_S = 0.01


class FakeClock:
    """A wall clock that only `sleep` (and `stall`) advance."""

    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now

    def sleep(self, dt):
        self.now += dt


class Script:
    """A front end that plays one list of events per tick, then quits."""

    def __init__(self, ticks, clock=None, stall_at=None):
        self.ticks, self.n, self.views, self.said = list(ticks), 0, [], []
        self.clock, self.stall_at = clock, stall_at

    def poll(self):
        if self.stall_at is not None and self.n == self.stall_at:
            self.clock.now += 0.5  # the machine froze for half a second
        events = self.ticks[self.n] if self.n < len(self.ticks) else [Command("quit")]
        self.n += 1
        if events == "interrupt":
            raise KeyboardInterrupt
        return events

    def show(self, view):
        self.views.append(view)


def _session(tmp_path, front_end, clock):
    from robot_app.robot.ik import solve_tip_ik
    from robot_app.sim.scene import Scene, SceneConfig

    cal, kin = default_calibration(), kinematics()
    q0 = solve_tip_ik(kin, cal.board.board_to_world([0.0, 0.0]), -cal.board.normal_world).q_rad
    scene = Scene(SceneConfig(board=cal.sim_board, pen_offset_m=cal.pen_offset_m))
    scene.reset(q0)
    scene.set_pen_board_collision(False)
    scene.set_compliant(True)
    config = RecordConfig()
    scene.grab_pen(config.hand_max_force_n)
    meta = {"schema": "robot_app.demos", "schema_version": 1, "sample_rate_hz": 100.0}
    writer = DemoWriter(tmp_path / "skill", meta)
    session = TeleopSession(scene, kin, cal.board, config, RealtimeConfig(), writer, lambda: {"source": "test"},
                            [front_end], clock=clock, sleep=clock.sleep, log=front_end.said.append)
    return scene, session


def _hold(key, seconds):
    n = int(round(seconds / TICK_S))
    return [[KeyEvent(key, "down")]] + [[]] * (n - 1) + [[KeyEvent(key, "up")]]


def test_a_held_key_moves_the_pen_at_the_teleop_speed_and_the_episode_is_saved(tmp_path):
    clock = FakeClock()
    script = [[KeyEvent("space", "tap")]] + _hold("right", 1.0) + [[]] * 30 + [[KeyEvent("space", "tap")]]
    fe = Script(script)
    scene, session = _session(tmp_path, fe, clock)
    with scene:
        result = session.run()
    assert result.realtime_factor == pytest.approx(1.0)
    assert result.overruns == 0
    assert [f.name for f in result.files] == ["demo_000.npz"]
    demo = read_demo(tmp_path / "skill" / "demo_000.npz", 100.0)
    du = demo["p_board_m"][-1, 0] - demo["p_board_m"][0, 0]
    assert du == pytest.approx(0.08, rel=0.02)  # 1.0 s at 0.08 m/s, measured at the robot's pen
    assert abs(demo["p_board_m"][-1, 1] - demo["p_board_m"][0, 1]) < 1e-3
    assert len(demo["t_s"]) == len(script) - 1  # one sample per tick from start to stop
    assert any(v.recording and len(v.ink_board_m) > 50 for v in fe.views)  # the front end saw the ink grow
    assert fe.said[-1].startswith("saved demo_000.npz")


def test_episodes_that_do_not_move_or_are_short_are_not_saved(tmp_path):
    clock = FakeClock()
    script = ([[Command("start")]] + [[]] * 100 + [[Command("stop")]] +  # 1 s, no motion
              [[Command("start")]] + _hold("up", 0.2) + [[Command("stop")]] +  # 0.2 s
              [[Command("start")]] + _hold("up", 0.5) + [[Command("discard")]])
    fe = Script(script)
    scene, session = _session(tmp_path, fe, clock)
    with scene:
        result = session.run()
    assert result.files == []
    assert not list((tmp_path / "skill").glob("*.npz"))
    notes = [s for s in fe.said if s.startswith(("not saved", "discarded"))]
    assert "moved only" in notes[0] and "too short" in notes[1] and notes[2] == "discarded the episode"


def test_quit_during_an_episode_keeps_it_as_a_partial(tmp_path):
    clock = FakeClock()
    fe = Script([[Command("start")]] + _hold("left", 0.5) + [[Command("quit")]])
    scene, session = _session(tmp_path, fe, clock)
    with scene:
        result = session.run()
    assert [f.name for f in result.files] == ["demo_000_partial.npz"]
    meta = json.loads((tmp_path / "skill" / "meta.json").read_text())
    assert meta["episodes"][0]["partial"] is True


def test_ctrl_c_keeps_the_episode_in_progress_and_propagates(tmp_path):
    clock = FakeClock()
    fe = Script([[Command("start")]] + _hold("down", 0.4) + ["interrupt"])
    scene, session = _session(tmp_path, fe, clock)
    with scene, pytest.raises(KeyboardInterrupt):
        session.run()
    demo = read_demo(tmp_path / "skill" / "demo_000_partial.npz", 100.0)
    assert demo["p_board_m"][-1, 1] < -0.025


def test_a_stall_drops_the_backlog_instead_of_racing_to_catch_up(tmp_path):
    clock = FakeClock()
    fe = Script([[]] * 60, clock=clock, stall_at=20)
    scene, session = _session(tmp_path, fe, clock)
    with scene:
        result = session.run()
    assert result.overruns == 1
    ticks = np.diff(result.trace["epoch_s"])
    assert len(ticks) == 60  # every tick ran once; no burst of extra ticks after the stall
    assert result.sim_s == pytest.approx(0.61)
    assert result.wall_s == pytest.approx(0.61 + 0.5, abs=0.011)


def _stroke_ticks(points_m, speed_m_s, burst_ticks=5, t0_s=7000.0):
    """Pointer events along a polyline (every 8 ms, stamped on a front-end clock), delivered in bursts."""
    points_m = np.asarray(points_m, dtype=float)
    s_at = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points_m, axis=0), axis=1))])
    t = np.union1d(np.arange(0.0, s_at[-1] / speed_m_s, 0.008), s_at / speed_m_s)
    p = np.column_stack([np.interp(t * speed_m_s, s_at, points_m[:, i]) for i in range(2)])
    kinds = ["down"] + ["move"] * (len(t) - 2) + ["up"]
    events = [PointerEvent(k, tuple(q), t_s=t0_s + ti) for k, q, ti in zip(kinds, p, t)]
    ticks = [[] for _ in range(int(t[-1] / TICK_S) + burst_ticks + 1)]
    for ev, ti in zip(events, t):
        ticks[(int(ti / TICK_S) // burst_ticks + 1) * burst_ticks].append(ev)
    return ticks, p


def test_a_fast_stroke_away_from_the_pen_is_recorded_from_its_down_point_along_its_path(tmp_path):
    clock = FakeClock()
    w = [(0.12, 0.08), (0.08, -0.04), (0.04, 0.06), (0.0, -0.04), (-0.04, 0.08)]  # starts 144 mm from the pen
    ticks, drawn = _stroke_ticks(w, 0.6)
    fe = Script(ticks + [[]] * 250)
    scene, session = _session(tmp_path, fe, clock)
    with scene:
        session.run()
    demo = read_demo(tmp_path / "skill" / "demo_000.npz", 100.0)
    p = demo["p_board_m"]
    assert np.linalg.norm(p[0] - drawn[0]) < 3e-3  # the approach was not recorded
    assert np.linalg.norm(p[-1] - drawn[-1]) < 3e-3
    from robot_app.geometry import point_to_polyline_distance

    assert point_to_polyline_distance(p, drawn).max() < 3e-3
    assert point_to_polyline_distance(drawn, p).max() < 3e-3
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / TICK_S
    assert np.percentile(speed, 95) < 0.3 * 1.05  # drawn at the cap, 0.3 m/s, not at 0.6 (the arm swings at corners)
    meta = json.loads((tmp_path / "skill" / "meta.json").read_text())
    assert meta["episodes"][0]["source"] == "mouse" and meta["episodes"][0]["take"]["at_cap_fraction"] > 0.5
    assert "warning: at the speed cap" in fe.said[-1] and fe.said[-1].startswith("saved demo_000.npz: ")
    assert [f.name for f in session.result.files] == ["demo_000.npz"]


def test_a_click_records_nothing_and_keys_are_recorded_as_keyboard(tmp_path):
    clock = FakeClock()
    click = [[PointerEvent("down", (0.1, 0.05), t_s=1.0)], [], [PointerEvent("up", (0.101, 0.05), t_s=1.05)]]
    fe = Script(click + [[]] * 80 + [[KeyEvent("space", "tap")]] + _hold("up", 0.5) + [[KeyEvent("space", "tap")]])
    scene, session = _session(tmp_path, fe, clock)
    with scene:
        result = session.run()
    assert [f.name for f in result.files] == ["demo_000.npz"]
    assert any(s.startswith("not saved: the pen moved only") for s in fe.said)
    meta = json.loads((tmp_path / "skill" / "meta.json").read_text())
    assert meta["episodes"][0]["source"] == "keyboard"


def test_redo_deletes_the_last_saved_demo_on_disk_and_the_next_stroke_is_the_new_take(tmp_path):
    clock = FakeClock()
    first, _ = _stroke_ticks([(-0.1, 0.0), (-0.1, 0.05)], 0.1)
    second, _ = _stroke_ticks([(0.1, 0.0), (0.1, 0.05)], 0.1, t0_s=8000.0)
    again, drawn = _stroke_ticks([(0.1, -0.05), (0.05, -0.05)], 0.1, t0_s=9000.0)
    fe = Script(first + [[]] * 100 + second + [[]] * 100 + [[KeyEvent("r", "tap")]] + again + [[]] * 100)
    scene, session = _session(tmp_path, fe, clock)
    with scene:
        result = session.run()
    folder = tmp_path / "skill"
    assert sorted(p.name for p in folder.glob("demo_*.npz")) == ["demo_000.npz", "demo_002.npz"]
    assert [f.name for f in result.files] == ["demo_000.npz", "demo_002.npz"]
    meta = json.loads((folder / "meta.json").read_text())
    assert [e["file"] for e in meta["episodes"]] == ["demo_000.npz", "demo_002.npz"]
    assert "redo: deleted demo_001.npz; record it again" in fe.said
    p = read_demo(folder / "demo_002.npz", 100.0)["p_board_m"]
    assert np.linalg.norm(p[0] - drawn[0]) < 3e-3 and np.linalg.norm(p[-1] - drawn[-1]) < 3e-3
