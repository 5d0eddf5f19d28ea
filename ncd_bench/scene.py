"""Clutter scenes: objects dropped (``pile``) or stood upright (``packed``) on the table.

A scene is built once per seed with :class:`mujoco.MjSpec`: ``scene.xml`` (table, lights), the
robot (:func:`ncd_bench.robot.attach_robot`), the wrist camera, and one free body per object whose
collision geometry is the object's CoACD hulls and whose visual geometry (what the camera sees) is
the full mesh. Objects are then simulated until they are at rest. The same task and seed always give
the same scene: the only randomness is one ``np.random.Generator`` seeded from the seed.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from ncd_bench import assets as asset_lib
from ncd_bench.camera_model import CameraIntrinsics, intrinsics_preset
from ncd_bench.config import TaskConfig, is_pattern, match_names
from ncd_bench.exceptions import NcdBenchError, SimulationError
from ncd_bench.gripper import MAX_WIDTH
from ncd_bench.rendering import apply_intrinsics
from ncd_bench.robot import (
    HOME_KEY,
    HOME_Q,
    SCENE_XML,
    Robot,
    add_wrist_camera,
    attach_robot,
    check_state,
)
from ncd_bench.scene_geometry import SceneGeometry
from ncd_bench.table import OFF_TABLE_Z, TABLE_HALF_EXTENTS, TABLE_TOP_Z

log = logging.getLogger(__name__)

#: Object contact parameters: bits (objects = 2, collide with static 1, objects 2, robot 4),
#: friction (household objects on wood/plastic), condim 4 for torsional friction.
OBJECT_CONTYPE = 2
OBJECT_CONAFFINITY = 7
OBJECT_FRICTION = (0.8, 0.01, 0.0001)
#: Removed objects (e.g. after a successful grasp) are parked on the floor, away from the table
#: and the robot: object i at (PARKING_X + PARKING_STEP * i, PARKING_Y), dropped from PARKING_Z.
PARKING_X, PARKING_Y, PARKING_STEP, PARKING_Z = 1.5, 1.5, 0.3, -0.55


class SceneGenerationError(NcdBenchError):
    """No valid scene could be sampled in ``placement.max_attempts`` draws.

    A draw is rejected when an object starts inside the robot or another object, when
    ``packed`` finds no free spot, when the simulation blows up, when the objects do not settle,
    or when one leaves the table or the camera workspace; the message counts each reason.
    """


@dataclass(frozen=True)
class PlacedObject:
    """One object in a scene.

    Attributes:
        name: Object name in its set (e.g. ``025_mug``).
        object_set: The set it comes from.
        body: Body name in the MuJoCo model.
        mass: Mass [kg].
        pos: Centre-of-mass position in the world after settling [m].
        quat: Orientation (w, x, y, z) after settling.
    """

    name: str
    object_set: str
    body: str
    mass: float
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "set": self.object_set,
            "body": self.body,
            "mass": self.mass,
            "pos": list(self.pos),
            "quat_wxyz": list(self.quat),
        }


@dataclass
class Scene:
    """A settled clutter scene: the compiled model, its state, the robot and the objects.

    The ``data`` is live: executing grasps changes it. ``objects`` is the state at generation time;
    :meth:`object_poses` reads the current one. The model's ``home`` keyframe holds the generated
    state too: the robot at home, the objects where they settled
    (``mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)`` restores it, at rest).
    """

    task: TaskConfig
    seed: int
    model: mujoco.MjModel
    data: mujoco.MjData
    robot: Robot
    intrinsics: CameraIntrinsics
    assets: list[asset_lib.ObjectAsset]
    objects: list[PlacedObject]
    object_body_ids: list[int]
    settle_time: float = 0.0
    resamples: int = 0
    removed: set[str] = field(default_factory=set)
    #: What ``task.randomize`` drew for this scene (:func:`draw_variation`); empty without it.
    variation: dict[str, Any] = field(default_factory=dict)

    def object_poses(self) -> dict[str, np.ndarray]:
        """Current 4x4 world pose of each object still on the table, by body name."""
        poses = {}
        for obj, bid in zip(self.objects, self.object_body_ids):
            if obj.body in self.removed:
                continue
            T = np.eye(4)
            T[:3, :3] = self.data.xmat[bid].reshape(3, 3)
            T[:3, 3] = self.data.xpos[bid]
            poses[obj.body] = T
        return poses

    def copy(self) -> Scene:
        """A scene in this one's current state with a simulation state of its own: executing
        grasps in the copy leaves this scene untouched.

        The compiled model, the robot (names and ids of the model, no state) and the assets are
        shared, as nothing changes them after generation; ``data`` is copied whole
        (``mj_copyData``: positions, velocities, controls, time, solver warm start), so the copy
        simulates exactly what this scene would from here.
        """
        data = mujoco.MjData(self.model)
        mujoco.mj_copyData(data, self.model, self.data)
        return dataclasses.replace(
            self,
            data=data,
            objects=list(self.objects),
            removed=set(self.removed),
            variation=dict(self.variation),
        )

    def remove_object(self, body: str) -> None:
        """Take an object off the table (parked far below it), e.g. after a successful grasp."""
        bid = self.model.body(body).id
        adr = self.model.jnt_qposadr[self.model.body_jntadr[bid]]
        dof = self.model.jnt_dofadr[self.model.body_jntadr[bid]]
        index = self.object_body_ids.index(bid)
        self.data.qpos[adr : adr + 7] = [*parking_position(index), 1, 0, 0, 0]
        self.data.qvel[dof : dof + 6] = 0.0
        self.removed.add(body)
        mujoco.mj_forward(self.model, self.data)

    def set_object_pose(
        self,
        body: str,
        pos: Sequence[float],
        quat: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
        settle: float = 0.5,
    ) -> None:
        """Move an object (e.g. to build a hand-made test scene) and let the scene settle.

        ``quat`` is (w, x, y, z). The recorded start pose of the object is updated too; the
        model's ``home`` key is not (the model is shared with the scene's copies).
        """
        bid = self.model.body(body).id
        adr = self.model.jnt_qposadr[self.model.body_jntadr[bid]]
        dof = self.model.jnt_dofadr[self.model.body_jntadr[bid]]
        self.data.qpos[adr : adr + 3] = pos
        self.data.qpos[adr + 3 : adr + 7] = np.asarray(quat) / np.linalg.norm(quat)
        self.data.qvel[dof : dof + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)
        mujoco.mj_step(self.model, self.data, int(settle / self.model.opt.timestep))
        check_state(self.data)
        self.objects = [
            PlacedObject(
                name=o.name,
                object_set=o.object_set,
                body=o.body,
                mass=o.mass,
                pos=tuple(float(v) for v in self.data.xpos[b]),
                quat=tuple(float(v) for v in self.data.xquat[b]),
            )
            for o, b in zip(self.objects, self.object_body_ids)
        ]

    def to_dict(self) -> dict[str, Any]:
        """The content of ``scene.json``."""
        return {
            "task": self.task.name,
            "seed": self.seed,
            "object_set": self.assets[0].object_set if self.assets else None,
            "settle_time_s": self.settle_time,
            "resamples": self.resamples,
            **({"variation": self.variation} if self.variation else {}),
            "objects": [o.to_dict() for o in self.objects],
            "robot_base": list(self.task.robot.base_pos),
        }

    def save_json(self, path: Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))

    def mesh_in_world(self, body: str) -> trimesh.Trimesh:
        """The object's full (visual) mesh at its current pose, for ground-truth geometry."""
        index = [o.body for o in self.objects].index(body)
        mesh = trimesh.load(self.assets[index].visual_mesh, force="mesh")
        return mesh.apply_transform(self.object_poses()[body])

    def geometry(self) -> SceneGeometry:
        """The scene's current ground-truth geometry (:class:`~ncd_bench.scene_geometry.SceneGeometry`):
        the meshes of the objects on the table, in the world frame, and the table top.

        Objects that were removed, or have fallen below the table top (:data:`OFF_TABLE_Z`), are
        left out; an object's id is its index in :attr:`objects`.
        """
        poses = self.object_poses()
        meshes, ids = [], []
        for i, obj in enumerate(self.objects):
            pose = poses.get(obj.body)
            if pose is None or pose[2, 3] < OFF_TABLE_Z:
                continue
            meshes.append(self.mesh_in_world(obj.body))
            ids.append(i)
        return SceneGeometry(tuple(meshes), tuple(ids), TABLE_TOP_Z, TABLE_HALF_EXTENTS)


