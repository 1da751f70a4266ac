"""Training on a small synthetic stroke, reproduction, certificate, files and bad inputs."""

import numpy as np
import pytest
import torch

from robot_app.ds import load_model
from robot_app.ds.config import ModelConfig, Preset, TrainConfig
from robot_app.ds.data import Trajectory
from robot_app.ds.metrics import evaluate, summarise
from robot_app.ds.model import LyapunovDS
from robot_app.ds.rollout import reproduce
from robot_app.ds.stability import certify
from robot_app.ds.train import train
from robot_app.errors import UserError
from strokes import STROKE_MM, synthetic_stroke

UNITS = "mm"


def small_preset(seed=0, dynamics_optimizer="adamw"):
    # AdamW at lr 1e-2 throughout, as these tests were set up (with L-BFGS in phase 2 this small net
    # brings 95.7 % of the certificate's random starts home within its horizon, not 100 %).
    return Preset(ModelConfig(width=16, n_width=32),
                  TrainConfig(warmup_iterations=300, iterations=600, lr=1e-2, energy_lr=1e-2, stride=5, seed=seed,
                              dynamics_optimizer=dynamics_optimizer))


@pytest.fixture(scope="module")
def trained():
    demos = synthetic_stroke()
    return demos, train(demos, small_preset(), UNITS, progress=False)


def test_training_reproduces_the_stroke_and_converges(trained):
    demos, model = trained
    assert np.allclose(model.goal, [5.0, -3.0], atol=1e-9)
    reproductions = reproduce(model, demos)
    s = summarise(evaluate(model, demos, reproductions))
    peak_speed = max(np.linalg.norm(d.x_dot, axis=1).max() for d in demos)
    # Swept area per demo below 1 % of the stroke's square; velocity error below 10 % of peak.
    assert s["sea"] < 0.01 * STROKE_MM**2
    assert s["vrmse_demo"] < 0.1 * peak_speed
    assert s["final_dist"] < 1.0


def test_certificate_on_trained_model(trained):
    demos, model = trained
    cert = certify(model, demos, seed=0)
    assert cert["vdot_nonnegative"] == 0 and cert["v_nonpositive"] == 0
    assert cert["det_sign_changes"] == 0 and cert["det_min"] > 0
    assert cert["converged_fraction"] == 1.0
    assert cert["passed"]
    # The analytic V_dot agrees with a central difference of V along the field.
    x = np.random.default_rng(1).uniform(cert["box_lo"], cert["box_hi"], (50, 2))
    h = 1e-4
    f = model.velocity(x)
    fd = (model.energy(x + h * f) - model.energy(x - h * f)) / (2 * h)
    np.testing.assert_allclose(model.energy_rate(x), fd, rtol=1e-5, atol=1e-10)


@pytest.mark.parametrize("dynamics_optimizer", ["adamw", "lbfgs"])
def test_training_is_deterministic_for_a_seed(dynamics_optimizer):
    demos = synthetic_stroke(n_demos=1, k=100)
    preset = small_preset(dynamics_optimizer=dynamics_optimizer)
    preset.train.iterations = preset.train.warmup_iterations = 30
    a = train(demos, preset, UNITS, progress=False)
    b = train(demos, preset, UNITS, progress=False)
    x = demos[0].x
    assert np.array_equal(a.velocity(x), b.velocity(x))
    preset.train.seed = 1
    c = train(demos, preset, UNITS, progress=False)
    assert not np.array_equal(a.velocity(x), c.velocity(x))


def test_save_load_round_trip(trained, tmp_path):
    demos, model = trained
    model.certificate = {"passed": True}
    path = tmp_path / "m.pt"
    model.save(path)
    raw = torch.load(path, weights_only=True)
    assert raw["method"] == "lyapunov" and raw["units"] == UNITS
    for loaded in (LyapunovDS.load(path), load_model(path)):
        x = demos[0].x[::10]
        np.testing.assert_array_equal(loaded.velocity(x), model.velocity(x))
        assert loaded.certificate["passed"] is True and len(loaded.certificate["digest"]) == 64  # sealed on save
        assert loaded.training["phases"] == model.training["phases"]


def test_bad_states_and_files_give_one_line_errors(trained, tmp_path):
    _, model = trained
    with pytest.raises(UserError, match=r"expects \(N, 2\)"):
        model.velocity(np.zeros((4, 3)))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model at all")
    for path, pattern in ((junk, "not a readable model file"), (tmp_path / "missing.pt", "no such model file")):
        with pytest.raises(UserError, match=pattern) as e:
            load_model(path)
        assert str(path) in str(e.value) and "\n" not in str(e.value)
    other = tmp_path / "dict.pt"
    torch.save({"hello": torch.zeros(2)}, other)
    with pytest.raises(UserError, match="no 'method'"):
        load_model(other)


