"""The model-file container the baselines share: a plain dict saved with `torch.save`.

Layout (schema 1), readable with ``torch.load(path, weights_only=True)``::

    {"schema": 1, "method": "seds", "config": {...}, "params": {name: tensor},
     "goal": tensor (d,), "units": "mm", "training": {...}, "certificate": ... or None,
     "provenance": {...}}

Only tensors, numbers, strings, booleans, None, lists and dicts are stored: no pickled objects.
"""

from pathlib import Path

import numpy as np
import torch

from robot_app.errors import file_error
from robot_app.io.models import load_model_dict, save_model_dict

SCHEMA = 1


def write_model_file(path, *, method, config, params, goal, units, training, certificate, provenance):
    """Save one model atomically (see the module docstring for the layout)."""
    save_model_dict(path, {
        "schema": SCHEMA,
        "method": method,
        "config": config,
        "params": {name: torch.as_tensor(np.asarray(value, dtype=np.float64)) for name, value in params.items()},
        "goal": torch.as_tensor(np.asarray(goal, dtype=np.float64)),
        "units": str(units),
        "training": training,
        "certificate": certificate,
        "provenance": provenance,
    })


def read_model_file(path, *, method, param_shapes, payload=None):
    """Load and validate a model file of ``method``.

    Parameters
    ----------
    path : str or Path
    method : str
        Expected ``"method"`` entry.
    param_shapes : dict
        Parameter name -> number of dimensions (ndim) that it must have.
    payload : dict, optional
        The file's contents if the caller has already read them with `load_model_dict`.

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
    if payload is None:
        payload = load_model_dict(path)  # missing, unreadable, foreign, unsupported schema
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
