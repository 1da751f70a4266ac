"""Shared helpers of the scene/record tests (a module, not a conftest, to merge cleanly)."""

from functools import lru_cache

from robot_app.io.calibration import save_calibration
from robot_app.robot.kinematics import PandaKinematics


@lru_cache(maxsize=None)
def kinematics() -> PandaKinematics:
    return PandaKinematics()


@lru_cache(maxsize=None)
def default_calibration():
    """A real touch calibration of the default cell (computed once per test process)."""
    from robot_app.sim.calibrate import calibrate_board
    from robot_app.sim.scene import Scene, default_board

    with Scene() as scene:
        return calibrate_board(scene, kinematics(), default_board())


def write_default_calibration(path):
    save_calibration(path, default_calibration())
    return path
