"""Grid workers die with their parent: a kill -9 of the process that owns the pool leaves none behind."""

import os
import signal
import subprocess
import sys

from procs import REPO, descendants, wait_gone

POOL_SCRIPT = """
import os, sys, time
from robot_app.modes.grid import _Processes
pool = _Processes(2)
pids = {pid for _, pid in pool.map_unordered(os.getpid, [()] * 8)}
print(" ".join(map(str, sorted(pids))), flush=True)
time.sleep(600)
"""


def test_kill9_of_the_grid_parent_takes_its_workers():
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-c", POOL_SCRIPT], env=env, stdout=subprocess.PIPE, text=True)
    try:
        workers = {int(p) for p in proc.stdout.readline().split()}
        assert workers and workers <= descendants(proc.pid), "the pool's workers did not start"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        assert wait_gone(workers, timeout_s=20) == set(), "grid workers outlived their parent"
    finally:
        proc.kill()
        proc.wait()


def test_die_with_parent_exits_when_the_parent_is_already_gone():
    code = ("from robot_app.signals import die_with_parent; die_with_parent(parent_pid=-5); print('lived')")
    r = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": str(REPO)},
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "lived" not in r.stdout
