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


class StagedFiles:
    """Files written under temporary names and moved into place together, or not at all.

    ``with StagedFiles({"model": m, "log": l}) as staged:`` gives ``staged["model"]`` etc.,
    temporary siblings to write to. A normal exit moves every written one onto its final
    name (sidecars first, the first role, the main file, last; signals deferred meanwhile)
    and deletes a stale old sidecar that this run did not write, so no sidecar is left
    beside a main file it does not belong to. An exit by exception deletes the temporaries
    and leaves the old files as they were.
    """

    def __init__(self, paths: dict):
        self.final = {role: Path(p) for role, p in paths.items()}
        self.temp = {}

    def __enter__(self) -> "StagedFiles":
        for role, path in self.final.items():
            fd, tmp = temporary_sibling(path, suffix=".staged")
            os.close(fd)
            os.unlink(tmp)  # only the name is reserved; a writer creates the file
            self.temp[role] = Path(tmp)
        return self

    def __getitem__(self, role: str) -> Path:
        return self.temp[role]

    def __exit__(self, exc_type, exc, tb) -> None:
        from robot_app.signals import interrupts_deferred

        if exc_type is None:
            main, *sidecars = self.final
            with interrupts_deferred():
                for role in [*sidecars, main]:
                    if self.temp[role].exists():
                        os.replace(self.temp[role], self.final[role])
                    elif self.final[role].exists() and role != main:
                        self.final[role].unlink()
        for tmp in self.temp.values():
            if tmp.exists():
                tmp.unlink()
