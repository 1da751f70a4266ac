"""Panda + pen kinematics with Pinocchio: forward kinematics and the pen tip's frame Jacobian.

The model is pybullet_data's ``franka_panda/panda.urdf`` with the two finger joints locked,
plus a ``pen_tip`` frame `pen_offset_m` beyond ``panda_hand`` along the hand's z axis (the
pen's writing point; the frame's z axis points out of the pen). The world frame is the robot
base ``panda_link0``. Joints are ordered ``panda_joint1 .. panda_joint7`` by name.
"""

import hashlib
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

PEN_OFFSET_M = 0.185  # pen tip beyond the panda_hand frame along its z axis, m
ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
FINGER_OPENING_M = 0.01  # finger joint position while holding the pen, m
HAND_FRAME = "panda_hand"
TIP_FRAME = "pen_tip"
URDF_RELATIVE = "franka_panda/panda.urdf"


def panda_urdf_path() -> Path:
    """Path of pybullet_data's Panda URDF (pybullet_data is a plain data package)."""
    import pybullet_data  # data files only; does not import the simulator

    return Path(pybullet_data.getDataPath()) / URDF_RELATIVE


@lru_cache(maxsize=None)
def urdf_sha256(path=None) -> str:
    """SHA-256 of the URDF file, for provenance in metadata."""
    return hashlib.sha256(Path(path or panda_urdf_path()).read_bytes()).hexdigest()


def _build_model(urdf_path: Path, pen_offset_m: float):
    full = pin.buildModelFromUrdf(str(urdf_path))
    locked = [full.getJointId(name) for name in FINGER_JOINTS]
    q_ref = pin.neutral(full)
    for jid in locked:
        q_ref[full.joints[jid].idx_q] = FINGER_OPENING_M
    model = pin.buildReducedModel(full, locked, q_ref)
    names = [model.names[i] for i in range(1, model.njoints)]
    if tuple(names) != ARM_JOINTS:
        raise RuntimeError(f"{urdf_path}: unexpected arm joints {names}")
    hand = model.frames[model.getFrameId(HAND_FRAME)]
    placement = hand.placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, pen_offset_m]))
    model.addFrame(pin.Frame(TIP_FRAME, hand.parentJoint, hand.parentFrame, placement, pin.FrameType.OP_FRAME))
    return model


class PandaKinematics:
    """Pinocchio model of the Panda arm holding a pen.

    Parameters
    ----------
    pen_offset_m : float
        Distance of the pen tip beyond ``panda_hand`` along its z axis, m.
    urdf_path : path, optional
        URDF to load (default: pybullet_data's Panda).

    Attributes
    ----------
    q_lower_rad, q_upper_rad, dq_max_rad_s : ndarray (7,)
        Joint limits from the URDF.
    """

    def __init__(self, pen_offset_m: float = PEN_OFFSET_M, urdf_path=None):
        self.urdf_path = Path(urdf_path or panda_urdf_path())
        self.pen_offset_m = float(pen_offset_m)
        self.model = _build_model(self.urdf_path, self.pen_offset_m)
        self.data = self.model.createData()
        self.tip_id = self.model.getFrameId(TIP_FRAME)
        self.q_lower_rad = self.model.lowerPositionLimit.copy()
        self.q_upper_rad = self.model.upperPositionLimit.copy()
        self.dq_max_rad_s = self.model.velocityLimit.copy()

    def tip_pose(self, q_rad) -> np.ndarray:
        """Pen tip pose ``T_world_tip`` (4, 4) at joint angles `q_rad` (7,)."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q_rad, dtype=float))
        return self.data.oMf[self.tip_id].homogeneous.copy()

    def tip_position(self, q_rad) -> np.ndarray:
        """Pen tip position in the world (3,), m."""
        return self.tip_pose(q_rad)[:3, 3]

    def tip_positions(self, Q_rad) -> np.ndarray:
        """Pen tip positions (K, 3) for joint angles (K, 7)."""
        return np.array([self.tip_position(q) for q in np.asarray(Q_rad, dtype=float)])

    def jacobian(self, q_rad) -> np.ndarray:
        """Pen tip frame Jacobian (6, 7), ``LOCAL_WORLD_ALIGNED``: rows (v_xyz m/s, omega_xyz rad/s)."""
        return self.pose_and_jacobian(q_rad)[1]

    def pose_and_jacobian(self, q_rad):
        """``(T_world_tip (4, 4), J (6, 7))`` from one kinematics pass."""
        q = np.asarray(q_rad, dtype=float)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        J = pin.getFrameJacobian(self.model, self.data, self.tip_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        return self.data.oMf[self.tip_id].homogeneous.copy(), J.copy()

    def tip_velocity(self, q_rad, dq_rad_s) -> np.ndarray:
        """Linear velocity of the pen tip in the world (3,), m/s, as ``J_v(q) dq``."""
        return self.jacobian(q_rad)[:3] @ np.asarray(dq_rad_s, dtype=float)

    def joint_margin_rad(self, q_rad) -> np.ndarray:
        """Distance of each joint (..., 7) to its nearer URDF limit, rad (negative: beyond)."""
        q = np.asarray(q_rad, dtype=float)
        return np.minimum(q - self.q_lower_rad, self.q_upper_rad - q)