def parking_position(index: int) -> tuple[float, float, float]:
    """Where object ``index`` waits off the table (on the floor, clear of the robot)."""
    return (PARKING_X + PARKING_STEP * index, PARKING_Y, PARKING_Z)


def resolve_object_set(task: TaskConfig) -> str:
    """The object set a task uses: ``auto`` means YCB when at least ``objects.count`` YCB
    objects are imported (enough for one scene), else procedural."""
    name = task.objects.set
    if name != "auto":
        return name
    ycb = asset_lib.available_object_sets().get("ycb", [])
    if len(ycb) >= task.objects.count:
        return "ycb"
    if ycb:
        log.warning(
            "task '%s': only %d YCB objects imported (a scene needs %d); using the procedural set",
            task.name,
            len(ycb),
            task.objects.count,
        )
    return "procedural"


def load_task_assets(task: TaskConfig, progress: bool = False) -> list[asset_lib.ObjectAsset]:
    """All the objects a task may draw from, processed and cached."""
    object_set = resolve_object_set(task)
    names = task_object_names(task, object_set)
    return asset_lib.load_object_set(object_set, names=names, progress=progress)


def task_object_names(task: TaskConfig, object_set: str | None = None) -> list[str] | None:
    """``objects.names`` with its patterns expanded against the set (``None``: the whole set)."""
    if task.objects.names is None:
        return None
    entries = list(task.objects.names)
    if not any(is_pattern(n) for n in entries):
        return entries
    available = asset_lib.available_object_sets().get(object_set or resolve_object_set(task), [])
    return match_names(entries, available, f"task '{task.name}': objects.names")


