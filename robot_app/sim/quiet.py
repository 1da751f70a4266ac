"""Silence the C-level prints of PyBullet (build time on import, ``argv[0]=`` on connect, its GUI thread)."""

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
    try:
        _to_devnull(fds)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        for fd, s in zip(fds, saved):
            os.dup2(s, fd)
            os.close(s)


def _to_devnull(fds) -> None:
    devnull = os.open(os.devnull, os.O_WRONLY)
    for fd in fds:
        os.dup2(devnull, fd)
    os.close(devnull)


def silence_stdout_for_good() -> None:
    """Send this process's stdout (fd 1) to /dev/null for the rest of its life: for a process
    whose PyBullet GUI thread prints at any time after connecting, which no block can catch."""
    sys.stdout.flush()
    _to_devnull((1,))
