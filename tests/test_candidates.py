"""Fits side by side: seeds, the reproduction score, the processes, and the kept candidate."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from numpy.testing import assert_array_almost_equal
from procs import alive, descendants, wait_gone

from robot_app.ds.candidates import CandidateFailed, candidate_seeds, reproduction_error, side_by_side
from robot_app.ds.config import ModelConfig, Preset, TrainConfig
from robot_app.ds.data import Trajectory
from robot_app.ds.metrics import dtw_distance
from robot_app.ds.train import train
from robot_app.errors import UserError
from strokes import synthetic_stroke

ROOT = Path(__file__).resolve().parents[1]


def tiny_preset(seed=0, candidates=1):
    return Preset(ModelConfig(width=16, n_width=16, blocks=1),
                  TrainConfig(warmup_iterations=60, iterations=120, min_iterations=0, lr=1e-2, energy_lr=1e-2, stride=5,
                              seed=seed, candidates=candidates, open_samples=50))


class LinearField:
    """x_dot = -rate (x - goal): a reproduction of a demo drawn from it is that demo."""

    def __init__(self, rate, goal):
        self.rate, self.goal = rate, np.asarray(goal, float)

    def batch_velocity(self, x):
        return -self.rate * (x - self.goal)


def exponential_demo(x0, rate, goal, dt_s=0.01, samples=301) -> Trajectory:
    t = dt_s * np.arange(samples)
    x = goal + (np.asarray(x0, float) - goal) * np.exp(-rate * t)[:, None]
    return Trajectory(t, x, -rate * (x - goal))


def test_candidate_seeds_never_overlap_between_user_seeds():
    seen = [s for seed in range(20) for s in candidate_seeds(seed, 3)]
    assert len(set(seen)) == len(seen) == 60
    assert candidate_seeds(4, 1) == [4] and candidate_seeds(0, 2) == [0, 1]


def test_reproduction_error_is_zero_for_the_demos_own_field_and_the_dtw_of_a_wrong_one():
    goal = np.array([1.0, -2.0])
    demos = [exponential_demo([30.0, 10.0], 2.0, goal), exponential_demo([-20.0, 25.0], 2.0, goal)]
    assert reproduction_error(LinearField(2.0, goal), demos) < 1e-3  # RK4 at 5 steps of 10 ms: exact to 1e-4 mm
    # A slower field: each reproduction is the same exponential at rate 1, known in closed form.
    slow = LinearField(1.0, goal)
    expected = np.mean([dtw_distance(goal + (d.x[0] - goal) * np.exp(-1.0 * d.t_s[::5])[:, None], d.x[::5])
                        for d in demos])
    assert reproduction_error(slow, demos) == pytest.approx(expected, rel=1e-4)
    assert expected > 10.0


def _square(x):
    return x * x


def _fail_on_two(x):
    if x == 2:
        raise ValueError(f"no good: {x}")
    return x


def _refuse_two(x):
    if x == 2:
        raise UserError("demo_002.npz: no good")
    return x


def _pid(_):
    return os.getpid()


def test_side_by_side_returns_in_order_from_other_processes():
    assert side_by_side(_square, [(k,) for k in range(4)]) == [0, 1, 4, 9]
    pids = side_by_side(_pid, [(k,) for k in range(3)])
    assert pids[0] == os.getpid() and len(set(pids)) == 3


def test_a_failing_candidate_is_reported_and_every_child_is_reaped():
    before = descendants(os.getpid())  # zombies included: they are listed until reaped
    with pytest.raises(CandidateFailed, match="ValueError: no good: 2"):
        side_by_side(_fail_on_two, [(1,), (2,), (3,)])
    assert descendants(os.getpid()) <= before  # none left, running or a zombie
    with pytest.raises(UserError, match="^demo_002.npz: no good$"):  # a user's error stays one line
        side_by_side(_refuse_two, [(1,), (2,)])


CHILD_SCRIPT = """
import os, sys, time
from robot_app.ds.candidates import side_by_side
def work(k):
    if k:
        print(os.getpid(), flush=True)
    time.sleep(60)
side_by_side(work, [(0,), (1,)])
"""


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_the_candidates_processes_end_with_their_parent(sig):
    proc = subprocess.Popen([sys.executable, "-c", CHILD_SCRIPT], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    child = int(proc.stdout.readline())
    assert alive(child)
    proc.send_signal(sig)
    proc.wait(timeout=10)
    assert wait_gone({child}, timeout_s=5) == set()


def test_training_keeps_the_candidate_that_reproduces_the_demos_best():
    demos = synthetic_stroke()
    model = train(demos, tiny_preset(seed=3, candidates=2), "mm", progress=False)
    cands = model.training["candidates"]
    assert [c["seed"] for c in cands] == candidate_seeds(3, 2) == [6, 7]
    kept = min(cands, key=lambda c: c["reproduction_dtw"])
    assert [c["kept"] for c in cands] == [c is kept for c in cands]
    assert model.training["train_config"]["seed"] == 3  # the user's seed, as given
    # The kept model is the single fit with its seed, computed in this process.
    single = train(demos, tiny_preset(seed=kept["seed"]), "mm", progress=False)
    for name, tensor in single.net.state_dict().items():
        torch.testing.assert_close(model.net.state_dict()[name], tensor, rtol=0, atol=0)
    assert kept["reproduction_dtw"] == pytest.approx(reproduction_error(single, demos), rel=1e-12)
    x = np.random.default_rng(0).uniform(-20, 20, (5, 2))
    assert_array_almost_equal(model.velocity(x), single.velocity(x), decimal=12)
