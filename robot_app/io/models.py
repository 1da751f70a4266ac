"""Model files: a ``.pt`` holding a plain dict that ``torch.load(weights_only=True)`` opens."""

import io
from pathlib import Path

import numpy as np
import torch

from robot_app.errors import file_error, reading
from robot_app.io.atomic import write_bytes_atomic

SUPPORTED_SCHEMAS = (1,)
WEIGHT_ENTRIES = ("state_dict", "params", "goal", "scale")  # the numbers a model computes with: all finite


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
    with reading(path, "model file"):
        d = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(d, dict) or not isinstance(d.get("method"), str) or "schema" not in d:
        raise file_error(path, "not a robot_app model file (no 'method'/'schema' entries)")
    if not isinstance(d["schema"], int) or d["schema"] not in SUPPORTED_SCHEMAS:
        raise file_error(path, f"model schema {str(d['schema'])[:20]} is not supported (supported: {SUPPORTED_SCHEMAS})")
    for key in WEIGHT_ENTRIES:
        bad = _non_finite(d.get(key), key)
        if bad:
            raise file_error(path, f"'{bad}' contains NaN or infinite values; retrain the model")
    return d


def _non_finite(obj, name: str):
    """The name of the first tensor inside `obj` (nested dicts/lists) with a NaN or inf, or None."""
    if isinstance(obj, torch.Tensor):
        return name if obj.is_floating_point() and not bool(torch.isfinite(obj).all()) else None
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, (list, tuple)) else ()
    for k, v in items:
        bad = _non_finite(v, f"{name}.{k}")
        if bad:
            return bad
    return None
