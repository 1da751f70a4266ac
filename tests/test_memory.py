"""The heap settings of `robot_app.memory`: freed training tensors are reused, not refaulted."""

import subprocess
import sys
import textwrap

import pytest

from robot_app.memory import keep_freed_memory

# A few optimiser steps at the size of the dynamics phase (2,100 samples, 64 wide), counting
# minor page faults of the steps alone. `robot_app` is not imported, so the default heap
# settings apply unless the script asks for ours.
STEPS_SCRIPT = textwrap.dedent("""
    import resource, sys
    if sys.argv[1] == "keep":
        from robot_app.memory import keep_freed_memory
        assert keep_freed_memory()
    import torch
    torch.set_num_threads(1)
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(2, 64), torch.nn.Tanh(), torch.nn.Linear(64, 64), torch.nn.Tanh(),
                              torch.nn.Linear(64, 2))
    x, v = torch.randn(2100, 2), torch.randn(2100, 2)
    def step():
        net.zero_grad(set_to_none=True)
        loss = torch.mean(torch.sum((net(x) - v) ** 2, dim=1))
        loss.backward()
    step()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(50):
        step()
    print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
""")


def _faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", STEPS_SCRIPT, mode], capture_output=True, text=True, check=True)
    return int(out.stdout.split()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_settings_take_effect():
    assert keep_freed_memory()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_tensors_are_reused_without_page_faults():
    default, kept = _faults("default"), _faults("keep")
    assert kept < default / 4, (default, kept)
