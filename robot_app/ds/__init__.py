"""The learning core: stable dynamical systems learned from demonstrations (torch + numpy only)."""

from robot_app.errors import file_error

MODEL_METHODS = ("lyapunov", "seds", "clfdm")


def load_model(path, check_digest: bool = True):
    """Open a model file of any method (lyapunov, seds, clfdm); one-line `UserError` if bad.

    A certificate whose digest does not match the weights is refused unless `check_digest`
    is False (``certify``, which recomputes it).
    """
    from robot_app.errors import reading
    from robot_app.io.models import load_model_dict

    d = load_model_dict(path, check_digest)
    with reading(path, "model file"):  # a mutated field raises inside the constructors
        return _from_dict(d, path)


def _from_dict(d, path):
    if d["method"] == "lyapunov":
        from robot_app.ds.model import LyapunovDS
        return LyapunovDS.from_dict(d, path)
    if d["method"] == "seds":
        from robot_app.baselines.seds import SEDS
        return SEDS.load(path, d)
    if d["method"] == "clfdm":
        from robot_app.baselines.clfdm import CLFDM
        return CLFDM.load(path, d)
    raise file_error(path, f"unknown model method '{d['method']}' (known: {', '.join(MODEL_METHODS)})")
