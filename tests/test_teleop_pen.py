"""Pen up / pen down in the pure core, on synthetic timestamped pointer streams.

Each test plays a stroke (points with the front end's own time stamps, delivered in bursts
as a loaded machine delivers them) through `teleop_step` and checks what would be recorded:
the hand at every tick in which the core samples.
"""

from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from robot_app.geometry import point_to_polyline_distance
from robot_app.teleop import core
from robot_app.teleop.core import Command, KeyEvent, PointerEvent, TeleopConfig, TeleopState, teleop_step

DT = 0.01
CAP = 0.3
CFG = TeleopConfig((0.5, 0.4), draw_speed_m_s=CAP)
T0 = 5000.0  # the front end's clock at the pointer down: unrelated to the core's, s


def _stroke(points_m, speed_m_s, t0_s=T0):
    """Pointer events along a polyline at a constant speed, every 8 ms and at the corners: (events, times, points)."""
    points_m = np.asarray(points_m, dtype=float)
    seg = np.linalg.norm(np.diff(points_m, axis=0), axis=1)
    s_at = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.union1d(np.arange(0.0, s_at[-1] / speed_m_s, 0.008), s_at / speed_m_s)  # the corners too
    p = np.column_stack([np.interp(t * speed_m_s, s_at, points_m[:, i]) for i in range(2)])
    kinds = ["down"] + ["move"] * (len(t) - 2) + ["up"]
    events = [PointerEvent(k, tuple(q), t_s=t0_s + ti) for k, q, ti in zip(kinds, p, t)]
    return events, t0_s + t, p


def _play(deliveries, n_ticks, state=None, config=CFG, pen=None):
    """Run `n_ticks`; `deliveries` maps tick -> events. Returns (samples (K, 2), per-tick states, actions)."""
    state = state or TeleopState(hand_board_m=np.zeros(2))
    samples, states, actions = [], [], []
    for k in range(n_ticks):
        state, acts = teleop_step(state, deliveries.get(k, []), DT, config, pen)
        actions.extend((k, a) for a in acts)
        states.append(state)
        if state.sampling:
            samples.append(state.hand_board_m.copy())
    return np.array(samples).reshape(-1, 2), states, actions


def _in_bursts(events, every_ticks, first_tick=0):
    """Deliver the events in bursts every `every_ticks` ticks, each burst what happened since the last (by stamp)."""
    out = {}
    for ev in events:
        tick = first_tick + int(np.ceil((ev.t_s - events[0].t_s) / (DT * every_ticks))) * every_ticks
        out.setdefault(tick, []).append(ev)
    return out


def _path_param(samples, points):
    """Arc length along the polyline of each sample's nearest point (to check that the path is followed in order)."""
    seg = np.diff(points, axis=0)
    s0 = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
    out = []
    for q in samples:
        f = np.clip(np.einsum("md,md->m", q - points[:-1], seg) / np.maximum(np.einsum("md,md->m", seg, seg), 1e-30),
                    0, 1)
        d = np.linalg.norm(points[:-1] + f[:, None] * seg - q, axis=1)
        i = int(np.argmin(d))
        out.append(s0[i] + f[i] * np.linalg.norm(seg[i]))
    return np.array(out)


def test_pointer_down_places_the_pen_without_recording_and_the_take_starts_there():
    far = (0.15, 0.05)  # 158 mm from where the pen rests
    events, _, p = _stroke([far, (0.05, 0.1)], 0.1)
    samples, states, actions = _play({0: events[:1], 30: events[1:]}, 300)
    assert actions[0] == (0, "start")  # pen on paper: the pointer down starts the episode ...
    assert_allclose(samples[0], far, atol=1e-12)  # ... whose first sample is the down point
    placing = [s for s in states if s.recording and s.placing]
    assert len(placing) >= int(0.158 / core.PLACE_SPEED_M_S / DT)  # the trip there took that long, unrecorded
    assert_allclose(samples[-1], p[-1], atol=1e-12)
    assert [a for _, a in actions] == ["start", "stop"]  # pointer up ended and saved it


