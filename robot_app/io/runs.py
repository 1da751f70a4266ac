"""Run folders ``runs/<name>/``: claimed by one execute at a time, replaced only when complete.

- A default name is the first of ``stem``, ``stem_2``, ... that this process can create
  (``mkdir`` is atomic: two runs racing for a name get distinct folders).
- An explicit new name is claimed the same way; if it exists, the run is refused before it
  starts (unless `force`).
- With `force`, the run is written to a hidden staging folder beside it; only when it is
  complete is the old folder moved aside, the new one moved in and the old one deleted. An
  interrupted or failed ``--force`` run leaves the old run intact.
- Each claimed folder's advisory lock (`robot_app.io.lock`) is held for the whole run, so a
  ``--force`` run never replaces a folder another execute is still writing, and vice versa.
  `commit` puts a complete run in place early and keeps the lock, so that what is written
  after it (the report) still lands in this run's folder, not in one a later run swapped in.
- What a killed (kill -9) execute leaves is sorted out by the next command that takes the
  name's lock (`recover_run`): a staged run never committed is deleted, a swap stopped half
  way is finished, a video or file written half is deleted.
"""

import contextlib
import glob
import os
import shutil
from pathlib import Path

from robot_app.errors import UserError
from robot_app.io.lock import folder_lock
from robot_app.io.recovery import leftover_pid, note, pid_running
from robot_app.signals import interrupts_deferred


class RunFolder:
    """Context manager claiming a run folder; `path` is where to write, `final` where it ends up.

    Parameters
    ----------
    root : path
        ``runs/``.
    name : str or None
        Explicit folder name, or None for the first free of `stem`, ``stem_2``, ...
    stem : str
        Base of the default name.
    force : bool
        Replace an existing `name` folder once the new run is complete.
    """

    def __init__(self, root, name, stem: str, force: bool = False):
        self.root, self.name, self.stem, self.force = Path(root), name, stem, force
        self.final = self.path = None
        self._lock = None

    def _try_lock(self, folder: Path) -> bool:
        lock = folder_lock(folder, wait=False, what="another execute")
        try:
            lock.__enter__()
        except UserError:
            return False
        self._lock = lock
        return True

    def _release(self) -> None:
        if self._lock is not None:
            self._lock.__exit__(None, None, None)
            self._lock = None

    def _claim_new(self, folder: Path) -> bool:
        if not self._try_lock(folder):
            return False
        try:
            folder.mkdir()
        except FileExistsError:
            self._release()
            return False
        self.final = self.path = folder
        return True

    def __enter__(self) -> "RunFolder":
        self.root.mkdir(parents=True, exist_ok=True)
        if self.name is None:
            k = 1
            while not self._claim_new(self.root / (self.stem if k == 1 else f"{self.stem}_{k}")):
                k += 1
            return self
        folder = self.root / self.name
        if self._try_lock(folder):
            note(recover_run(folder))
            self._release()
        if not self.force:
            if not self._claim_new(folder):
                raise UserError(f"{folder}: exists; pass --force to replace it or choose another --name")
            return self
        if not self._try_lock(folder):
            raise UserError(f"{folder}: another execute is writing it now; wait for it or choose another --name")
        self.final = folder
        self.path = self.root / f".{self.name}.new-{os.getpid()}"
        self.path.mkdir()
        return self

    def commit(self) -> None:
        """The run is complete: move it into place now (``--force``), keeping the lock until the block ends."""
        with interrupts_deferred():
            if self.path != self.final:
                self._replace()
                self.path = self.final  # so `__exit__` has nothing left to move

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            with interrupts_deferred():
                if self.path != self.final:  # --force staging, not committed
                    if exc_type is None:
                        self._replace()
                    else:
                        shutil.rmtree(self.path, ignore_errors=True)
                elif exc_type is not None and not any(self.path.iterdir()):
                    self.path.rmdir()  # nothing was written: give the name back
        finally:
            self._release()

    def _replace(self) -> None:
        aside = self.root / f".{self.name}.old-{os.getpid()}"
        if self.final.exists():
            os.rename(self.final, aside)
        os.rename(self.path, self.final)
        shutil.rmtree(aside, ignore_errors=True)


HALF_WRITTEN = (".*.tmp", ".*.mp4", ".*.staged")  # hidden temporaries of atomic writes (`robot_app.io.atomic`, video)


def _leftovers(folder: Path, kind: str) -> list:
    """``.<name>.<kind>-PID`` folders beside `folder` whose writer no longer runs: ``[(path, pid)]``."""
    if not folder.parent.is_dir():
        return []
    found = [(p, leftover_pid(p.name, "-")) for p in folder.parent.glob(f".{glob.escape(folder.name)}.{kind}-*")]
    return sorted((p, pid) for p, pid in found if pid is not None and p.is_dir() and not pid_running(pid))


def recover_run(folder) -> list:
    """Finish or undo what a killed execute left of run `folder` (call it holding the folder's lock).

    A swap stopped between its two renames (``.NAME.old-PID/`` kept, `folder` gone) is finished:
    the complete new run moves in. A staging folder ``.NAME.new-PID/`` never committed is deleted:
    the old run stays. Half-written hidden files in the run (a video's temporary ``.video.mp4.*.mp4``)
    are deleted. Returns one line per thing done.
    """
    folder = Path(folder)
    lines = []
    with interrupts_deferred():
        for old, pid in _leftovers(folder, "old"):
            new = folder.parent / f".{folder.name}.new-{pid}"
            if not folder.exists() and new.is_dir():
                os.rename(new, folder)
                lines.append(f"{folder}: finished an interrupted execute --force (pid {pid}): its complete run is "
                             "in place")
            shutil.rmtree(old)
        for new, pid in _leftovers(folder, "new"):
            shutil.rmtree(new)
            lines.append(f"{folder}: deleted the unfinished run of an interrupted execute --force (pid {pid}); "
                         "the old run is kept")
        if folder.is_dir():
            for pattern in HALF_WRITTEN:
                for tmp in folder.rglob(pattern):
                    if tmp.is_file():
                        tmp.unlink()
                        lines.append(f"{folder}: deleted {tmp.relative_to(folder)}, half written by a killed execute")
    return lines


@contextlib.contextmanager
def run_folder_lock(folder):
    """The lock an execute holds on its run folder, taken at once or refused (`report` rebuilding a
    page must not race an ``execute --force`` replacing the folder); what a killed execute left is
    recovered first (`recover_run`). Nothing for a missing folder, which the reader then reports."""
    folder = Path(folder)
    if not folder.is_dir() and not _leftovers(folder, "old"):
        yield
        return
    with folder_lock(folder, wait=False, what="an execute"):
        note(recover_run(folder))
        yield
