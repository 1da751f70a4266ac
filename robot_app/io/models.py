"""Model files: a ``.pt`` holding a plain dict that ``torch.load(weights_only=True)`` opens."""

import io
import pickle
import zipfile
from pathlib import Path

import torch

from robot_app.errors import file_error
from robot_app.io.atomic import write_bytes_atomic

SUPPORTED_SCHEMAS = (1,)


def save_model_dict(path, d: dict) -> None:
    """Serialise a model dict (tensors, numbers, strings, lists, dicts only) atomically."""
    buf = io.BytesIO()
    torch.save(d, buf)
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
        raise file_error(path, f"not a robot_app model file ({str(e).splitlines()[0][:120]})")
    if not isinstance(d, dict) or "method" not in d or "schema" not in d:
        raise file_error(path, "not a robot_app model file (no 'method'/'schema' entries)")
    if d["schema"] not in SUPPORTED_SCHEMAS:
        raise file_error(path, f"model schema {d['schema']} is not supported (supported: {SUPPORTED_SCHEMAS})")
    return d
