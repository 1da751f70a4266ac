import sys
from pathlib import Path

import pytest
import robot_app  # noqa: F401  (sets single-threaded BLAS before numpy and torch load)
import torch

# Small nets run far faster on one thread, and results are then deterministic.
torch.set_num_threads(1)

# The tests share small synthetic data in tests/strokes.py.
sys.path.insert(0, str(Path(__file__).parent))

# The longest tests (idle seconds, measured) start first, so that `pytest -n 2` does not end
# with one worker running a long test alone; everything else keeps its file order.
LONGEST_FIRST = (
    "test_draw_learn_execute_push_and_touch_in_chromium",  # 75-100 s
    "test_ray_tasks_give_the_process_pool_results_value_for_value",  # 36 s
    "test_grid_on_ray_gives_the_process_pool_results_value_for_value",  # 28 s
    "test_every_input_counts_in_the_window_on_a_loaded_machine",  # 23 s
    "test_grid_run_with_a_video_per_start_plays_each_start_from_its_chapter",  # 26 s with its fixture
    "test_two_executes_into_one_run_name",  # 20 s
    "test_readme_learn_lasa_and_report_commands_run",  # 18 s
)


def pytest_collection_modifyitems(items):
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.originalname, len(rank)))


@pytest.fixture(scope="session")
def local_ray():
    """One local Ray instance for the tests that compare Ray with the process pool (mark them
    ``xdist_group("ray")`` so that they share it: its start and its workers' imports cost ~10 s)."""
    ray = pytest.importorskip("ray")
    from robot_app.cluster import ray_runtime_env

    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING", runtime_env=ray_runtime_env())
    yield ray
    ray.shutdown()
