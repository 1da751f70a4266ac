"""Bodies of the cell that every PyBullet world of it shares (physics, video, live window).

Only pybullet here: the live window imports this without the kinematics or SciPy, so that it
opens fast.
"""

from robot_app.sim.quiet import quiet_c_output

with quiet_c_output():
    import pybullet as p

BOARD_RGBA = (0.97, 0.97, 0.95, 1.0)
STAND_RGBA = (0.35, 0.35, 0.38, 1.0)
STAND_HALF_WIDTH_M = 0.02


def add_board(client, box: dict) -> int:
    """The whiteboard box (`robot_app.sim.scene.board_box`) and its stand; returns the box's body id."""
    col = client.createCollisionShape(p.GEOM_BOX, halfExtents=box["half_extents"])
    vis = client.createVisualShape(p.GEOM_BOX, halfExtents=box["half_extents"], rgbaColor=list(BOARD_RGBA))
    body = client.createMultiBody(0.0, col, vis, basePosition=box["center"], baseOrientation=box["quat"])
    _add_board_stand(client, box["back"])
    return body


def _add_board_stand(client, back_world) -> None:
    """A visual-only post from the floor to the back of the board (no collision, no physics)."""
    height = float(back_world[2])
    if height <= 0.05:
        return
    half = STAND_HALF_WIDTH_M
    vis = client.createVisualShape(p.GEOM_BOX, halfExtents=[half, half, height / 2], rgbaColor=list(STAND_RGBA))
    client.createMultiBody(0.0, -1, vis, basePosition=[float(back_world[0]), float(back_world[1]), height / 2])