def build_spec(
    task: TaskConfig, objects: Sequence[asset_lib.ObjectAsset]
) -> tuple[mujoco.MjSpec, CameraIntrinsics]:
    """The world (table, robot, wrist camera) with one free body per object, as a spec.

    Its keyframe ``home`` (:data:`~ncd_bench.robot.HOME_KEY`, from
    :func:`~ncd_bench.robot.attach_robot`) has the robot at home; MuJoCo fills in the objects'
    part from their ``qpos0`` (where they are built, parked) when it compiles."""
    spec = mujoco.MjSpec.from_file(str(SCENE_XML))
    attach_robot(spec, task.robot)
    intrinsics = intrinsics_preset(task.camera.intrinsics)
    apply_intrinsics(add_wrist_camera(spec), intrinsics)
    for i, asset in enumerate(objects):
        _add_object(spec, i, asset)
    return spec, intrinsics


def build_model(
    task: TaskConfig, objects: Sequence[asset_lib.ObjectAsset]
) -> tuple[mujoco.MjModel, CameraIntrinsics]:
    """Compile the world (table, robot, wrist camera) with one free body per object."""
    spec, intrinsics = build_spec(task, objects)
    return spec.compile(), intrinsics


def record_home_key(model: mujoco.MjModel, data: mujoco.MjData, body_ids: Sequence[int]) -> None:
    """Write the objects' poses in ``data`` into the model's ``home`` key (the robot's part of it
    stays the home pose): ``mj_resetDataKeyframe`` then gives the robot at home among the objects
    where they are, at rest. Keyframes change nothing a simulation computes."""
    key = model.key(HOME_KEY).id
    for b in body_ids:
        adr = model.jnt_qposadr[model.body_jntadr[b]]
        model.key_qpos[key, adr : adr + 7] = data.qpos[adr : adr + 7]


