"""Silence the C-level prints of PyBullet (build time on import, ``argv[0]=`` on connect)."""

import contextlib
import os
import sys


@contextlib.contextmanager
def quiet_c_output(fds=(1, 2)):
    """Redirect the file descriptors `fds` (stdout, stderr) to /dev/null within the block."""
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        saved = [os.dup(fd) for fd in fds]
    except OSError:  # no real descriptors (some embedders): nothing to silence
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(devnull, fd)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        for fd, s in zip(fds, saved):
            os.dup2(s, fd)
            os.close(s)
        os.close(devnull)
