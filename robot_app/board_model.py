"""A learned model placed on the board: open and check it, its demonstrations, its placement.

Shared by the modes that run or show a model (execute, grid, demo, report).

Placement of a model on the board (`robot_app.robot.field.Placement`): a board skill (units
m) runs in board coordinates as recorded (scale 1, goal where it was demonstrated); a LASA
model (units mm) is scaled by the recorder's 0.004 board m per mm and its goal put where the
recorder's default placement (``record --source lasa:<Shape>``: the shape's bounding box
centred on the board) puts it, so a LASA model and a model learned from the same shape
recorded through the robot land on the same strokes. Other models without LASA provenance
centre their certificate box (1.5x the demo box) on the board. ``--scale`` and ``--goal``
override both.
"""

from pathlib import Path

import numpy as np

from robot_app.errors import UserError
from robot_app.sim_defaults import LASA_SCALE_M_PER_MM


def load_board_model(path, allow_uncertified: bool):
    """Open a model file and check it can run on the board (2-D, units, certificate tied to its weights)."""
    from robot_app.ds import load_model

    return check_model(load_model(path), path, allow_uncertified, from_file=True)


def check_model(model, path, allow_uncertified: bool, from_file: bool = False):
    """Refuse a model that cannot run on the board, or whose certificate is missing or failed (unless allowed).

    A model read from a file (`from_file`) needs a certificate sealed to its weights (its
    digest, checked on load by `robot_app.io.models.load_model_dict`); one written before
    certificates carried a digest counts as uncertified until ``certify`` recomputes it.
    """
    from robot_app.io.models import DIGEST_KEY
    from robot_app.robot.field import check_board_model

    check_board_model(model, path)
    if allow_uncertified:
        return model
    cert = getattr(model, "certificate", None)
    certify = f"run `python -m robot_app certify {path}`, or pass --allow-uncertified to run it anyway"
    if not isinstance(cert, dict):
        raise UserError(f"{path}: model has no stability certificate; {certify}")
    if from_file and DIGEST_KEY not in cert:
        raise UserError(f"{path}: model's certificate is not tied to its weights (no digest: written by an older "
                        f"version); {certify}")
    if cert.get("passed") is not True:
        raise UserError(f"{path}: model failed its stability certificate; retrain it or pass --allow-uncertified "
                        "to run it anyway")
    return model


def model_demos(model) -> list:
    """The model's demonstrations in model units (list of (K, 2)), from its provenance; [] if not found."""
    prov = getattr(model, "provenance", {}) or {}
    source = str(prov.get("source", ""))
    demos = prov.get("demos")
    if source.startswith("lasa:"):
        from robot_app.ds.lasa import load_shape

        try:
            return [tr.x for tr in load_shape(source[len("lasa:"):], demos)]
        except UserError:
            return []
    if source and Path(source).is_dir():
        from robot_app.io.demos import demo_index, load_demo_set

        try:
            trajectories, _, files = load_demo_set(source)
        except UserError:
            return []
        by_index = {demo_index(f): tr for f, tr in zip(files, trajectories)}  # demos: the NNN of demo_NNN.npz
        return [by_index[i].x for i in (by_index if demos is None else demos) if i in by_index]  # deleted: skipped
    return []


def default_placement(model, scale=None, goal=None):
    """Where the model sits on the board (see the module docstring)."""
    from robot_app.robot.field import Placement

    goal_model = np.asarray(model.goal, dtype=float)
    if model.units == "m":
        s = 1.0 if scale is None else float(scale)
        return Placement(s, goal_model, goal_model if goal is None else goal)
    from robot_app.ds.stability import METRES_PER_UNIT

    s = LASA_SCALE_M_PER_MM * METRES_PER_UNIT[model.units] / 1e-3 if scale is None else float(scale)
    if goal is not None:
        return Placement(s, goal_model, goal)
    prov = getattr(model, "provenance", {}) or {}
    centre = None
    if str(prov.get("source", "")).startswith("lasa:"):
        from robot_app.ds.lasa import bounding_box_centre, load_shape

        try:  # the recorder centres the bounding box of all the shape's demos
            centre = bounding_box_centre(load_shape(prov["source"][len("lasa:"):]))
        except UserError:
            centre = None
    cert = getattr(model, "certificate", None) or {}
    if centre is None and "box_lo" in cert:
        centre = (np.asarray(cert["box_lo"], dtype=float) + np.asarray(cert["box_hi"], dtype=float)) / 2
    goal_board = np.zeros(2) if centre is None else s * (goal_model - centre)
    return Placement(s, goal_model, goal_board)