def _add_object(spec: mujoco.MjSpec, index: int, asset: asset_lib.ObjectAsset) -> None:
    body = spec.worldbody.add_body(name=f"object_{index}", pos=list(parking_position(index)))
    body.add_freejoint(name=f"object_{index}_joint")
    # Explicit inertial from the asset pipeline (uniform density on the watertight mesh), so the
    # approximate hulls do not change the mass properties.
    body.explicitinertial = True
    body.mass = asset.mass
    inertia = np.asarray(asset.inertia)
    body.fullinertia = [
        inertia[0, 0],
        inertia[1, 1],
        inertia[2, 2],
        inertia[0, 1],
        inertia[0, 2],
        inertia[1, 2],
    ]
    body.ipos = [0.0, 0.0, 0.0]
    for k, hull in enumerate(asset.hulls):
        mesh_name = f"object_{index}_hull_{k}"
        spec.add_mesh(name=mesh_name, file=str(hull))
        body.add_geom(
            name=f"object_{index}_collision_{k}",
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=mesh_name,
            contype=OBJECT_CONTYPE,
            conaffinity=OBJECT_CONAFFINITY,
            condim=4,
            friction=list(OBJECT_FRICTION),
            group=3,
            density=0.0,
            rgba=[0.9, 0.4, 0.1, 0.4],
        )
    visual_name = f"object_{index}_visual"
    spec.add_mesh(name=visual_name, file=str(asset.visual_mesh))
    color = _object_color(asset.name)
    body.add_geom(
        name=visual_name,
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname=visual_name,
        contype=0,
        conaffinity=0,
        group=2,
        density=0.0,
        rgba=[*color, 1.0],
    )


def _object_color(name: str) -> tuple[float, float, float]:
    """A stable colour per object name (for RGB images only)."""
    h = sum(ord(c) * (i + 1) for i, c in enumerate(name)) % 360
    import colorsys

    return colorsys.hsv_to_rgb(h / 360.0, 0.65, 0.85)


def generate_scene(
    task: TaskConfig,
    seed: int,
    pool: Sequence[asset_lib.ObjectAsset] | None = None,
) -> Scene:
    """Sample, build and settle one scene.

    Args:
        task: The task config (objects, placement, robot, camera).
        seed: Scene seed; the same task and seed give the same scene.
        pool: Objects to draw from (default: :func:`load_task_assets`).

    Raises:
        SceneGenerationError: no valid scene after ``placement.max_attempts`` resamples.
    """
    pool = list(pool) if pool is not None else load_task_assets(task)
    variation = draw_variation(task, seed, len(pool))
    task = varied_task(task, variation)
    count = task.objects.count
    if count > len(pool):
        raise NcdBenchError(
            f"objects.count = {count} but the object set has only {len(pool)} objects"
        )
    rng = np.random.default_rng(seed)
    placement = task.placement
    rejected: Counter[str] = Counter()  # why each redrawn placement was rejected
    for attempt in range(placement.max_attempts):
        chosen_idx = rng.choice(len(pool), size=count, replace=False)
        chosen = [pool[i] for i in sorted(chosen_idx)]
        model, intrinsics = build_model(task, chosen)
        apply_physics_variation(model, variation)
        data = mujoco.MjData(model)
        robot = Robot.from_model(model)
        robot.set_configuration(data, HOME_Q, width=MAX_WIDTH)
        body_ids = [model.body(f"object_{i}").id for i in range(count)]
        if not _place_objects(model, data, chosen, body_ids, task, rng):
            rejected["no free spot for a packed object"] += 1
            continue
        if placement.redraw_start_contacts and _starts_inside_something(model, data, body_ids):
            rejected["an object started inside the robot or another object"] += 1
            continue
        try:
            settled_at = _settle(model, data, body_ids, task)
        except SimulationError:  # a rare blow-up while dropping: resample like any bad scene
            rejected["the simulation blew up"] += 1
            continue
        if settled_at is None:
            rejected["objects did not settle"] += 1
            continue
        if not _all_in_workspace(data, body_ids, task.camera.workspace):
            rejected["an object left the table or the workspace"] += 1
            continue
        objects = [
            PlacedObject(
                name=a.name,
                object_set=a.object_set,
                body=f"object_{i}",
                mass=float(model.body_mass[b]),
                pos=tuple(float(v) for v in data.xpos[b]),
                quat=tuple(float(v) for v in data.xquat[b]),
            )
            for i, (a, b) in enumerate(zip(chosen, body_ids))
        ]
        record_home_key(model, data, body_ids)
        return Scene(
            task=task,
            seed=seed,
            model=model,
            data=data,
            robot=robot,
            intrinsics=intrinsics,
            assets=chosen,
            objects=objects,
            object_body_ids=body_ids,
            settle_time=settled_at,
            resamples=attempt,
            variation=variation,
        )
    reasons = "; ".join(f"{why}: {n}" for why, n in rejected.most_common())
    raise SceneGenerationError(
        f"task '{task.name}', seed {seed}: no valid scene in {placement.max_attempts} attempts "
        f"({reasons}); widen placement.region, lower objects.count or raise max_settle_time"
    )


