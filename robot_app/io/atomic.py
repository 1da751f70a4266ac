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


def write_bytes_atomic(path, data: bytes) -> None:
    """Write `data` to `path` through a temporary file in the same folder and a rename."""
    fd, tmp = temporary_sibling(path)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json_atomic(path, obj) -> None:
    """Write `obj` as indented JSON, atomically."""
    write_bytes_atomic(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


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
