"""The UR10 + Robotiq 2F-85: building it into a scene, looking it up in a model, moving it.

The MJCF files in ``assets/ur10_robotiq/`` are the truth for the physics; this module attaches
them to a scene with :class:`mujoco.MjSpec`, finds joints, actuators, sites and geoms by name, and
provides the low-level motions the executor is made of (joint trajectories within the UR10's
velocity limits, straight Cartesian moves, force-limited closing). Inverse kinematics is the
analytic UR solution of :mod:`ncd_bench.kinematics`.

Frames: ``T_a_b`` is the pose of frame b in frame a (4x4). ``world`` is the table frame (z = 0 on
the table top), ``base`` the UR10's DH frame 0, ``flange`` DH frame 6, ``tcp`` the point midway
between the fingertips with the gripper's GraspNet axes (x approach, y closing).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from ncd_bench import kinematics
from ncd_bench.config import RobotConfig
from ncd_bench.exceptions import AssetError, SimulationError

#: The robot's MJCF files.
ASSETS_DIR = Path(__file__).resolve().parents[1] / "assets" / "ur10_robotiq"
ARM_XML = ASSETS_DIR / "ur10.xml"
GRIPPER_XML = ASSETS_DIR / "robotiq_2f85.xml"
SCENE_XML = ASSETS_DIR / "scene.xml"

#: Name prefixes the attached robot parts get in a scene.
ARM_PREFIX = "ur10/"
GRIPPER_PREFIX = "2f85/"

#: Joint names in the scene, in DH order.
ARM_JOINTS = tuple(f"{ARM_PREFIX}{name}_joint" for name in kinematics.UR10_JOINT_NAMES)
ARM_ACTUATORS = tuple(f"{ARM_PREFIX}{name}" for name in kinematics.UR10_JOINT_NAMES)

#: "Home": facing the table (+x of the world, shoulder pan = pi), tool pointing straight down,
#: elbow up, well inside the joint limits.
HOME_Q = np.array([math.pi, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])

#: Wrist camera mount (D435i on a bracket beside the gripper), in the flange frame [m]: 90 mm off the
#: tool axis along flange y, 100 mm out along the tool axis (so the gripper housing and the
#: fingers stay out of its field of view), looking along the tool axis.
#: MuJoCo cameras look along their -z: xyaxes (1,0,0),(0,-1,0) gives -z_cam = +z_flange.
WRIST_CAMERA_NAME = f"{ARM_PREFIX}wrist_camera"
WRIST_CAMERA_POS = (0.0, 0.09, 0.10)
WRIST_CAMERA_XYAXES = (1.0, 0.0, 0.0, 0.0, -1.0, 0.0)

#: Fraction of the UR10's published joint velocity limits used by planned motions.
DEFAULT_SPEED_FRACTION = 0.5


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by ``yaw`` about z."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def attach_robot(scene: mujoco.MjSpec, cfg: RobotConfig) -> None:
    """Attach the UR10 and the 2F-85 to ``scene`` (a spec of ``scene.xml``), in place.

    The arm's base goes at ``cfg.base_pos`` rotated by ``cfg.base_yaw``; the scene's pedestal is
    moved under it. The gripper's grip force is set from ``cfg.grip_force``.
    """
    arm = mujoco.MjSpec.from_file(str(ARM_XML))
    frame = scene.worldbody.add_frame(pos=list(cfg.base_pos), quat=list(yaw_quat(cfg.base_yaw)))
    scene.attach(arm, frame=frame, prefix=ARM_PREFIX)
    scene.body("pedestal").pos = [cfg.base_pos[0], cfg.base_pos[1], cfg.base_pos[2]]

    if cfg.gripper != "ncd":
        raise AssetError(
            f"robot.gripper '{cfg.gripper}' is not available yet; use 'ncd' (the project's 2F-85)"
        )
    gripper = mujoco.MjSpec.from_file(str(GRIPPER_XML))
    gripper.actuator("fingers").forcerange = [-cfg.grip_force, cfg.grip_force]
    # Payload compensation: the UR controller is told the gripper's mass, as on the real robot.
    for body in gripper.bodies:
        body.gravcomp = 1.0
    scene.attach(gripper, site=scene.site(f"{ARM_PREFIX}attachment_site"), prefix=GRIPPER_PREFIX)


def add_wrist_camera(scene: mujoco.MjSpec) -> mujoco.MjsCamera:
    """Add the wrist camera to the flange body and return it (intrinsics are set by the caller)."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, T_flange_camera()[:3, :3].flatten())
    flange_body = scene.body(f"{ARM_PREFIX}wrist_3_link")
    return flange_body.add_camera(name=WRIST_CAMERA_NAME, pos=list(WRIST_CAMERA_POS), quat=list(quat))


