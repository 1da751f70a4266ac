"""The simulated cell: a fixed-base Franka Panda holding a pen in front of a whiteboard.

World frame = robot base frame (``panda_link0`` at the origin). The pen is a link added to
pybullet_data's Panda URDF (a generated copy, meshes referenced by absolute path) with its
frame at the writing point, `pen_offset_m` beyond ``panda_hand`` along the hand's z axis; its
only collision shape is a small ball ending at that point. The board is a static box whose
front face is the board plane. `Scene.reset` rebuilds the world, so episodes are deterministic.

Control modes
-------------
- *compliant* (`set_compliant`): motors off, gravity (and Coriolis) compensated by torque
  control every step, light viscous joint friction: the arm of a real Franka in teaching mode.
- *velocity* (`set_joint_velocities`): PyBullet VELOCITY_CONTROL of the seven arm joints.
"""

import hashlib
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from robot_app.sim.quiet import quiet_c_output

with quiet_c_output():
    import pybullet as p
    import pybullet_data
    from pybullet_utils.bullet_client import BulletClient

from robot_app.errors import UserError
from robot_app.geometry import BoardFrame, upright_board_transform
from robot_app.io.atomic import write_bytes_atomic
from robot_app.io.calibration import load_calibration
from robot_app.sim.bodies import add_board
from robot_app.sim_defaults import BOARD_CENTER_M, BOARD_SIZE_M, BOARD_TILT_DEG
from robot_app.robot.kinematics import (
    ARM_JOINTS,
    FINGER_JOINTS,
    FINGER_OPENING_M,
    HAND_FRAME,
    PEN_OFFSET_M,
    TIP_FRAME,
    panda_urdf_path,
)

PEN_TIP_RADIUS_M = 0.002  # radius of the pen's ball tip, m
PEN_RADIUS_M = 0.007  # visual radius of the pen body, m
PEN_LENGTH_M = 0.14  # visual length of the pen body ending at the tip, m
PEN_MASS_KG = 0.02
SOLVER_ITERATIONS = 50  # fewer lets constraints and contacts drift (measured)
ARM_FRICTION_NM_S = 0.5  # viscous joint friction in compliant mode, N m s / rad
FINGER_FORCE_N = 20.0
# A posture with the pen roughly perpendicular to the default board, used before any IK.
Q_START_RAD = (0.0, -0.3, 0.0, -2.0, 0.0, 1.9, 0.785)


def default_board() -> BoardFrame:
    """The default whiteboard: 0.5 x 0.4 m, centre 0.75 m high, tilted back 20 degrees."""
    return BoardFrame(upright_board_transform(BOARD_CENTER_M, BOARD_TILT_DEG), BOARD_SIZE_M)


@dataclass
class SceneConfig:
    """What the simulated cell looks like."""

    board: BoardFrame = field(default_factory=default_board)  # the physical board (simulator truth)
    board_thickness_m: float = 0.02  # the box behind the board plane, m
    pen_offset_m: float = PEN_OFFSET_M  # pen tip beyond panda_hand, m
    sim_hz: float = 1000.0  # physics rate, Hz
    gui: bool = False  # open PyBullet's GUI (needs a display)

    def __post_init__(self):
        if not self.sim_hz > 0:
            raise ValueError(f"sim_hz must be positive, got {self.sim_hz}")
        if not 0.05 <= self.pen_offset_m <= 0.5:
            raise ValueError(f"pen_offset_m {self.pen_offset_m} outside 0.05..0.5 m")


