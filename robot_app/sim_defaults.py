"""Defaults of the simulated cell that the CLI shows without importing the simulator."""

BOARD_CENTER_M = (0.6, 0.0, 0.75)  # board centre in the base frame, m
BOARD_TILT_DEG = 20.0  # tilted back from vertical, degrees
BOARD_SIZE_M = (0.5, 0.4)  # width (u) x height (v), m
LASA_SCALE_M_PER_MM = 0.004  # a LASA shape on the board: 1 LASA mm -> 4 mm (a 50 mm shape -> 0.2 m)
TOUCH_POINTS_MIN, TOUCH_POINTS_MAX = 3, 100  # calibrate --points: a plane needs 3; more add only time