#: Tag of the random stream of :func:`draw_variation` (apart from the placement stream, so a
#: task without ``randomize`` draws the scenes it drew before the section existed).
_VARIATION_STREAM = 0x5EED_DA7A


def draw_variation(task: TaskConfig, seed: int, pool_size: int) -> dict[str, Any]:
    """The values ``task.randomize`` draws for scene ``seed`` (plain data, for ``scene.json``).

    Per-object values are listed by object slot (``object_0``, ...). The object count is capped
    at ``pool_size``.
    """
    spec = task.randomize
    if spec is None:
        return {}
    rng = np.random.default_rng([int(seed), _VARIATION_STREAM])
    out: dict[str, Any] = {}
    count = task.objects.count
    if spec.object_count is not None:
        low, high = spec.object_count
        count = int(rng.integers(low, min(high, pool_size) + 1)) if low <= pool_size else low
        out["object_count"] = count
    if spec.placement_modes is not None:
        modes = spec.placement_modes
        out["placement_mode"] = str(modes[int(rng.integers(len(modes)))])

    def uniform(key: str, size: int | None = None) -> None:
        value = getattr(spec, key)
        if value is not None:
            drawn = rng.uniform(value[0], value[1], size=size)
            out[key] = [round(float(v), 6) for v in drawn] if size else round(float(drawn), 6)

    uniform("object_mass_scale", count)
    uniform("object_friction", count)
    uniform("table_friction")
    uniform("depth_subpixel")
    uniform("depth_dropout")
    return out


def varied_task(task: TaskConfig, variation: dict[str, Any]) -> TaskConfig:
    """The task with the scene's drawn object count and placement mode."""
    if "object_count" in variation:
        task = task.replace(
            objects=dataclasses.replace(task.objects, count=variation["object_count"])
        )
    if "placement_mode" in variation:
        task = task.replace(
            placement=dataclasses.replace(task.placement, mode=variation["placement_mode"])
        )
    return task


def apply_physics_variation(model: mujoco.MjModel, variation: dict[str, Any]) -> None:
    """Scale object masses and inertias, set object and table friction, in the compiled model."""
    for i, scale in enumerate(variation.get("object_mass_scale", ())):
        body = model.body(f"object_{i}").id
        model.body_mass[body] *= scale
        model.body_inertia[body] *= scale
    frictions = variation.get("object_friction", ())
    if frictions:
        for g in range(model.ngeom):
            body = model.geom_bodyid[g]
            name = model.body(body).name
            if name.startswith("object_"):
                model.geom_friction[g, 0] = frictions[int(name.split("_")[1])]
    if "table_friction" in variation:
        model.geom_friction[model.geom("table").id, 0] = variation["table_friction"]