@pytest.mark.parametrize("burst_ticks", [1, 7, 23])  # delivered every tick, or in bursts of 70 / 230 ms
def test_below_the_cap_the_recording_has_the_drawings_timing(burst_ticks):
    corners = [(-0.1, 0.0), (0.0, 0.08), (0.05, -0.05), (0.12, 0.03)]
    events, t, p = _stroke(corners, 0.2)
    samples, _, actions = _play(_in_bursts(events, burst_ticks), 400)
    # sample k is the drawing at its time t0 + k dt, however the events were bunched up
    k = np.arange(len(samples))
    inside = k * DT <= t[-1] - t[0]
    want = np.column_stack([np.interp(t[0] + k[inside] * DT, t, p[:, i]) for i in range(2)])
    assert_allclose(samples[inside], want, atol=1e-9)
    assert_allclose(samples[~inside], np.broadcast_to(p[-1], (np.sum(~inside), 2)), atol=1e-12)  # settling at the end
    assert [a for _, a in actions] == ["start", "stop"]


def test_above_the_cap_every_point_is_drawn_in_order_at_the_cap_and_the_rest_keeps_its_timing():
    # a W at 0.6 m/s (twice the cap), all delivered at once, then a slow tail at 0.1 m/s
    w = np.array([(-0.15, 0.1), (-0.1, -0.05), (-0.05, 0.08), (0.0, -0.05), (0.05, 0.1)])
    fast, t_fast, p_fast = _stroke(w, 0.6)
    slow, t_slow, p_slow = _stroke([w[-1], (0.1, 0.05)], 0.1, t0_s=t_fast[-1])
    events = fast[:-1] + [replace(fast[-1], kind="move")] + slow[1:]  # one stroke: the pointer goes on slowly after the W
    samples, states, actions = _play({0: events}, 600)
    speeds = np.linalg.norm(np.diff(samples, axis=0), axis=1) / DT
    assert speeds.max() <= CAP * (1 + 1e-9)
    w_length_m = np.linalg.norm(np.diff(w, axis=0), axis=1).sum()
    assert np.mean(speeds[: int(0.9 * w_length_m / CAP / DT)] > 0.99 * CAP) > 0.9  # the W went at the cap
    path = np.vstack([p_fast, p_slow[1:]])
    assert point_to_polyline_distance(samples, path).max() < 1e-9  # on the drawn path
    assert point_to_polyline_distance(path, samples).max() <= CAP * DT  # no drawn point skipped (one tick's step)
    along_m = _path_param(samples, path)
    assert np.all(np.diff(along_m) >= -1e-9)  # in order
    passed = np.array([v for st in states for v in st.via_board_m])
    for corner in w[1:]:  # every corner reached in the tick it was passed (the hand is moved through it), none cut
        assert np.linalg.norm(passed - corner, axis=1).min() < 1e-12
    # after the W, the slow tail is replayed at its own pace (0.1 m/s), shifted by the time the cap cost
    tail = samples[along_m > w_length_m + CAP * DT]
    tail_speed = np.linalg.norm(np.diff(tail, axis=0), axis=1) / DT
    moving = tail_speed > 1e-6
    assert_allclose(np.median(tail_speed[moving]), 0.1, rtol=0.01)
    assert_allclose(samples[-1], p_slow[-1], atol=1e-12)
    assert [a for _, a in actions] == ["start", "stop"]


def test_the_episode_ends_only_when_the_queue_is_drawn():
    events, _, p = _stroke([(0.0, 0.0), (0.2, 0.0)], 1.0)  # 20 cm flick in 0.2 s: 0.67 s at the cap
    samples, states, actions = _play({0: events}, 200)
    stop_tick = [k for k, a in actions if a == "stop"][0]
    assert stop_tick * DT >= 0.2 / CAP
    assert_allclose(samples[-1], p[-1], atol=1e-12)


