import torch

# Small nets run far faster on one thread, and results are then deterministic.
torch.set_num_threads(1)