def depth_noise_overrides(variation: dict[str, Any]) -> dict[str, float]:
    """:class:`~ncd_bench.camera_model.DepthNoiseConfig` fields the scene's variation sets."""
    out = {}
    if "depth_subpixel" in variation:
        out["subpixel"] = variation["depth_subpixel"]
    if "depth_dropout" in variation:
        out["random_dropout"] = variation["depth_dropout"]
    return out


def _random_quat(rng: np.random.Generator) -> np.ndarray:
    """A uniformly distributed random rotation (w, x, y, z)."""
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _hull_vertices(asset: asset_lib.ObjectAsset) -> np.ndarray:
    return np.concatenate([trimesh.load(h, force="mesh").vertices for h in asset.hulls])


def _rotate(quat: np.ndarray, points: np.ndarray) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, quat)
    return points @ R.reshape(3, 3).T


def _place_objects(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    objects: Sequence[asset_lib.ObjectAsset],
    body_ids: Sequence[int],
    task: TaskConfig,
    rng: np.random.Generator,
) -> bool:
    """Set each object's initial pose; False when ``packed`` finds no free spot for one."""
    placement = task.placement
    (x0, y0), (x1, y1) = placement.region
    stack_z = placement.drop_height
    placed: list[np.ndarray] = []  # packed: the outlines already on the table
    for asset, bid in zip(objects, body_ids):
        verts = _hull_vertices(asset)
        if placement.mode == "pile":
            quat = _random_quat(rng)
            v = _rotate(quat, verts)
            xy = rng.uniform([x0, y0], [x1, y1])
            # Stack the drops vertically so no two objects start interpenetrating.
            z = stack_z - v[:, 2].min()
            stack_z = z + v[:, 2].max() + 0.01
        else:  # packed: upright, random yaw, footprints apart by _PACKED_GAP
            yaw = rng.uniform(-math.pi, math.pi)
            quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
            v = _rotate(quat, verts)
            outline = _footprint(v[:, :2])
            for _ in range(_PACKED_SPOT_DRAWS):
                xy = rng.uniform([x0, y0], [x1, y1])
                if all(_apart(outline + xy, other, _PACKED_GAP) for other in placed):
                    break
            else:
                return False
            placed.append(outline + xy)
            z = 0.001 - v[:, 2].min()
        adr = model.jnt_qposadr[model.body_jntadr[bid]]
        data.qpos[adr : adr + 3] = [xy[0], xy[1], z]
        data.qpos[adr + 3 : adr + 7] = quat
    mujoco.mj_forward(model, data)
    return True


#: ``packed``: random spots tried per object, and the least gap between two footprints [m].
_PACKED_SPOT_DRAWS = 200
_PACKED_GAP = 0.005


def _footprint(xy: np.ndarray) -> np.ndarray:
    """The convex outline (counter-clockwise corners) of points projected on the table."""
    try:
        return xy[ConvexHull(xy).vertices]
    except QhullError:  # a degenerate (flat or needle) projection: its bounding box
        (ax, ay), (bx, by) = xy.min(axis=0), xy.max(axis=0)
        return np.array([[ax, ay], [bx, ay], [bx, by], [ax, by]])