def test_a_click_records_nothing_worth_saving():
    events = [PointerEvent("down", (0.1, 0.1), t_s=T0), PointerEvent("move", (0.102, 0.101), t_s=T0 + 0.05),
              PointerEvent("up", (0.103, 0.1), t_s=T0 + 0.1)]
    samples, _, actions = _play({0: events[:1], 5: events[1:]}, 200)
    assert [a for _, a in actions] == ["start", "stop"]
    t = np.arange(len(samples)) * DT
    assert "moved only" in core.episode_problem(t, samples)  # <= 5 mm: not saved


def test_placing_and_the_end_wait_for_the_measured_pen():
    events, _, p = _stroke([(0.1, 0.0), (0.15, 0.0)], 0.1)
    lagging = np.array([0.0, 0.0])  # a pen that never arrives: the wait gives up after SETTLE_MAX_S
    _, states, actions = _play({0: events}, 200, pen=lagging)
    placing_ticks = sum(1 for s in states if s.placing)
    travel_s = 0.1 / core.PLACE_SPEED_M_S
    assert placing_ticks == pytest.approx(round((travel_s + core.SETTLE_MAX_S) / DT), abs=1)  # the wait starts on arrival
    _, states, _ = _play({0: events}, 200, pen=None)
    assert sum(1 for s in states if s.placing) == pytest.approx(max(core.PATH_BUFFER_S, 0.1 / core.PLACE_SPEED_M_S) / DT,
                                                                abs=1)


def test_late_points_are_caught_up_at_the_cap_and_a_long_pause_is_shortened():
    down = PointerEvent("down", (0.0, 0.0), t_s=T0)
    late = [PointerEvent("move", (0.001 * i, 0.0), t_s=T0 + 0.01 * i) for i in range(1, 61)]  # 0.1 m/s
    samples, _, _ = _play({0: [down], 40: late}, 120)  # the moves arrive 0.3 s after the replay began
    speeds = np.linalg.norm(np.diff(samples, axis=0), axis=1) / DT
    assert speeds.max() <= CAP * (1 + 1e-9)
    assert_allclose(samples[-1], (0.06, 0.0), atol=1e-12)
    pause = [PointerEvent("move", (0.01, 0.0), t_s=T0 + 0.1), PointerEvent("move", (0.02, 0.0), t_s=T0 + 1000.0),
             PointerEvent("up", (0.02, 0.0), t_s=T0 + 1000.1)]
    _, states, actions = _play({0: [down] + pause}, int((core.MAX_PAUSE_S + 1.5) / DT))
    assert "stop" in [a for _, a in actions]  # the 1000 s pause was replayed as MAX_PAUSE_S


def test_strokes_drawn_faster_than_the_robot_are_queued_one_take_each():
    a, _, pa = _stroke([(-0.1, 0.0), (-0.1, 0.1)], 0.5)
    b, _, pb = _stroke([(0.1, 0.0), (0.1, -0.1)], 0.5, t0_s=T0 + 0.3)
    samples, states, actions = _play({0: a + b}, 400)
    assert [x for _, x in actions] == ["start", "stop", "start", "stop"]
    assert_allclose(samples[0], pa[0], atol=1e-12)
    assert np.linalg.norm(samples - pb[0], axis=1).min() < 1e-12
    # nothing recorded between the takes: the samples jump from a's end to b's start
    gaps = np.linalg.norm(np.diff(samples, axis=0), axis=1)
    assert gaps.max() > 0.1 and np.sum(gaps > CAP * DT + 1e-9) == 1