def _pen_urdf_text(pen_offset_m: float, light: bool = False) -> str:
    """pybullet_data's Panda URDF plus a pen link rigidly fixed to panda_hand.

    `light` draws every link with its (25x smaller) collision mesh: a window loads it in
    0.5 s instead of 4-9 s, which is what a live view needs; the physics never uses it.
    """
    meshes = Path(pybullet_data.getDataPath()) / "franka_panda" / "meshes"
    text = panda_urdf_path().read_text()
    if light:
        text = text.replace("package://meshes/visual/", "package://meshes/collision/")
    text = text.replace("package://meshes/", f"{meshes}/")
    r, L = PEN_TIP_RADIUS_M, PEN_LENGTH_M
    pen = f"""
  <link name="{TIP_FRAME}">
    <inertial><origin xyz="0 0 {-L / 2}"/><mass value="{PEN_MASS_KG}"/>
      <inertia ixx="3e-5" ixy="0" ixz="0" iyy="3e-5" iyz="0" izz="1e-6"/></inertial>
    <visual><origin xyz="0 0 {-L / 2 - r}"/>
      <geometry><cylinder radius="{PEN_RADIUS_M}" length="{L - 2 * r}"/></geometry>
      <material name="pen_blue"><color rgba="0.1 0.2 0.8 1"/></material></visual>
    <visual><origin xyz="0 0 {-r}"/><geometry><sphere radius="{r}"/></geometry>
      <material name="pen_blue"/></visual>
    <collision><origin xyz="0 0 {-r}"/><geometry><sphere radius="{r}"/></geometry></collision>
  </link>
  <joint name="pen_joint" type="fixed">
    <parent link="{HAND_FRAME}"/><child link="{TIP_FRAME}"/>
    <origin rpy="0 0 0" xyz="0 0 {pen_offset_m}"/>
  </joint>
</robot>"""
    return text.replace("</robot>", pen, 1)


def pen_urdf_path(pen_offset_m: float = PEN_OFFSET_M, light: bool = False) -> Path:
    """Write (once) and return the Panda-with-pen URDF in the temp folder (`light`: see `_pen_urdf_text`)."""
    text = _pen_urdf_text(pen_offset_m, light)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / "robot_app" / f"panda_pen_{digest}.urdf"
    if not path.is_file():
        write_bytes_atomic(path, text.encode())
    return path


def quat_from_matrix(R) -> list:
    """PyBullet quaternion (x, y, z, w) of a rotation matrix (3, 3)."""
    return Rotation.from_matrix(np.asarray(R, dtype=float)).as_quat().tolist()


def matrix_from_quat(quat) -> np.ndarray:
    """Rotation matrix (3, 3) of a PyBullet quaternion (x, y, z, w)."""
    return np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)


def board_box(board: BoardFrame, thickness_m: float) -> dict:
    """Where the whiteboard's box goes: half extents (3,), centre (3,) and quaternion, as plain lists.

    The box's front face is the board plane; `robot_app.sim.bodies.add_board` builds it.
    """
    center = board.origin_world - board.normal_world * thickness_m / 2
    return {"half_extents": [board.size_m[0] / 2, board.size_m[1] / 2, thickness_m / 2],
            "center": center.tolist(), "quat": quat_from_matrix(board.R_world_board),
            "back": (center - board.R_world_board[:, 2] * thickness_m).tolist()}

