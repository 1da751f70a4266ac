"""Model files: a ``.pt`` holding a plain dict that ``torch.load(weights_only=True)`` opens."""

import io
import pickle
import zipfile
from pathlib import Path

import numpy as np
import torch

from robot_app.errors import file_error
from robot_app.io.atomic import write_bytes_atomic

SUPPORTED_SCHEMAS = (1,)


def plain(obj):
    """Convert numpy scalars and arrays inside dicts/lists to Python numbers and tensors.

    ``torch.load(weights_only=True)`` accepts only tensors and plain containers of plain values.
    """
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, np.generic):
        return obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str, torch.Tensor)):
        return obj
    raise TypeError(f"cannot store {type(obj).__name__} in a model file")


def save_model_dict(path, d: dict) -> None:
    """Serialise a model dict (tensors, numbers, strings, lists, dicts only) atomically."""
    buf = io.BytesIO()
    torch.save(plain(d), buf)
    write_bytes_atomic(path, buf.getvalue())


def load_model_dict(path) -> dict:
    """Open a model file safely and check its envelope (schema and method).

    Raises
    ------
    UserError
        One line naming the file: missing, not a model, unsupported schema.
    """
    path = Path(path)
    if not path.is_file():
        raise file_error(path, "no such model file")
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, zipfile.BadZipFile, RuntimeError, EOFError, ValueError, OSError) as e:
        raise file_error(path, f"not a readable model file ({type(e).__name__}: {str(e).splitlines()[0][:100]})")
    if not isinstance(d, dict) or "method" not in d or "schema" not in d:
        raise file_error(path, "not a robot_app model file (no 'method'/'schema' entries)")
    if d["schema"] not in SUPPORTED_SCHEMAS:
        raise file_error(path, f"model schema {d['schema']} is not supported (supported: {SUPPORTED_SCHEMAS})")
    return d