def test_bad_trajectories_are_rejected():
    t = np.linspace(0, 1, 10)
    with pytest.raises(UserError, match="NaN"):
        Trajectory(t, np.full((10, 2), np.nan), np.zeros((10, 2)))
    with pytest.raises(UserError, match="disagree"):
        Trajectory(t, np.zeros((10, 2)), np.zeros((9, 2)))
    with pytest.raises(UserError, match="increasing"):
        Trajectory(t[::-1], np.zeros((10, 2)), np.zeros((10, 2)))
    with pytest.raises(UserError, match="no demonstrations"):
        train([], small_preset(), UNITS, progress=False)


def test_rollout_loss_matches_an_independent_rk4():
    """YRollout's windows against rollout.rk4_step in NumPy on the same y-space field."""
    from robot_app.ds.model import LyapunovNet
    from robot_app.ds.rollout import rk4_step
    from robot_app.ds.train import YRollout, fit_normalisation

    demos = synthetic_stroke(n_demos=2, k=60)
    torch.manual_seed(0)
    net = LyapunovNet(ModelConfig(width=8, n_width=16)).double()
    norm = fit_normalisation(demos)
    tc = TrainConfig(stride=5, rollout_steps=3)
    with torch.no_grad():
        got = float(YRollout(net, demos, norm, tc, torch.float64).loss(net))

        def field(y):
            return net.y_dot(torch.tensor(y)).numpy()

        errors = []
        for tr in demos:
            y = net.transform(torch.tensor((tr.x - norm.goal) / norm.scale), jacobian=False)[0].numpy()
            dt, span = tc.stride * tr.dt_s, tc.stride * tc.rollout_steps
            for k0 in range(0, len(y) - span, tc.stride):
                state, err = y[k0:k0 + 1], 0.0
                for h in range(1, tc.rollout_steps + 1):
                    state = rk4_step(field, state, dt)
                    err += np.sum((state[0] - y[k0 + h * tc.stride]) ** 2)
                errors.append(err / tc.rollout_steps / (dt * tc.rollout_steps) ** 2)
    assert got == pytest.approx(np.mean(errors), rel=1e-12)



def test_reproduction_error_matches_the_x_space_reproduction_mapped_through_g():
    """YReproduction (RK4 of y_dot in y) against the model's own x-space rollout (x_dot = J^-1 y_dot), then g."""
    from robot_app.ds.model import LyapunovNet
    from robot_app.ds.rollout import reproduce
    from robot_app.ds.train import YReproduction, fit_normalisation

    demos = synthetic_stroke(n_demos=3, k=200)
    torch.manual_seed(0)
    net = LyapunovNet(ModelConfig(width=8, n_width=16)).double()
    norm = fit_normalisation(demos)
    model = LyapunovDS(net, norm.goal, norm.scale, UNITS)
    stride = 2
    got = YReproduction(net, demos, norm, stride, torch.float64).error(net)
    distances = []
    for tr, xs in zip(demos, reproduce(model, demos)):
        y_repro, y_demo = (model.transform(p[::stride]) for p in (xs, tr.x))
        distances.append(np.linalg.norm(y_repro - y_demo, axis=1)[1:])
    expected = np.mean(np.concatenate(distances))
    assert expected > 0.05  # an untrained field: far from the demos, so the check is not trivially 0 = 0
    assert got == pytest.approx(expected, rel=1e-3)


def test_selection_by_reproduction_keeps_the_best_reproducing_state(tmp_path):
    """With select_by=reproduction the dynamics phase's validation column is that error, and the model its minimum."""
    import csv

    from robot_app.ds.train import MIN_IMPROVEMENT, YReproduction, fit_normalisation

    demos = synthetic_stroke()
    preset = small_preset()
    preset.train.select_by = "reproduction"
    model = train(demos, preset, UNITS, log_path=tmp_path / "log.csv", progress=False)
    with open(tmp_path / "log.csv") as f:
        logged = {int(row["iteration"]): float(row["val_loss"]) for row in csv.DictReader(f) if row["phase"] == "dynamics"}
    final = YReproduction(model.net, demos, fit_normalisation(demos), preset.train.stride, torch.float64).error(model.net)
    # The kept state is the one logged at best_iteration: the last that improved on the best by
    # MIN_IMPROVEMENT, so within that fraction of the smallest error logged.
    best_iteration = model.training["phases"]["dynamics"]["best_iteration"]
    assert final == pytest.approx(logged[best_iteration], rel=1e-4)
    assert min(logged.values()) >= (1 - MIN_IMPROVEMENT) * final
    assert final < 0.5 * logged[min(logged)]