def _apart(a: np.ndarray, b: np.ndarray, gap: float) -> bool:
    """Two convex outlines are more than ``gap`` apart along some edge normal (separating axes)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
        length = np.linalg.norm(normals, axis=1)
        normals = normals[length > 1e-12] / length[length > 1e-12, None]
        pa, pb = a @ normals.T, b @ normals.T  # projections, (corners, axes)
        if np.any(
            (pb.min(axis=0) - pa.max(axis=0) > gap) | (pa.min(axis=0) - pb.max(axis=0) > gap)
        ):
            return True
    return False


def _starts_inside_something(
    model: mujoco.MjModel, data: mujoco.MjData, body_ids: Sequence[int]
) -> bool:
    """An object penetrates the robot or another object at its initial pose (after mj_forward).

    Only contacts between an object and the robot or another object count: the table's are
    left out (``packed`` stands objects 1 mm above it, and a hull touching it is harmless).
    """
    objects = set(body_ids)
    others = objects | Robot.from_model(model).robot_bodies
    for c in data.contact[: data.ncon]:
        a, b = int(model.geom_bodyid[c.geom1]), int(model.geom_bodyid[c.geom2])
        if c.dist < 0 and ((a in objects and b in others) or (b in objects and a in others)):
            return True
    return False


def _settle(
    model: mujoco.MjModel, data: mujoco.MjData, body_ids: Sequence[int], task: TaskConfig
) -> float | None:
    """Step until every object is at rest; returns the simulated time it took, None on timeout.

    "At rest" is first judged by speeds, then (``placement.settle_check_time`` > 0) confirmed on
    a copy simulated further: an object that creeps or rolls slowly passes the speed test and
    moves later. A scene that does not drift keeps its state bit for bit. The simulated time of
    a failed check counts towards ``placement.max_settle_time`` (settling went on from it).
    """
    placement = task.placement
    dofs = np.concatenate(
        [model.jnt_dofadr[model.body_jntadr[b]] + np.arange(6) for b in body_ids]
    ).reshape(-1, 6)
    t0 = data.time
    calm_steps = 0
    need_calm = max(int(0.05 / model.opt.timestep), 1)
    check_every = 5
    while data.time - t0 < placement.max_settle_time:
        for _ in range(check_every):
            mujoco.mj_step(model, data)
        check_state(data)
        v = data.qvel[dofs]
        lin = np.linalg.norm(v[:, :3], axis=1).max()
        ang = np.linalg.norm(v[:, 3:], axis=1).max()
        if lin < placement.settle_speed and ang < 10 * placement.settle_speed:
            calm_steps += check_every
            if calm_steps >= need_calm:
                if placement.settle_check_time == 0:
                    return float(data.time - t0)
                ahead = _simulated_ahead(model, data, placement.settle_check_time)
                if _drift(data, ahead, body_ids) <= placement.settle_drift:
                    return float(data.time - t0)
                mujoco.mj_copyData(data, model, ahead)  # it moved: settle on from there
                calm_steps = 0
        else:
            calm_steps = 0
    return None


def _simulated_ahead(model: mujoco.MjModel, data: mujoco.MjData, duration: float) -> mujoco.MjData:
    """A copy of ``data`` simulated ``duration`` seconds further (``data`` is left as it is)."""
    ahead = mujoco.MjData(model)
    mujoco.mj_copyData(ahead, model, data)
    for _ in range(max(math.ceil(duration / model.opt.timestep - 1e-9), 1)):
        mujoco.mj_step(model, ahead)
    check_state(ahead)
    return ahead


def _drift(before: mujoco.MjData, after: mujoco.MjData, body_ids: Sequence[int]) -> float:
    """The largest displacement of an object's centre between two states [m].

    Translation only: a slow turn in place (a mug's handle swinging round) is not caught.
    """
    ids = list(body_ids)
    return float(np.linalg.norm(after.xpos[ids] - before.xpos[ids], axis=1).max())


def _all_in_workspace(
    data: mujoco.MjData,
    body_ids: Sequence[int],
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]],
    margin: float = 0.03,
) -> bool:
    """Every object is on the table and inside the camera workspace (so it can be seen)."""
    (x0, y0, _), (x1, y1, _) = workspace
    hx, hy = TABLE_HALF_EXTENTS
    for b in body_ids:
        x, y, z = data.xpos[b]
        if z < OFF_TABLE_Z or abs(x) > hx or abs(y) > hy:
            return False
        if not (x0 + margin <= x <= x1 - margin and y0 + margin <= y <= y1 - margin):
            return False
    return True
