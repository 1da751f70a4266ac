"""The learning core: stable dynamical systems learned from demonstrations (torch + numpy only)."""

from robot_app.errors import file_error


def load_model(path):
    """Open a model file of any method (``lyapunov``; baselines once registered)."""
    from robot_app.ds.model import LyapunovDS
    from robot_app.io.models import load_model_dict

    d = load_model_dict(path)
    loaders = {LyapunovDS.method: LyapunovDS.from_dict}
    if d["method"] not in loaders:
        raise file_error(path, f"unknown model method '{d['method']}' (known: {', '.join(loaders)})")
    return loaders[d["method"]](d, path)
