"""Model files: a ``.pt`` holding a plain dict that ``torch.load(weights_only=True)`` opens.

A model's certificate is tied to the model it certifies: when a model is written, its
certificate gets a ``digest``, the SHA-256 of the entries that make the field (`SEALED_ENTRIES`:
method, config, weights, goal, scale, units) and of every other certificate entry. Loading
recomputes it; a file whose weights, settings or certificate were changed afterwards (an
edited ``passed``, one flipped byte of a weight) is refused in one line until
``python -m robot_app certify MODEL`` recomputes the certificate. The digest detects changes;
it is no signature (anyone can recompute it).
"""

import hashlib
import io
import struct
from pathlib import Path

import numpy as np
import torch

from robot_app.errors import file_error, reading
from robot_app.io.atomic import write_bytes_atomic

SUPPORTED_SCHEMAS = (1,)
WEIGHT_ENTRIES = ("state_dict", "params", "goal", "scale")  # the numbers a model computes with: all finite
SEALED_ENTRIES = ("method", "config", *WEIGHT_ENTRIES, "units")  # what the certificate's digest covers, with itself
DIGEST_KEY = "digest"  # the certificate entry holding the hex SHA-256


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


def _feed(h, obj) -> None:
    """Hash a plain value (`plain`'s output or what ``torch.load`` gives back) unambiguously: type, size, content."""
    if isinstance(obj, dict):
        h.update(b"d%d" % len(obj))
        for k in sorted(obj):
            _feed(h, str(k))
            _feed(h, obj[k])
    elif isinstance(obj, list):
        h.update(b"l%d" % len(obj))
        for v in obj:
            _feed(h, v)
    elif isinstance(obj, torch.Tensor):
        data = obj.detach().cpu().contiguous().numpy().tobytes()
        h.update(f"t{obj.dtype}{tuple(obj.shape)}:{len(data)}".encode())
        h.update(data)
    elif isinstance(obj, bool) or obj is None:
        h.update(b"b" + repr(obj).encode())
    elif isinstance(obj, int):
        h.update(f"i{obj};".encode())
    elif isinstance(obj, float):
        h.update(b"f" + struct.pack("<d", obj))
    elif isinstance(obj, str):
        data = obj.encode("utf-8", "surrogatepass")
        h.update(b"s%d:" % len(data) + data)
    else:
        raise TypeError(f"cannot hash {type(obj).__name__} in a model file")


def model_digest(d: dict) -> str:
    """SHA-256 (hex) of a plain model dict's `SEALED_ENTRIES` and its certificate minus the digest."""
    h = hashlib.sha256(b"robot_app model digest 1\n")
    cert = {k: v for k, v in d["certificate"].items() if k != DIGEST_KEY}
    _feed(h, {"model": {k: d.get(k) for k in SEALED_ENTRIES}, "certificate": cert})
    return h.hexdigest()


def save_model_dict(path, d: dict) -> None:
    """Serialise a model dict (tensors, numbers, strings, lists, dicts only) atomically.

    A certificate (a dict) is sealed to the weights written with it (its ``digest``, see the
    module docstring).
    """
    d = plain(d)
    if isinstance(d.get("certificate"), dict):
        d["certificate"][DIGEST_KEY] = model_digest(d)
    buf = io.BytesIO()
    torch.save(d, buf)
    write_bytes_atomic(path, buf.getvalue())


def certificate_state(d: dict) -> str:
    """``"none"`` (no certificate), ``"unsealed"`` (one without a digest: written before certificates
    carried one), ``"passed"`` or ``"failed"``; the digest is checked by `load_model_dict`."""
    cert = d.get("certificate")
    if cert is None:
        return "none"
    if DIGEST_KEY not in cert:
        return "unsealed"
    return "passed" if cert["passed"] else "failed"


def check_certificate(path, d: dict) -> None:
    """Refuse a certificate that is not a dict with a true/false ``passed``, or whose digest does not
    match the model's entries (see the module docstring)."""
    cert = d.get("certificate")
    if cert is None:
        return
    if not isinstance(cert, dict):
        raise file_error(path, f"'certificate' is a {type(cert).__name__}, not a dictionary; "
                               f"run `python -m robot_app certify {path}`")
    if not isinstance(cert.get("passed"), bool):
        raise file_error(path, f"certificate 'passed' is {str(cert.get('passed'))[:20]!r}, not true or false; "
                               f"run `python -m robot_app certify {path}`")
    if DIGEST_KEY not in cert:
        return
    try:
        digest = model_digest(d)
    except TypeError as e:
        raise file_error(path, f"not a readable model file ({e})") from None
    if cert[DIGEST_KEY] != digest:
        raise file_error(path, f"weights changed since certification: run `python -m robot_app certify {path}`")


def load_model_dict(path, check_digest: bool = True) -> dict:
    """Open a model file safely and check its envelope (schema and method) and its certificate.

    With `check_digest` (all but ``certify``) a certificate whose digest does not match the
    model is refused (`check_certificate`).

    Raises
    ------
    UserError
        One line naming the file: missing, not a model, unsupported schema, a certificate
        changed or not tied to these weights.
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
    if check_digest:
        check_certificate(path, d)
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
