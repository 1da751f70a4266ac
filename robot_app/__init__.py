"""robot_app: learn provably stable drawing motions and execute them on a simulated Franka."""

import os
import sys

if sys.orig_argv[1:3] == ["-m", "robot_app"]:  # the command line, not a library user or a worker
    from robot_app.signals import exit_quietly_on_interrupt

    exit_quietly_on_interrupt()  # a Ctrl-C while the imports run: "interrupted", 130, no traceback

# The matrices here are small (N x 128 at most): multi-threaded BLAS only adds contention
# (measured 4.6x slower for 200 x 128 products on 2 shared cores). The environment covers
# libraries loaded later; threadpoolctl covers a numpy that is already loaded.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from threadpoolctl import threadpool_limits  # noqa: E402

threadpool_limits(1, user_api="blas")

from robot_app.memory import keep_freed_memory  # noqa: E402

keep_freed_memory()  # freed tensors stay in the heap for reuse (robot_app/memory.py)

__version__ = "0.1.0"