def test_start_stop_framing_without_stroke_per_episode():
    cfg = replace(CFG, stroke_per_episode=False)
    events, _, p = _stroke([(0.1, 0.05), (0.15, 0.0)], 0.2)
    # a stroke while idle moves the pen but records nothing
    _, states, actions = _play({0: events}, 150, config=cfg)
    assert actions == [] and not any(s.recording for s in states)
    assert_allclose(states[-1].hand_board_m, p[-1], atol=1e-12)
    # Start, then a stroke: the resting samples are dropped (rewind) and the take starts at the down point;
    # Stop, given while the queue is still being drawn, waits for it
    events, _, p = _stroke([(-0.1, -0.05), (0.1, -0.05)], 0.6)
    samples, states, actions = _play({0: [Command("start")], 20: events, 21: [Command("stop")]}, 300, config=cfg)
    assert [a for _, a in actions] == ["start", "rewind", "stop"]
    first_sampled_after_rewind = [s for s in states[21:] if s.sampling][0]
    assert_allclose(first_sampled_after_rewind.hand_board_m, p[0], atol=1e-12)
    assert_allclose(samples[-1], p[-1], atol=1e-12)


def test_keys_move_the_pen_when_no_stroke_is_drawn_and_a_stroke_after_key_motion_draws_its_approach():
    cfg = replace(CFG, stroke_per_episode=False)
    hold = {0: [Command("start"), KeyEvent("right", "down")], 50: [KeyEvent("right", "up")]}
    events, _, p = _stroke([(0.1, 0.1), (0.12, 0.1)], 0.1)
    samples, states, actions = _play({**hold, 60: events, 120: [Command("stop")]}, 300, config=cfg)
    assert [a for _, a in actions] == ["start", "stop"]  # no rewind: the pen had moved, the take stays continuous
    steps = np.linalg.norm(np.diff(samples, axis=0), axis=1)
    assert steps.max() <= CAP * DT + 1e-9  # the approach was drawn at the cap, not jumped
    assert states[119].inputs == frozenset({"keyboard", "pointer"})


def test_discard_and_redo_drop_the_queue_and_ignore_the_rest_of_the_stroke():
    events, _, p = _stroke([(0.0, 0.0), (0.2, 0.0)], 0.6)
    _, states, actions = _play({0: events[:5], 12: [Command("discard")], 13: events[5:]}, 200)
    assert [a for _, a in actions] == ["start", "discard"]
    assert states[-1].strokes == () and not states[-1].recording and not states[-1].ignore_pointer
    _, states, actions = _play({0: events[:5], 12: [KeyEvent("r", "tap")], 13: events[5:]}, 200)
    assert [a for _, a in actions] == ["start", "discard", "redo"]
    assert states[-1].strokes == ()


def test_the_path_queue_is_bounded_and_counts_what_it_drops(monkeypatch):
    monkeypatch.setattr(core, "MAX_PATH_POINTS", 100)
    events, _, _ = _stroke([(-0.2, 0.0), (0.2, 0.0)], 0.2)  # 250 samples, 8 ms apart
    _, states, _ = _play({0: events}, 1)
    assert len(states[-1].strokes[0].points) == 100
    assert states[-1].dropped == len(events) - 1 - 100


def test_take_feedback_against_hand_computed_numbers():
    t = np.arange(201) * 0.01  # 2 s
    u = np.concatenate([np.zeros(60), np.linspace(0, 0.42, 141)])  # 0.6 s still, then 0.3 m/s (the cap)
    fb = core.take_feedback(t, np.column_stack([u, np.zeros_like(u)]), cap_m_s=0.3)
    assert fb["duration_s"] == pytest.approx(2.0)
    assert fb["path_length_m"] == pytest.approx(0.42)
    assert fb["peak_speed_m_s"] == pytest.approx(0.3)
    assert fb["still_fraction"] == pytest.approx(0.60 / 2.0, abs=0.006)
    assert fb["at_cap_fraction"] == pytest.approx(1.40 / 2.0, abs=0.006)
    assert len(fb["warnings"]) == 2 and "still 30%" in fb["warnings"][0] and "cap" in fb["warnings"][1]
    line = core.feedback_line(fb)
    assert line.startswith("2.0 s, 420 mm, peak 0.30 m/s; warning: stood still 30%")
