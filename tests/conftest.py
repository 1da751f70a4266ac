import sys
from pathlib import Path

import robot_app  # noqa: F401  (sets single-threaded BLAS before numpy and torch load)
import torch

# Small nets run far faster on one thread, and results are then deterministic.
torch.set_num_threads(1)

# The tests share small synthetic data in tests/strokes.py.
sys.path.insert(0, str(Path(__file__).parent))
