"""Multi-view capture with the wrist camera: plan view poses, render depth, fuse a point cloud.

As in the paper's real-robot set-up (a wrist-mounted RealSense D435i whose depth images are fused
with KinectFusion), the arm brings the wrist camera to several viewpoints on a ring above the
workspace, each depth image gets the D435i-like noise model, and the views are fused
(:mod:`ncd_bench.fusion`) into one world-frame cloud cropped to the workspace.

The arm is placed at each view configuration kinematically: the objects are at rest and the views
are high above them, so moving there with physics would give the same images while costing about
a second of simulated motion per view. The arm state is restored afterwards, so a capture never
changes the scene.

What a capture gives, :class:`~ncd_bench.observation.Observation` and its views, is
:mod:`ncd_bench.observation`'s (plain data, no MuJoCo).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from ncd_bench.camera_model import DepthNoiseConfig, apply_depth_noise
from ncd_bench.config import CameraConfig
from ncd_bench.exceptions import UnreachableError
from ncd_bench.fusion import fuse_views
from ncd_bench.observation import Observation, View
from ncd_bench.rendering import DepthRenderer, camera_pose
from ncd_bench.robot import HOME_Q, WRIST_CAMERA_NAME, Robot, T_flange_camera
from ncd_bench.scene import Scene, depth_noise_overrides


def view_camera_poses(cfg: CameraConfig) -> list[np.ndarray]:
    """World poses of the wrist camera (MuJoCo convention: looks along -z, y up) for each view.

    The viewpoints lie on a ring of radius ``view_radius`` at height ``view_height`` around
    ``target``, all looking at ``target``; with one view the camera looks straight down.
    """
    target = np.asarray(cfg.target, dtype=float)
    poses = []
    for i in range(cfg.views):
        if cfg.views == 1:
            eye = target + np.array([1e-3, 0.0, cfg.view_height - target[2]])
        else:
            angle = 2 * math.pi * i / cfg.views + math.pi / cfg.views
            eye = np.array(
                [
                    target[0] + cfg.view_radius * math.cos(angle),
                    target[1] + cfg.view_radius * math.sin(angle),
                    cfg.view_height,
                ]
            )
        back = eye - target  # camera +z points away from what it looks at
        back /= np.linalg.norm(back)
        right = np.cross([0.0, 0.0, 1.0], back)
        right /= np.linalg.norm(right)
        up = np.cross(back, right)
        T = np.eye(4)
        T[:3, :3] = np.column_stack([right, up, back])
        T[:3, 3] = eye
        poses.append(T)
    return poses


def _roll(angle: float) -> np.ndarray:
    """Rotation about the camera's optical axis."""
    T = np.eye(4)
    c, s = math.cos(angle), math.sin(angle)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def plan_views(scene: Scene) -> list[np.ndarray]:
    """Arm configurations that put the wrist camera at each view pose.

    The roll of the camera about its optical axis is free; of the four quarter-turn rolls the
    reachable one closest to the home configuration is used.

    Raises:
        UnreachableError: a view pose cannot be reached with any roll.
    """
    robot, data = scene.robot, scene.data
    T_camera_flange = np.linalg.inv(T_flange_camera())
    configs = []
    for k, T_world_cam in enumerate(view_camera_poses(scene.task.camera)):
        best: tuple[float, np.ndarray] | None = None
        for roll in (0.0, math.pi / 2, math.pi, -math.pi / 2):
            T_world_flange = T_world_cam @ _roll(roll) @ T_camera_flange
            try:
                q = robot.ik(data, T_world_flange, HOME_Q, frame="flange")
            except UnreachableError:
                continue
            cost = float(np.sum(np.square(q - HOME_Q)))
            if best is None or cost < best[0]:
                best = (cost, q)
        if best is None:
            raise UnreachableError(
                f"camera view {k} at {T_world_cam[:3, 3].round(3).tolist()} is out of the arm's reach; "
                "lower camera.view_radius or camera.view_height"
            )
        configs.append(best[1])
    return configs


class WristCamera:
    """The wrist camera of one scene: renders, adds noise, fuses. Close it (or use ``with``).

    Args:
        scene: The scene (its task's ``camera`` section sets views, fusion and noise).
        backend: Depth render backend.
        rgb: Also render colour images.
        noise: Depth noise on or off, overriding the task's ``camera.noise`` (None: the task's).
            The evaluations use it to capture the same views without noise.
    """

    def __init__(
        self, scene: Scene, backend: str = "auto", rgb: bool = True, noise: bool | None = None
    ) -> None:
        self.scene = scene
        self.cfg = scene.task.camera
        self.renderer = DepthRenderer(scene.model, scene.intrinsics, backend=backend)
        self.noise = DepthNoiseConfig(
            enabled=self.cfg.noise if noise is None else noise,
            **depth_noise_overrides(getattr(scene, "variation", {})),
        )
        try:
            self.view_configs = plan_views(scene)
        except BaseException:  # an unreachable view: no GL context left open
            self.renderer.close()
            raise
        self.rgb = rgb

    def __enter__(self) -> WristCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.renderer.close()

    def capture(self, rng: np.random.Generator) -> Observation:
        """Capture every view, fuse them, and restore the arm; the scene is left unchanged."""
        scene, robot, data = self.scene, self.scene.robot, self.scene.data
        saved = _ArmState.save(robot, data)
        views = []
        try:
            for q in self.view_configs:
                robot.set_configuration(data, q)
                depth = self.renderer.render_depth(data, WRIST_CAMERA_NAME)
                if self.noise.enabled:
                    depth = apply_depth_noise(depth, self.noise, rng)
                rgb = self.renderer.render_rgb(data, WRIST_CAMERA_NAME) if self.rgb else None
                views.append(
                    View(
                        depth=depth.astype(np.float32),
                        rgb=rgb,
                        T_world_camera=camera_pose(scene.model, data, WRIST_CAMERA_NAME),
                        arm_q=q.copy(),
                    )
                )
        finally:
            saved.restore(robot, data)
        cloud = fuse_views(
            [v.depth for v in views],
            scene.intrinsics,
            [v.T_world_camera for v in views],
            bounds=np.asarray(self.cfg.workspace),
            voxel_size=self.cfg.voxel_size,
            method=self.cfg.fusion,
        ).crop(np.asarray(self.cfg.workspace))
        return Observation(views=tuple(views), intrinsics=scene.intrinsics, cloud=cloud)


@dataclass(frozen=True)
class _ArmState:
    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray

    @classmethod
    def save(cls, robot: Robot, data: mujoco.MjData) -> _ArmState:
        return cls(
            data.qpos[robot.qpos_adr].copy(), data.qvel[robot.dof_adr].copy(), data.ctrl.copy()
        )

    def restore(self, robot: Robot, data: mujoco.MjData) -> None:
        data.qpos[robot.qpos_adr] = self.qpos
        data.qvel[robot.dof_adr] = self.qvel
        data.ctrl[:] = self.ctrl
        mujoco.mj_forward(robot.model, data)
