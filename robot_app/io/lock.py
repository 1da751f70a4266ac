"""Advisory file locks (fcntl) serialising writers of one skill or run folder across processes.

The lock file sits beside the folder (``demos/.GShape.lock``), not inside it, so that the
folder itself can be moved aside and replaced (``--force``) while the lock is held.
"""

import contextlib
import fcntl
import os
from pathlib import Path

from robot_app.errors import UserError


def lock_path(folder) -> Path:
    folder = Path(folder)
    return folder.parent / f".{folder.name}.lock"


@contextlib.contextmanager
def folder_lock(folder, wait: bool = True, what: str = "another process", on_wait=None):
    """Hold the exclusive advisory lock of `folder` inside the block.

    Parameters
    ----------
    folder : path
        The folder guarded (its parent is created if needed).
    wait : bool
        Block until the lock is free; otherwise raise `UserError` at once if it is held.
    what : str
        Who holds it, for the message.
    on_wait : callable () -> None, optional
        With `wait`: called once before blocking if the lock is held (to tell the user why).
    """
    path = lock_path(folder)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if not wait:
                raise UserError(f"{folder}: {what} is writing it now; wait for it to finish or choose another "
                                f"name") from None
            if on_wait is not None:
                on_wait()
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock
