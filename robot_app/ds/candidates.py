"""Several fits from different seeds side by side, and the one that reproduces the demonstrations best.

What a fit scores depends on its seed (the initial weights, the funnel's and the open space's
samples) more than on any setting of the training: on LASA, 30 shapes x 6 seeds of the default
with one fit each, the swept error area of single seeds ranged up to 9x the shape's median
(Snake 98-1034 mm^2, GShape 167-420), while most shapes varied by a few percent. The velocity
loss does not see it (a fit that reproduces a demo badly can fit its velocities well), the
reproductions do. So `robot_app.ds.train.train` fits ``candidates`` models with the seeds of
`candidate_seeds`, each in its own process at the same time (`side_by_side`: the cores a
single-threaded fit leaves idle), and keeps the one with the least `reproduction_error`.

Only the demonstrations are used: each candidate's reproductions start at the demos' first
points, as a user's executions from those starts would.
"""

import os
import pickle
import signal

import numpy as np

from robot_app.ds.metrics import dtw_distance
from robot_app.ds.rollout import reproduce
from robot_app.errors import UserError

SCORE_STRIDE = 5  # the score's reproductions take RK4 steps of 5 demo samples and compare every 5th sample


def candidate_seeds(seed: int, count: int) -> list:
    """The seeds of `count` candidates for the user's `seed`: ``seed * count + k``, so that
    different user seeds never share a candidate (and one candidate is the seed itself)."""
    return [seed * count + k for k in range(count)]


def reproduction_error(model, trajectories, stride: int = SCORE_STRIDE) -> float:
    """Mean over demos of the DTW distance between a demo and its reproduction, length units.

    Each reproduction starts at its demo's first point and integrates `model.batch_velocity`
    by RK4 with steps of `stride` of that demo's time steps; both paths are compared at every
    `stride`-th sample (the DTW cost is summed over the aligned samples, so it is about
    1/stride of the full-rate `robot_app.ds.metrics.dtw_distance`).
    """
    paths = reproduce(model, trajectories, stride, field=model.batch_velocity)
    return float(np.mean([dtw_distance(path, tr.x[::stride]) for path, tr in zip(paths, trajectories)]))


class CandidateFailed(RuntimeError):
    """A candidate's process ended without a result (the message says how)."""


def side_by_side(fn, arg_lists) -> list:
    """``[fn(*args) for args in arg_lists]``, the first in this process and the others at the same time
    in forked child processes; results come back pickled through pipes.

    The children ignore Ctrl-C (the parent is interrupted and kills them) and die with the
    parent (kill -9 included). A `UserError` in a child is raised here as it was, any other
    exception as `CandidateFailed`.
    """
    from robot_app.signals import die_with_parent, leave_interrupts_to_parent

    parent = os.getpid()
    children = []
    try:
        for args in arg_lists[1:]:
            read_fd, write_fd = os.pipe()
            pid = os.fork()
            if pid == 0:  # the child: compute, send, and leave without the parent's exit handlers
                os.close(read_fd)
                leave_interrupts_to_parent()
                die_with_parent(parent)
                try:
                    payload = pickle.dumps((True, fn(*args)))
                except UserError as e:  # the parent raises it as it is: one line for the user
                    payload = pickle.dumps((False, e))
                except BaseException as e:  # noqa: BLE001 -- reported to the parent, which raises it
                    payload = pickle.dumps((False, f"{type(e).__name__}: {e}"))
                with os.fdopen(write_fd, "wb") as pipe:
                    pipe.write(payload)
                os._exit(0)
            os.close(write_fd)
            children.append((pid, read_fd))
        results = [fn(*arg_lists[0])]
        while children:
            pid, read_fd = children[0]
            with os.fdopen(read_fd, "rb") as pipe:
                payload = pipe.read()
            children.pop(0)
            _, status, _ = os.wait4(pid, 0)
            if not payload:
                raise CandidateFailed(f"a candidate's process ended without a result (wait status {status})")
            ok, value = pickle.loads(payload)
            if not ok:
                raise value if isinstance(value, UserError) else CandidateFailed(value)
            results.append(value)
        return results
    finally:
        for pid, read_fd in children:  # interrupted or failed: no child outlives the call
            os.kill(pid, signal.SIGKILL)
            os.close(read_fd)
            os.waitpid(pid, 0)