def test_demo_disagreement_is_the_distance_to_the_nearest_other_demo():
    from robot_app.ds.train import Normalisation, demo_disagreement

    t = np.linspace(0, 1, 11)
    a = np.stack([t, np.zeros_like(t)], axis=1)
    b = np.stack([t, 0.2 * t], axis=1)  # parts from a linearly
    demos = [Trajectory(t, a, np.gradient(a, t, axis=0)), Trajectory(t, b, np.gradient(b, t, axis=0))]
    norm = Normalisation(np.zeros(2), np.ones(2))
    d = demo_disagreement(demos, norm, stride=5)
    # samples 0, 5, 10 of each demo; the nearest point of the other demo, by brute force
    for k, (own, other) in enumerate([(a, b)] * 3 + [(b, a)] * 3):
        p = own[(k % 3) * 5]
        assert d[k] == pytest.approx(np.min(np.linalg.norm(other - p, axis=1)), rel=1e-12)
    assert d[0] == 0 and d[2] > d[1] > 0
    assert np.all(demo_disagreement(demos[:1], norm, stride=5) == 0)


def test_focus_copies_go_where_the_demos_disagree():
    from robot_app.ds.train import Samples, tube_samples

    n = 200
    data = Samples(torch.zeros((n, 2), dtype=torch.float64), torch.zeros((n, 2), dtype=torch.float64),
                   torch.arange(n, dtype=torch.float64))  # s marks which sample a copy came from
    spread = np.zeros(n)
    spread[150:] = 1.0  # only the last quarter disagrees
    plain = tube_samples(data, TrainConfig(tube_copies=1, tube_focus_copies=0), spread)
    focused = tube_samples(data, TrainConfig(tube_copies=1, tube_focus_copies=2), spread)
    assert len(plain.x) == n and len(focused.x) == 3 * n
    assert torch.equal(plain.x, focused.x[:n])  # the plain copies are unchanged by the focus
    assert torch.all(focused.s[n:] >= 150)
    # the pull back onto the demo holds for every scattered sample
    assert torch.allclose(focused.v, -TrainConfig().tube_gain * focused.x)


def test_open_space_samples_keep_clear_of_the_demos_and_head_for_the_goal():
    from robot_app.ds.train import Samples, open_space_samples

    t = torch.linspace(-1, 1, 201, dtype=torch.float64)
    demo = Samples(torch.stack([t, torch.zeros_like(t)], dim=1), torch.zeros((201, 2), dtype=torch.float64), t)
    tc = TrainConfig(open_samples=500, open_clearance=0.3, open_rate=0.7, seed=4)
    open_set = open_space_samples(tc, demo, torch.float64)
    assert len(open_set.x) == 500
    # brute-force distance to the demo samples: none closer than the clearance, all in the box
    gap = torch.cdist(open_set.x, demo.x).min(dim=1).values
    assert float(gap.min()) >= 0.3 and float(open_set.x.abs().max()) <= tc.open_extent
    assert torch.allclose(open_set.v, -0.7 * open_set.x)
    # spread over the open box: both sides of the demo, every quadrant
    quadrants = {(bool(a > 0), bool(b > 0)) for a, b in open_set.x}
    assert len(quadrants) == 4
    assert torch.equal(open_space_samples(tc, demo, torch.float64).x, open_set.x)  # seeded


def test_open_space_samples_turn_the_field_off_the_demos_towards_the_goal():
    """Held-out points of the open space: the field heads for the goal there only with the samples."""
    from robot_app.ds.train import fit_normalisation, open_space_samples, split_samples

    demos = synthetic_stroke()
    norm = fit_normalisation(demos)
    demo_samples, _ = split_samples(demos, norm, stride=5)
    probe_n = open_space_samples(TrainConfig(open_samples=200, seed=9), demo_samples, torch.float64).x.numpy()
    x = probe_n * norm.scale + norm.goal  # mm
    mean_cosine = {}
    for n in (0, 300):
        preset = small_preset()
        preset.train.open_samples = n
        v = train(demos, preset, UNITS, progress=False).velocity(x)
        to_goal = norm.goal - x
        cosine = np.sum(v * to_goal, axis=1) / (np.linalg.norm(v, axis=1) * np.linalg.norm(to_goal, axis=1))
        mean_cosine[n] = float(np.mean(cosine))
    assert mean_cosine[300] > 0.9
    assert mean_cosine[300] - mean_cosine[0] > 0.15
