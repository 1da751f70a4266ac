"""The model-file container the baselines share: a plain dict saved with `torch.save`.

Layout (schema 1), readable with ``torch.load(path, weights_only=True)``::

    {"schema": 1, "method": "seds", "config": {...}, "params": {name: tensor},
     "goal": tensor (d,), "units": "mm", "training": {...}, "certificate": ... or None,
     "provenance": {...}}

Only tensors, numbers, strings, booleans, None, lists and dicts are stored: no pickled objects.
"""

import io
from pathlib import Path

import numpy as np
import torch

from robot_app.errors import file_error
from robot_app.io.atomic import write_bytes_atomic

SCHEMA = 1


def plain(obj):
    """Convert NumPy scalars/arrays (recursively, in dicts, lists, tuples) to Python types."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def write_model_file(path, *, method, config, params, goal, units, training, certificate, provenance):
    """Save one model atomically (see the module docstring for the layout)."""
    payload = {
        "schema": SCHEMA,
        "method": method,
        "config": plain(config),
        "params": {name: torch.as_tensor(np.asarray(value, dtype=np.float64)) for name, value in params.items()},
        "goal": torch.as_tensor(np.asarray(goal, dtype=np.float64)),
        "units": str(units),
        "training": plain(training),
        "certificate": plain(certificate),
        "provenance": plain(provenance),
    }
    buf = io.BytesIO()
    torch.save(payload, buf)
    write_bytes_atomic(path, buf.getvalue())


def read_model_file(path, *, method, param_shapes):
    """Load and validate a model file of ``method``.

    Parameters
    ----------
    path : str or Path
    method : str
        Expected ``"method"`` entry.
    param_shapes : dict
        Parameter name -> number of dimensions (ndim) that it must have.

    Returns
    -------
    dict
        The payload, with ``params`` and ``goal`` converted to float64 NumPy arrays.

    Raises
    ------
    UserError
        One line naming the file: missing, unreadable, not a model, wrong method, bad schema,
        missing or malformed parameters.
    """
    path = Path(path)
    if not path.is_file():
        raise file_error(path, "no such model file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for corrupt or foreign files
        raise file_error(path, f"not a readable model file ({type(e).__name__})") from None
    if not isinstance(payload, dict) or "schema" not in payload or "method" not in payload:
        raise file_error(path, "not a robot_app model file (no 'schema' and 'method' entries)")
    if payload["schema"] != SCHEMA:
        raise file_error(path, f"model schema {payload['schema']!r} is not supported (expected {SCHEMA})")
    if payload["method"] != method:
        raise file_error(path, f"is a '{payload['method']}' model, not '{method}'")
    params = payload.get("params")
    if not isinstance(params, dict):
        raise file_error(path, "model file has no 'params' dictionary")
    arrays = {}
    for name, ndim in param_shapes.items():
        value = params.get(name)
        if not isinstance(value, torch.Tensor) or value.ndim != ndim:
            raise file_error(path, f"model parameter '{name}' is missing or not a {ndim}-d tensor")
        arrays[name] = value.double().numpy()
    goal = payload.get("goal")
    if not isinstance(goal, torch.Tensor) or goal.ndim != 1:
        raise file_error(path, "model file has no goal vector")
    if not all(np.all(np.isfinite(a)) for a in arrays.values()):
        raise file_error(path, "model parameters contain NaN or infinite values")
    payload = dict(payload, params=arrays, goal=goal.double().numpy())
    for key in ("config", "training", "provenance"):
        if not isinstance(payload.get(key), dict):
            raise file_error(path, f"model file has no '{key}' dictionary")
    if not isinstance(payload.get("units"), str):
        raise file_error(path, "model file has no 'units' string")
    return payload
