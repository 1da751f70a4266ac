"""Atomic writes: a file is either its old content or its complete new content, never half."""

import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def temporary_sibling(path, suffix: str = ".tmp"):
    """A new empty hidden file next to `path` (its folder made if needed): (fd, temp path).

    The file gets the usual permissions (0666 minus the umask), not mkstemp's private 0600,
    so that renaming it onto `path` gives an ordinary file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.fchmod(fd, 0o666 & ~_umask())
    return fd, tmp


def _synced_sibling(path, data: bytes) -> str:
    """A temporary sibling of `path` holding `data`, flushed to disk; its path."""
    fd, tmp = temporary_sibling(path)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        os.unlink(tmp)
        raise
    return tmp


def write_bytes_atomic(path, data: bytes) -> None:
    """Write `data` to `path` through a temporary file in the same folder and a rename."""
    tmp = _synced_sibling(path, data)
    try:
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_bytes_exclusive(path, data: bytes) -> None:
    """Create `path` with `data`, complete or not at all; `FileExistsError` if it exists (never replaced).

    The bytes go to a temporary sibling first, then a hard link claims the name: like
    ``O_EXCL``, exactly one of several processes racing for a name gets it.
    """
    tmp = _synced_sibling(path, data)
    try:
        os.link(tmp, path)
    finally:
        os.unlink(tmp)


def sync_folder(folder) -> None:
    """Flush a folder's entries (the renames and removals done in it) to disk."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_json_atomic(path, obj) -> None:
    """Write `obj` as indented JSON, atomically."""
    write_bytes_atomic(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def npz_bytes(arrays, compressed: bool = False) -> bytes:
    """The bytes of an ``.npz`` of `arrays` (no pickled objects)."""
    return _npz_bytes(np.savez_compressed if compressed else np.savez, arrays)


def _npz_bytes(save, arrays) -> bytes:
    buf = io.BytesIO()
    save(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return buf.getvalue()


def write_npz_atomic(path, **arrays) -> None:
    """Write arrays as an uncompressed ``.npz`` (no pickled objects), atomically."""
    write_bytes_atomic(path, _npz_bytes(np.savez, arrays))


def write_npz_compressed_atomic(path, **arrays) -> None:
    """Write arrays as a compressed ``.npz`` (no pickled objects), atomically."""
    write_bytes_atomic(path, _npz_bytes(np.savez_compressed, arrays))


def write_png_atomic(path, fig, **savefig_kwargs) -> None:
    """Save a matplotlib figure as PNG, atomically, and close it."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", **savefig_kwargs)
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())


STAGED_SUFFIX = ".staged"  # a file written under a temporary name, waiting to be moved into place
REPLACED_SUFFIX = ".replaced"  # an old file moved aside while the new set moves in


def staged_suffix(pid: int, kind: str = STAGED_SUFFIX) -> str:
    """``.PID.staged``: the writer's pid in the name tells whether a leftover's writer still runs."""
    return f".{pid}{kind}"


class StagedFiles:
    """Files written under temporary names and moved into place together, or not at all.

    ``with StagedFiles({"model": m, "log": l}) as staged:`` gives ``staged["model"]`` etc.,
    temporary siblings to write to (``.NAME.XXXX.PID.staged``). A normal exit moves every
    written one onto its final name, the first role (the main file) last, signals deferred
    meanwhile, and deletes a stale old sidecar that this run did not write, so no sidecar is
    left beside a main file it does not belong to. An exit by exception deletes the
    temporaries and leaves the old files as they were.

    With `replace` (``--force``) the old files are first renamed aside (``.NAME.XXXX.PID.replaced``);
    if one cannot be (an immutable file, a folder), those moved are put back and nothing
    changes. Without `replace` each file is created exclusively (a hard link): a file that
    appeared meanwhile is never replaced, and the set is undone. Either way the set is
    all or nothing; a kill -9 inside the few renames leaves names that `recover_staged` sorts out.
    """

    def __init__(self, paths: dict, replace: bool = True):
        self.final = {role: Path(p) for role, p in paths.items()}
        self.replace = replace
        self.temp = {}

    def __enter__(self) -> "StagedFiles":
        for role, path in self.final.items():
            self.temp[role] = _reserved_name(path, staged_suffix(os.getpid()))
        return self

    def __getitem__(self, role: str) -> Path:
        return self.temp[role]

    def __exit__(self, exc_type, exc, tb) -> None:
        from robot_app.signals import interrupts_deferred

        try:
            if exc_type is None:
                with interrupts_deferred():
                    (self._swap if self.replace else self._create)()
        finally:
            for tmp in self.temp.values():
                if tmp.exists():
                    tmp.unlink()

    def _order(self) -> list:
        main, *sidecars = self.final
        return [*sidecars, main]

    def _create(self) -> None:
        from robot_app.errors import file_error

        made = []
        try:
            for role in self._order():
                if self.temp[role].exists():
                    os.link(self.temp[role], self.final[role])
                    made.append(self.final[role])
        except FileExistsError as e:
            for p in made:
                p.unlink()
            raise file_error(e.filename2 or e.filename, "appeared while this ran; nothing was written "
                                                        "(pass --force to replace it)") from None

    def _swap(self) -> None:
        from robot_app.errors import file_error

        aside = {}
        try:
            for role in self._order():
                if os.path.lexists(self.final[role]):
                    old = _reserved_name(self.final[role], staged_suffix(os.getpid(), REPLACED_SUFFIX))
                    os.rename(self.final[role], old)
                    aside[role] = old
        except OSError as e:
            failed = self.final[role]
            for moved, old in aside.items():
                os.rename(old, self.final[moved])
            raise file_error(failed, f"cannot be replaced ({e.strerror or type(e).__name__}); "
                                               "nothing was changed") from None
        for role in self._order():
            if self.temp[role].exists():
                os.rename(self.temp[role], self.final[role])
        for old in aside.values():
            os.unlink(old)


def _reserved_name(path: Path, suffix: str) -> Path:
    """A free hidden name beside `path` ending in `suffix` (only the name: the file is not left behind)."""
    fd, tmp = temporary_sibling(path, suffix=suffix)
    os.close(fd)
    os.unlink(tmp)
    return Path(tmp)


def recover_staged(path) -> list:
    """Sort out what a killed `StagedFiles` writer of `path` left (only writers no longer running).

    A ``.staged`` temporary never moved into place is deleted (its set was not committed), and
    so is the write temporary of one that was still being written (``.<staged name>.XXXX.tmp``);
    a ``.replaced`` old file is put back if `path` is missing (the swap stopped half way), else
    deleted (the new file is in place). Returns one line per leftover handled.
    """
    from robot_app.io.recovery import leftover_pid, pid_running

    path = Path(path)
    done = []
    if not path.parent.is_dir():
        return done
    for kind in (REPLACED_SUFFIX, STAGED_SUFFIX):
        for left in sorted(path.parent.glob(f".{glob_escape(path.name)}.*{kind}")):
            pid = leftover_pid(left.name[:-len(kind)], ".")
            if pid is None or pid_running(pid):
                continue
            if kind == REPLACED_SUFFIX and not os.path.lexists(path):
                os.rename(left, path)
                done.append(f"{path}: put back the old file an interrupted --force (pid {pid}) had moved aside")
            else:
                os.unlink(left)
                what = "an old copy" if kind == REPLACED_SUFFIX else "an unfinished new copy"
                done.append(f"{path}: deleted {what} left by an interrupted writer (pid {pid})")
    for left in sorted(path.parent.glob(f"..{glob_escape(path.name)}.*{STAGED_SUFFIX}.*.tmp")):
        pid = leftover_pid(left.name[1:left.name.rindex(STAGED_SUFFIX)], ".")
        if pid is not None and not pid_running(pid):
            os.unlink(left)
            done.append(f"{path}: deleted a half-written new copy left by an interrupted writer (pid {pid})")
    return done


def glob_escape(name: str) -> str:
    """`name` with glob's special characters taken literally."""
    import glob

    return glob.escape(name)
