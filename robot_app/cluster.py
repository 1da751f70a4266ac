"""Ray, for sweeps and grids larger than this machine: one session helper shared by every executor.

Ray is optional (``requirements-cluster.txt``). What travels to the workers is this package's
code (a ``py_modules`` entry of the runtime environment) and the jobs' own arguments; no file
of this machine is read on the other side.
"""

from contextlib import contextmanager
from pathlib import Path

from robot_app.errors import UserError


def ray_runtime_env() -> dict:
    """What a Ray worker needs besides the packages of requirements.txt: this package's code."""
    import robot_app

    return {"py_modules": [str(Path(robot_app.__file__).parent)]}


@contextmanager
def ray_session(address=None):
    """The `ray` module, connected to `address`, to a Ray instance already started in this process,
    or else to a local instance started here and stopped on exit."""
    try:
        import ray
    except ImportError:
        raise UserError("--executor ray needs Ray: pip install -r requirements-cluster.txt")
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, include_dashboard=False, logging_level="WARNING", runtime_env=ray_runtime_env())
    try:
        yield ray
    finally:
        if started_here:
            ray.shutdown()
