"""The `calibrate` mode: touch the simulated board, fit its plane and the pen offset, write the file."""


import numpy as np

from robot_app.progress import progress_bar
from robot_app.errors import UserError
from robot_app.geometry import BoardFrame
from robot_app.io import calibration as calio
from robot_app.io.lock import folder_lock
from robot_app.io.paths import check_output_file
from robot_app.robot.kinematics import PandaKinematics
from robot_app.sim.calibrate import calibrate_board
from robot_app.sim.scene import Scene, SceneConfig

MIN_BOARD_SIDE_M = 0.02  # touches on a smaller board are too close together to measure its tilt, m


def run_calibrate(out_path, sim_board: BoardFrame, guess_board: BoardFrame, n_points: int = 5,
                  force: bool = False, gui: bool = False, progress: bool = True) -> calio.Calibration:
    """Touch the simulated board, fit it and write the calibration file.

    Parameters
    ----------
    out_path : path
        Calibration file to write (refuses to replace one without `force`).
    sim_board : BoardFrame
        Where the board really is in the simulated cell.
    guess_board : BoardFrame
        The nominal pose the robot starts its search from.
    """
    out_path = check_output_file(out_path, (".json",), "-o")
    if n_points < 3:
        raise UserError(f"--points {n_points}: need at least 3 touches to fit a plane")
    if out_path.exists() and not force:
        raise UserError(f"{out_path}: exists; pass --force to measure and replace it")
    check_board_size(sim_board.size_m)
    check_board_size(guess_board.size_m)
    kin = PandaKinematics()
    with folder_lock(out_path, wait=False, what="another calibrate"), Scene(SceneConfig(board=sim_board, gui=gui)) as scene, \
            progress_bar(n_points, "calibrate", "touch", disable=not progress) as bar:
        cal = calibrate_board(scene, kin, guess_board, n_points, on_point=bar.update)
        calio.save_calibration(out_path, cal, replace=force)
    return cal


def check_board_size(size_m) -> None:
    """Refuse a board whose touches could not measure its tilt, or that the calibration reader refuses.

    The touches are `robot_app.sim.calibrate.TOUCH_SPREAD` of the board size apart: on a 0.1 mm board the fit
    was dominated by the contact detection's 0.02 mm steps and wrote a normal 27 degrees off,
    with a fit rms of 0.0002 mm.
    """
    size = np.asarray(size_m, dtype=float)
    if size.min() < MIN_BOARD_SIDE_M or size.max() > calio.MAX_BOARD_SIDE_M:
        raise UserError(f"--board-size {','.join(f'{x:g}' for x in size)} m: each side must be between "
                        f"{MIN_BOARD_SIDE_M:g} and {calio.MAX_BOARD_SIDE_M:g} m")