def T_flange_camera() -> np.ndarray:
    """The wrist camera's pose in the flange frame, in MuJoCo's camera convention (looks along -z)."""
    x = np.array(WRIST_CAMERA_XYAXES[:3])
    y = np.array(WRIST_CAMERA_XYAXES[3:])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    T[:3, 3] = WRIST_CAMERA_POS
    return T


def pose_matrix(pos: np.ndarray, mat: np.ndarray) -> np.ndarray:
    """A 4x4 pose from a position and a (3, 3) or flat (9,) rotation matrix."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(mat).reshape(3, 3)
    T[:3, 3] = pos
    return T


@dataclass(frozen=True)
class Robot:
    """Name lookups and kinematic helpers for the robot in a compiled scene model.

    Build with :meth:`Robot.from_model`; all ids refer to that model.
    """

    model: mujoco.MjModel
    qpos_adr: np.ndarray  # (6,) arm joint qpos addresses
    dof_adr: np.ndarray  # (6,) arm joint dof addresses
    actuator_ids: np.ndarray  # (6,) arm actuators
    finger_qpos_adr: np.ndarray  # (2,) left, right
    finger_dof_adr: np.ndarray  # (2,)
    gripper_actuator: int
    width_tendon: int
    tcp_site: int
    flange_site: int
    base_body: int
    pad_geoms: tuple[int, int]  # left, right
    robot_bodies: frozenset[int]  # every body of the arm and the gripper
    T_flange_tcp: np.ndarray

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> Robot:
        def jid(name: str) -> int:
            return model.joint(name).id

        arm_joints = [jid(n) for n in ARM_JOINTS]
        fingers = [jid(f"{GRIPPER_PREFIX}left_finger_joint"), jid(f"{GRIPPER_PREFIX}right_finger_joint")]
        base = model.body(f"{ARM_PREFIX}base").id
        robot_bodies = frozenset(
            b for b in range(model.nbody) if _is_descendant(model, b, base)
        )
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        flange = model.site(f"{ARM_PREFIX}flange").id
        tcp = model.site(f"{GRIPPER_PREFIX}tcp").id
        T_world_flange = pose_matrix(data.site_xpos[flange], data.site_xmat[flange])
        T_world_tcp = pose_matrix(data.site_xpos[tcp], data.site_xmat[tcp])
        return cls(
            model=model,
            qpos_adr=np.array([model.jnt_qposadr[j] for j in arm_joints]),
            dof_adr=np.array([model.jnt_dofadr[j] for j in arm_joints]),
            actuator_ids=np.array([model.actuator(n).id for n in ARM_ACTUATORS]),
            finger_qpos_adr=np.array([model.jnt_qposadr[j] for j in fingers]),
            finger_dof_adr=np.array([model.jnt_dofadr[j] for j in fingers]),
            gripper_actuator=model.actuator(f"{GRIPPER_PREFIX}fingers").id,
            width_tendon=model.tendon(f"{GRIPPER_PREFIX}width").id,
            tcp_site=tcp,
            flange_site=flange,
            base_body=base,
            pad_geoms=(model.geom(f"{GRIPPER_PREFIX}left_pad").id, model.geom(f"{GRIPPER_PREFIX}right_pad").id),
            robot_bodies=robot_bodies,
            T_flange_tcp=np.linalg.inv(T_world_flange) @ T_world_tcp,
        )

    # --- state ------------------------------------------------------------------------------
    def arm_q(self, data: mujoco.MjData) -> np.ndarray:
        return data.qpos[self.qpos_adr].copy()

    def gripper_width(self, data: mujoco.MjData) -> float:
        """Gap between the pads [m] (the ``width`` tendon)."""
        return float(data.ten_length[self.width_tendon])

    def T_world_base(self, data: mujoco.MjData) -> np.ndarray:
        return pose_matrix(data.xpos[self.base_body], data.xmat[self.base_body])

    def T_world_tcp(self, data: mujoco.MjData) -> np.ndarray:
        return pose_matrix(data.site_xpos[self.tcp_site], data.site_xmat[self.tcp_site])

    def T_world_flange(self, data: mujoco.MjData) -> np.ndarray:
        return pose_matrix(data.site_xpos[self.flange_site], data.site_xmat[self.flange_site])

    def set_configuration(self, data: mujoco.MjData, q: np.ndarray, width: float | None = None) -> None:
        """Place the arm (and optionally the fingers) kinematically, at rest, servos holding there.

        For setting up a scene, not for executing grasps (that goes through :meth:`move_joints`).
        """
        data.qpos[self.qpos_adr] = q
        data.qvel[self.dof_adr] = 0.0
        data.ctrl[self.actuator_ids] = q
        if width is not None:
            data.qpos[self.finger_qpos_adr] = width / 2
            data.qvel[self.finger_dof_adr] = 0.0
            data.ctrl[self.gripper_actuator] = width
        mujoco.mj_forward(self.model, data)

    # --- kinematics --------------------------------------------------------------------------
    def ik(
        self,
        data: mujoco.MjData,
        T_world_target: np.ndarray,
        q_seed: np.ndarray | None = None,
        frame: str = "tcp",
    ) -> np.ndarray:
        """Joint solution placing ``frame`` (``tcp`` or ``flange``) at ``T_world_target``.

        Raises:
            UnreachableError: no solution within the joint limits (never an approximation).
        """
        T_flange_tool = {"tcp": self.T_flange_tcp, "flange": np.eye(4)}[frame]
        T_base_target = np.linalg.inv(self.T_world_base(data)) @ T_world_target
        seed = self.arm_q(data) if q_seed is None else q_seed
        return kinematics.solve_ik(T_base_target, q_seed=seed, T_flange_tool=T_flange_tool)

    # --- motion ------------------------------------------------------------------------------
    def servo_gains(self) -> tuple[np.ndarray, np.ndarray]:
        """(kp, kv) of the arm's position servos, as compiled."""
        kp = self.model.actuator_gainprm[self.actuator_ids, 0]
        kv = -self.model.actuator_biasprm[self.actuator_ids, 2]
        return kp, kv

    def command_arm(self, data: mujoco.MjData, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        """Servo towards ``q``; with ``qd``, velocity feed-forward removes the servo's lag.

        A position servo ``kp (u - q) - kv qdot`` lags a moving reference by ``kv qd / kp``;
        commanding ``u = q + kv qd / kp`` cancels it.
        """
        u = np.asarray(q, dtype=float)
        if qd is not None:
            kp, kv = self.servo_gains()
            u = u + kv / kp * qd
        data.ctrl[self.actuator_ids] = u


def joint_trajectory(
    q_start: np.ndarray, q_goal: np.ndarray, dt: float, speed_fraction: float = DEFAULT_SPEED_FRACTION
) -> tuple[np.ndarray, np.ndarray]:
    """A minimum-jerk joint trajectory from ``q_start`` to ``q_goal`` sampled every ``dt``.

    The duration is the shortest for which no joint exceeds ``speed_fraction`` of its published
    velocity limit (a minimum-jerk profile peaks at 1.875 x the mean speed).

    Returns:
        (q, qd): arrays of shape (T, 6).
    """
    delta = np.asarray(q_goal, float) - np.asarray(q_start, float)
    vmax = np.asarray(kinematics.UR10_LIMITS.velocity) * speed_fraction
    duration = max(float(np.max(1.875 * np.abs(delta) / vmax)), 2 * dt)
    n = int(math.ceil(duration / dt))
    s = np.arange(1, n + 1) / n
    blend = 10 * s**3 - 15 * s**4 + 6 * s**5
    dblend = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
    return q_start + blend[:, None] * delta, dblend[:, None] * delta


StepCallback = Callable[[mujoco.MjData], bool | None]


def step(model: mujoco.MjModel, data: mujoco.MjData, n: int = 1, callback: StepCallback | None = None) -> bool:
    """Advance physics ``n`` steps; stop early (return True) when ``callback`` returns True.

    Raises:
        SimulationError: the state became NaN or velocities ran away (a physics blow-up).
    """
    for _ in range(n):
        mujoco.mj_step(model, data)
        if callback is not None and callback(data):
            return True
    check_state(data)
    return False


def check_state(data: mujoco.MjData, max_speed: float = 100.0) -> None:
    """Raise :class:`SimulationError` on a NaN state or a runaway velocity."""
    if not np.all(np.isfinite(data.qpos)) or not np.all(np.isfinite(data.qvel)):
        raise SimulationError(f"physics diverged at t = {data.time:.3f} s: NaN in the state")
    if data.qvel.size and float(np.max(np.abs(data.qvel))) > max_speed:
        raise SimulationError(
            f"physics diverged at t = {data.time:.3f} s: speed {np.max(np.abs(data.qvel)):.1f} > {max_speed}"
        )


def move_joints(
    robot: Robot,
    data: mujoco.MjData,
    q_goal: np.ndarray,
    speed_fraction: float = DEFAULT_SPEED_FRACTION,
    settle_time: float = 0.1,
    callback: StepCallback | None = None,
) -> bool:
    """Drive the arm to ``q_goal`` along a minimum-jerk trajectory, with physics.

    Returns True when ``callback`` stopped the motion early (e.g. on a contact).
    """
    model = robot.model
    dt = model.opt.timestep
    q_path, qd_path = joint_trajectory(robot.arm_q(data), q_goal, dt, speed_fraction)
    for q, qd in zip(q_path, qd_path):
        robot.command_arm(data, q, qd)
        if step(model, data, 1, callback):
            return True
    robot.command_arm(data, q_goal)
    return step(model, data, int(settle_time / dt), callback)


def follow_joint_path(
    robot: Robot,
    data: mujoco.MjData,
    q_path: np.ndarray,
    duration: float,
    settle_time: float = 0.1,
    callback: StepCallback | None = None,
) -> bool:
    """Track a dense joint path (e.g. IK of a straight Cartesian line) over ``duration`` seconds.

    The path is resampled linearly in time with finite-difference velocity feed-forward.
    Returns True when ``callback`` stopped the motion early.
    """
    model = robot.model
    dt = model.opt.timestep
    n = max(int(math.ceil(duration / dt)), 1)
    s_knots = np.linspace(0.0, 1.0, len(q_path))
    # Minimum-jerk timing along the path: starts and ends at rest.
    s = np.arange(1, n + 1) / n
    blend = 10 * s**3 - 15 * s**4 + 6 * s**5
    q_t = np.column_stack([np.interp(blend, s_knots, q_path[:, j]) for j in range(6)])
    qd_t = np.gradient(q_t, dt, axis=0)
    for q, qd in zip(q_t, qd_t):
        robot.command_arm(data, q, qd)
        if step(model, data, 1, callback):
            return True
    robot.command_arm(data, q_path[-1])
    return step(model, data, int(settle_time / dt), callback)


def _is_descendant(model: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0:
        if body == ancestor:
            return True
        body = model.body_parentid[body]
    return body == ancestor


def close_gripper(
    robot: Robot,
    data: mujoco.MjData,
    speed: float,
    max_time: float = 1.5,
    callback: StepCallback | None = None,
) -> float:
    """Close the fingers at ``speed`` [m/s] until they stall on an object or meet; returns the width.

    The width target ramps down at the closing speed; once the fingers stop moving it jumps to 0,
    so the servo saturates and squeezes with the configured grip force (the actuator's force limit).
    """
    model = robot.model
    dt = model.opt.timestep
    target = robot.gripper_width(data)
    stalled_steps = 0
    for _ in range(int(max_time / dt)):
        target = max(target - speed * dt, 0.0)
        data.ctrl[robot.gripper_actuator] = target
        if step(model, data, 1, callback):
            break
        moving = float(np.max(np.abs(data.qvel[robot.finger_dof_adr]))) > 1e-3
        stalled_steps = 0 if moving else stalled_steps + 1
        # Stalled for 20 ms with the target well past the fingers: we are squeezing something.
        if stalled_steps * dt > 0.02 and robot.gripper_width(data) - target > 0.002:
            break
        if target == 0.0 and not moving:
            break
    data.ctrl[robot.gripper_actuator] = 0.0
    step(model, data, int(0.15 / dt), callback)
    return robot.gripper_width(data)


def open_gripper(robot: Robot, data: mujoco.MjData, width: float, max_time: float = 1.0) -> float:
    """Open to ``width`` [m] and wait until the fingers get there (or ``max_time``)."""
    model = robot.model
    dt = model.opt.timestep
    data.ctrl[robot.gripper_actuator] = width
    for _ in range(int(max_time / dt)):
        step(model, data, 1)
        if abs(robot.gripper_width(data) - width) < 5e-4:
            break
    return robot.gripper_width(data)
