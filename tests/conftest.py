import sys
from pathlib import Path

import pytest
import robot_app  # noqa: F401  (sets single-threaded BLAS before numpy and torch load)
import torch

# Small nets run far faster on one thread, and results are then deterministic.
torch.set_num_threads(1)

# The tests share small synthetic data in tests/strokes.py.
sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="session")
def local_ray():
    """One local Ray instance for the tests that compare Ray with the process pool (mark them
    ``xdist_group("ray")`` so that they share it: its start and its workers' imports cost ~10 s)."""
    ray = pytest.importorskip("ray")
    from robot_app.cluster import ray_runtime_env

    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING", runtime_env=ray_runtime_env())
    yield ray
    ray.shutdown()