class Scene:
    """The PyBullet world of one cell; call `reset` at the start of every episode.

    Parameters
    ----------
    config : SceneConfig, optional

    Attributes
    ----------
    robot, board_body : int
        PyBullet body ids.
    arm_idx : list of int
        PyBullet joint indices of ``panda_joint1..7`` (mapped by name).
    tip_link : int
        Link index of the pen (its URDF frame is the pen tip).
    """

    def __init__(self, config: SceneConfig = None):
        self.config = config or SceneConfig()
        if self.config.gui and not os.environ.get("DISPLAY"):
            raise UserError("--gui needs a display (DISPLAY is not set); run headless without --gui")
        with quiet_c_output():
            self.client = BulletClient(connection_mode=p.GUI if self.config.gui else p.DIRECT)
        self._cid = self.client._client  # per-tick calls skip BulletClient's per-access wrapper (~3 us each)
        self.urdf_path = pen_urdf_path(self.config.pen_offset_m)
        self.reset()

    # ----- world -----------------------------------------------------------------------
    def reset(self, q_rad=Q_START_RAD) -> None:
        """Rebuild the world from scratch with the arm at `q_rad` (7,) at rest, compliant off."""
        c = self.client
        self._fresh_state = None
        c.resetSimulation()
        c.setGravity(0.0, 0.0, -9.81)
        c.setTimeStep(1.0 / self.config.sim_hz)
        c.setPhysicsEngineParameter(numSolverIterations=SOLVER_ITERATIONS, deterministicOverlappingPairs=1)
        c.setAdditionalSearchPath(pybullet_data.getDataPath())
        c.loadURDF("plane.urdf", [0.0, 0.0, 0.0])
        self.robot = c.loadURDF(str(self.urdf_path), [0.0, 0.0, 0.0], useFixedBase=True,
                                flags=p.URDF_USE_INERTIA_FROM_FILE)
        self._map_joints()
        self.board_body = add_board(c, board_box(self.config.board, self.config.board_thickness_m))
        self.hand_constraint = None
        self.compliant = False
        self.step_count = 0
        self.set_pen_board_collision(False)
        self.set_joint_state(q_rad)
        self.set_joint_velocities(np.zeros(7))

    def restart(self, q_rad) -> None:
        """`reset` without rebuilding: the world as it was just after the last rebuild, arm at `q_rad`.

        PyBullet's saveState / restoreState bring back every body's state and the contact
        cache, so what follows does not depend on what ran before (~20x cheaper than `reset`).
        """
        if self._fresh_state is None:
            self.reset(q_rad)
            self._fresh_state = self.client.saveState()
            return
        self.release_pen()
        self.client.restoreState(stateId=self._fresh_state)
        self.compliant = False
        self.step_count = 0
        self.set_joint_state(q_rad)
        self.set_joint_velocities(np.zeros(7))

    def _map_joints(self) -> None:
        c = self.client
        joints, links = {}, {}
        for j in range(c.getNumJoints(self.robot)):
            info = c.getJointInfo(self.robot, j)
            joints[info[1].decode()] = j
            links[info[12].decode()] = j
        self.arm_idx = [joints[name] for name in ARM_JOINTS]
        self.finger_idx = [joints[name] for name in FINGER_JOINTS]
        self.tip_link = links[TIP_FRAME]
        self.all_links = sorted(links.values())
        # calculateJacobian / calculateInverseDynamics want every movable joint
        self.movable_idx = [j for j in range(c.getNumJoints(self.robot))
                            if c.getJointInfo(self.robot, j)[2] != p.JOINT_FIXED]
        self._arm_cols = [self.movable_idx.index(j) for j in self.arm_idx]  # arm joints among the movable ones

    def close(self) -> None:
        """Disconnect from the physics server."""
        if self.client is not None:
            self.client.disconnect()
            self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ----- joint I/O -----------------------------------------------------------------------
    @property
    def dt_s(self) -> float:
        return 1.0 / self.config.sim_hz

    @property
    def time_s(self) -> float:
        """Simulated time since the last `reset`, s."""
        return self.step_count / self.config.sim_hz

    def set_joint_state(self, q_rad, dq_rad_s=None) -> None:
        """Teleport the arm to joint angles (7,) and velocities (7,) (default zero)."""
        dq = np.zeros(7) if dq_rad_s is None else np.asarray(dq_rad_s, dtype=float)
        for j, qi, dqi in zip(self.arm_idx, np.asarray(q_rad, dtype=float), dq):
            self.client.resetJointState(self.robot, j, float(qi), float(dqi))
        for j in self.finger_idx:
            self.client.resetJointState(self.robot, j, FINGER_OPENING_M, 0.0)
        self.client.setJointMotorControlArray(self.robot, self.finger_idx, p.POSITION_CONTROL,
                                              targetPositions=[FINGER_OPENING_M] * 2,
                                              forces=[FINGER_FORCE_N] * 2)

    def joint_state(self):
        """Measured arm joint angles (7,) rad and velocities (7,) rad/s."""
        states = p.getJointStates(self.robot, self.arm_idx, physicsClientId=self._cid)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def _movable_state(self):
        states = self.client.getJointStates(self.robot, self.movable_idx)
        return [s[0] for s in states], [s[1] for s in states]

    def tip_pose(self) -> np.ndarray:
        """Pen tip pose ``T_world_tip`` (4, 4) from PyBullet (the pen link's URDF frame)."""
        state = self.client.getLinkState(self.robot, self.tip_link, computeForwardKinematics=True)
        T = np.eye(4)
        T[:3, :3] = matrix_from_quat(state[5])
        T[:3, 3] = state[4]
        return T

    def tip_jacobian(self) -> np.ndarray:
        """PyBullet's Jacobian (6, 7) of the pen tip point (rows v, omega) at the current state."""
        q, _ = self._movable_state()
        zeros = [0.0] * len(q)
        Jv, Jw = self.client.calculateJacobian(self.robot, self.tip_link, [0.0, 0.0, 0.0], q, zeros, zeros)
        return np.vstack([np.array(Jv)[:, self._arm_cols], np.array(Jw)[:, self._arm_cols]])

    # ----- control -----------------------------------------------------------------------
    def set_compliant(self, enabled: bool = True) -> None:
        """Teaching mode: arm motors off, gravity compensation by torque control each step."""
        self.compliant = enabled
        if enabled:
            self.client.setJointMotorControlArray(self.robot, self.arm_idx, p.VELOCITY_CONTROL, forces=[0.0] * 7)

    def set_joint_velocities(self, dq_rad_s, max_force_n_m=87.0) -> None:
        """VELOCITY_CONTROL targets (7,) rad/s for the arm (leaves compliant mode)."""
        self.compliant = False
        p.setJointMotorControlArray(self.robot, self.arm_idx, p.VELOCITY_CONTROL,
                                    targetVelocities=np.asarray(dq_rad_s, dtype=float).tolist(),
                                    forces=[float(max_force_n_m)] * 7, physicsClientId=self._cid)

    def _apply_gravity_compensation(self) -> None:
        q, dq = self._movable_state()
        tau = self.client.calculateInverseDynamics(self.robot, q, dq, [0.0] * len(q))
        torques = np.array(tau)[self._arm_cols] - ARM_FRICTION_NM_S * np.array(dq)[self._arm_cols]
        self.client.setJointMotorControlArray(self.robot, self.arm_idx, p.TORQUE_CONTROL, forces=torques.tolist())

    def step(self, n: int = 1) -> None:
        """Advance the physics by `n` steps of ``1 / sim_hz`` s."""
        for _ in range(n):
            if self.compliant:
                self._apply_gravity_compensation()
            p.stepSimulation(physicsClientId=self._cid)
            self.step_count += 1

    # ----- the virtual hand -----------------------------------------------------------------
    def grab_pen(self, max_force_n: float) -> None:
        """Attach a virtual hand (a fixed constraint to the world) to the pen at its current pose.

        The hand keeps the pen's current orientation until `move_hand` is given another.
        """
        T = self.tip_pose()
        # constraint frames are relative to the link's centre of mass, not its URDF frame
        state = self.client.getLinkState(self.robot, self.tip_link)
        pos_com_tip, quat_com_tip = self.client.invertTransform(state[2], state[3])
        self.hand_quat = quat_from_matrix(T[:3, :3])
        self.hand_max_force_n = float(max_force_n)
        self.hand_constraint = self.client.createConstraint(
            self.robot, self.tip_link, -1, -1, p.JOINT_FIXED, [0.0, 0.0, 0.0], pos_com_tip,
            T[:3, 3].tolist(), parentFrameOrientation=quat_com_tip, childFrameOrientation=self.hand_quat)
        self.move_hand(T[:3, 3])

    def move_hand(self, p_world, R_world_hand=None) -> None:
        """Move the virtual hand to position (3,) m (and orientation (3, 3) if given).

        The pen follows through the constraint, whose force is capped at the grab's `max_force_n`.
        """
        if R_world_hand is not None:
            self.hand_quat = quat_from_matrix(R_world_hand)
        self.client.changeConstraint(self.hand_constraint, jointChildPivot=[float(x) for x in p_world],
                                     jointChildFrameOrientation=self.hand_quat, maxForce=self.hand_max_force_n)

    def release_pen(self) -> None:
        """Remove the virtual hand."""
        if self.hand_constraint is not None:
            self.client.removeConstraint(self.hand_constraint)
            self.hand_constraint = None

    # ----- contact -------------------------------------------------------------------------
    def set_pen_board_collision(self, enabled: bool) -> None:
        """Enable or filter out collisions between the robot (pen included) and the board.

        Recording and execution hold the tip on the plane kinematically with collisions
        filtered (pressing a rigid pen into a rigid board gives forces of 100s of N and
        sticking); calibration enables them to detect the touch.
        """
        for link in [-1] + self.all_links:
            self.client.setCollisionFilterPair(self.robot, self.board_body, link, -1, int(enabled))

    def pen_board_contact_force_n(self) -> float:
        """Total normal force of the pen tip on the board now, N (0 without contact)."""
        contacts = self.client.getContactPoints(self.robot, self.board_body, self.tip_link, -1)
        return float(sum(c[9] for c in contacts))


def load_calibration_for_sim(path):
    """The calibration and a scene config of the cell it was measured in."""
    cal = load_calibration(path)
    config = SceneConfig(board=cal.sim_board or default_board(), pen_offset_m=cal.pen_offset_m)
    return cal, config
