"""Replay the same executed grasps with both 2F-85 models, from the same scene state (issue 20).

Why do our simplified 2F-85 (``robot.gripper: ncd``, parallel prismatic fingers) and MuJoCo
Menagerie's four-bar-linkage model (``robot.gripper: menagerie``) disagree on success and above
all on collisions? This script removes every difference but the gripper:

1. scene ``i`` of the task is generated (seeded, :func:`ncd_bench.scene.generate_scene`) with our
   gripper (scene **A**) and, with the same seed, with Menagerie's (scene **B**); their settled
   object poses are compared, then B's objects get A's exact state (qpos and qvel), so both
   execute from identical object poses;
2. each attempt is planned in A exactly as ``ncd_bench.runner.run_scene`` plans it (same capture
   and policy random streams, same ``PlanContext`` with the failed grasps); A executes the best
   reachable grasp of the ranked list, as the bench does, and B executes that same grasp from
   A's object state just before it;
3. B executes the same grasp a second time from the same state: variant ``menagerie`` with
   the tool point fixed at the fully open tips (``ExecutorConfig(tcp_follows_opening=False)``,
   the executor before issue 20 part 2), variant ``menagerie_tcp`` with the executor's tcp rule
   (the default since part 2): the tool point moved back along the approach by
   ``Robot.fingertip_offset`` at the commanded opening, so the pad tips sit at the planned depth
   (what a real robot's opening-dependent tcp compensation does). Our gripper (variant ``ncd``)
   runs with the default, i.e. the tcp rule; since part 2 its fingers follow the four-bar
   path too, so ``ncd`` vs ``menagerie_tcp`` is the agreement of the two grippers with the
   rule applied to both (:func:`agreement`);
4. A goes on as the bench would (a lifted object is removed, a failed grasp joins
   ``PlanContext.failed``), so attempt k of every variant starts from the state the bench's
   attempt k starts from with our gripper.

Per attempt and gripper it records the physics-measured outcome, the collision events with the
geoms in contact (which robot part: pad, finger link, palm, arm; which obstacle: table or
object; peak force; deepest penetration), the opening commanded, reached before the approach,
held at the grasp depth and left after closing, the tool-centre point planned vs where it is,
and where the pads and fingertips are when the approach reaches the grasp depth (world z,
height above the table, position along the approach relative to the tcp). The same grasp is also
posed *kinematically* (IK to the planned tcp, fingers at the commanded opening, no physics): the
penetrations there are what the geometry alone predicts.

Every disagreement (success vs not, outcome, collided vs not) is classified by cause from these
measurements (:func:`classify`), and the key dimensions of both grippers are measured over the
stroke (:func:`gripper_dimensions`).

Usage (MuJoCo Menagerie's robotiq_2f85 via ``mujoco-menagerie`` and ``$MENAGERIE_ROOT``; by
default the checkout in ``../shared/assets/menagerie``)::

    MUJOCO_GL=egl .venv/bin/python bench/gripper_replay.py --policy antipodal --scenes 10
    MUJOCO_GL=egl .venv/bin/python bench/gripper_replay.py --policy ncd --scenes 10
    MUJOCO_GL=egl .venv/bin/python bench/gripper_replay.py --report-only --render 3

Records are appended to ``OUT/replays.jsonl`` (default ``out/gripper_replay``) as they come,
with ``OUT/scenes_done.jsonl`` marking finished scenes; a rerun resumes (a scene cut off
mid-way is run again from its start: runs are deterministic). ``OUT/summary.md`` gets the
tables, ``OUT/case_*.png`` the pictures (both grippers at the grasp depth, side by side).

How it hooks in without changing the executor: while a grasp executes, the executor's contact
monitor class is replaced by a subclass that also records geom-level contacts, and
``ncd_bench.robot.open_gripper`` / ``close_gripper`` are wrapped to snapshot the state when the
fingers have opened and when the approach has reached the grasp depth (:func:`_instrumented`).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
#: Menagerie's checkout beside the repository (the tests find it the same way).
DEFAULT_MENAGERIE_ROOT = ROOT.parent / "shared" / "assets" / "menagerie"
os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported (offscreen rendering)

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from ncd_bench import executor as executor_lib  # noqa: E402
from ncd_bench import robot as robot_lib  # noqa: E402
from ncd_bench.config import TaskConfig, load_task  # noqa: E402
from ncd_bench.episode import MAX_REACHABILITY_TRIES  # noqa: E402
from ncd_bench.executor import AttemptResult, ExecutorConfig, GraspOutcome  # noqa: E402
from ncd_bench.grasp import GraspBatch  # noqa: E402
from ncd_bench.gripper import MAX_WIDTH  # noqa: E402
from ncd_bench.policies import make_policy  # noqa: E402
from ncd_bench.robot import HOME_Q, Robot  # noqa: E402
from ncd_bench.runner import _read_jsonl  # noqa: E402
from ncd_bench.scene import Scene, apply_physics_variation, build_model, generate_scene  # noqa: E402

GRIPPERS = ("ncd", "menagerie")
#: What each attempt records: our gripper (the task's executor section, by default with the tcp
#: rule on), Menagerie's with the tool point fixed at its open tips (the rule off), and
#: Menagerie's with the rule on.
VARIANTS = ("ncd", "menagerie", "menagerie_tcp")


def variant_configs(executor: ExecutorConfig) -> dict[str, ExecutorConfig]:
    """The executor configuration of each variant: the task's, with the variant's tcp rule."""
    return {
        "ncd": executor,
        "menagerie": dataclasses.replace(executor, tcp_follows_opening=False),
        "menagerie_tcp": dataclasses.replace(executor, tcp_follows_opening=True),
    }


#: Table top height [m] (scene.xml: the table's top is the world's z = 0).
TABLE_Z = 0.0
#: A difference below this [m] is not a geometric cause (numerical, servo tracking).
GEOMETRY_TOLERANCE = 0.001
#: Widths that differ by more than this from the command count as "not what was commanded" [m].
WIDTH_TOLERANCE = 0.001

Record = dict[str, Any]


# --- geometry of the gripper in a posed model -------------------------------------------------


def _geom_points(model: mujoco.MjModel, data: mujoco.MjData, g: int) -> np.ndarray:
    """World points spanning a collision geom: a box's 8 corners, a mesh's vertices, a
    sphere/capsule/cylinder's bounding-box corners."""
    R = data.geom_xmat[g].reshape(3, 3)
    p = data.geom_xpos[g]
    t = model.geom_type[g]
    if t == mujoco.mjtGeom.mjGEOM_MESH:
        m = model.geom_dataid[g]
        adr, n = model.mesh_vertadr[m], model.mesh_vertnum[m]
        local = model.mesh_vert[adr : adr + n].astype(float)
    else:
        s = np.array(model.geom_size[g], dtype=float)
        if t == mujoco.mjtGeom.mjGEOM_SPHERE:
            s = np.array([s[0]] * 3)
        elif t in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
            s = np.array([s[0], s[0], s[1] + (s[0] if t == mujoco.mjtGeom.mjGEOM_CAPSULE else 0.0)])
        signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        local = signs * s
    return p + local @ R.T


def geom_label(model: mujoco.MjModel, g: int) -> str:
    """A geom's name, or ``body#k`` (its k-th geom) for Menagerie's unnamed collision meshes."""
    name = model.geom(g).name
    if name:
        return name
    b = int(model.geom_bodyid[g])
    k = int(g - model.body_geomadr[b])
    return f"{model.body(b).name}#{k}"


def robot_part(robot: Robot, g: int) -> str:
    """Which part of the robot geom ``g`` belongs to: pad, finger_link (our follower links and
    knuckles, Menagerie's linkages), palm or arm."""
    model = robot.model
    if any(g in side for side in robot.pad_geom_groups):
        return "pad"
    b = int(model.geom_bodyid[g])
    if robot.finger_side(b) is not None or "knuckle" in model.geom(g).name:
        return "finger_link"  # our knuckles stand for the outer links (Menagerie's drivers)
    if model.body(b).name.startswith(robot_lib.GRIPPER_PREFIX):
        return "palm"
    return "arm"


def _gripper_collision_geoms(robot: Robot) -> list[int]:
    model = robot.model
    out = []
    for g in range(model.ngeom):
        b = int(model.geom_bodyid[g])
        if b not in robot.robot_bodies or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        if model.body(b).name.startswith(robot_lib.GRIPPER_PREFIX):
            out.append(g)
    return out


def gripper_pose_geometry(robot: Robot, data: mujoco.MjData, T_world_ref: np.ndarray) -> Record:
    """Where the pads, fingers and palm are, in the world and in the frame ``T_world_ref``
    (the planned tcp: x approach, y closing), posed as in ``data`` (kinematics must be current).

    ``tip_x``: how far a part reaches along the approach beyond the reference tcp [m] (positive:
    deeper than planned); ``low_z``: its lowest world z (the table top is z = 0).
    """
    model = robot.model
    T_inv = np.linalg.inv(T_world_ref)
    out: Record = {"width": round(robot.gripper_width(data), 5)}
    T_tcp = robot.T_world_tcp(data)
    out["tcp"] = [round(float(v), 5) for v in T_tcp[:3, 3]]
    out["tcp_error_mm"] = round(float(np.linalg.norm(T_tcp[:3, 3] - T_world_ref[:3, 3])) * 1e3, 2)
    out["tcp_offset_along_approach_mm"] = round(
        float((T_tcp[:3, 3] - T_world_ref[:3, 3]) @ T_world_ref[:3, 0]) * 1e3, 2
    )
    pads: dict[str, Record] = {}
    for side, group in zip(("left", "right"), robot.pad_geom_groups):
        pts = np.concatenate([_geom_points(model, data, g) for g in group])
        loc = pts @ T_inv[:3, :3].T + T_inv[:3, 3]
        R_pad = T_inv[:3, :3] @ data.geom_xmat[group[0]].reshape(3, 3)
        pads[side] = {
            "tilt_deg": round(_tilt(R_pad), 2),
            "centre_world": [round(float(v), 5) for v in pts.mean(axis=0)],
            "low_z": round(float(pts[:, 2].min()), 5),
            "tip_x": round(float(loc[:, 0].max()), 5),
            "inner_y": round(float(loc[:, 1].max() if side == "left" else loc[:, 1].min()), 5),
            "centre_tcp": [round(float(v), 5) for v in loc.mean(axis=0)],
        }
    out["pads"] = pads
    parts: dict[str, Record] = {}
    lowest = (math.inf, "")
    for g in _gripper_collision_geoms(robot):
        part = robot_part(robot, g)
        pts = _geom_points(model, data, g)
        loc = pts @ T_inv[:3, :3].T + T_inv[:3, 3]
        low = float(pts[:, 2].min())
        entry = parts.setdefault(part, {"low_z": math.inf, "tip_x": -math.inf, "geom": ""})
        if low < entry["low_z"]:
            entry["low_z"], entry["geom"] = low, geom_label(model, g)
        entry["tip_x"] = max(entry["tip_x"], float(loc[:, 0].max()))
        if low < lowest[0]:
            lowest = (low, geom_label(model, g))
    out["parts"] = {
        k: {"low_z": round(v["low_z"], 5), "tip_x": round(v["tip_x"], 5), "geom": v["geom"]}
        for k, v in parts.items()
    }
    out["lowest_geom"] = lowest[1]
    out["lowest_z"] = round(lowest[0], 5)
    return out


def _penetrations(scene: Scene, data: mujoco.MjData, target: str | None) -> list[Record]:
    """Robot-vs-world/object contacts with penetration in ``data`` (after mj_forward)."""
    model, robot = scene.model, scene.robot
    out: dict[tuple[int, int], Record] = {}
    for c in data.contact[: data.ncon]:
        g1, g2 = int(c.geom1), int(c.geom2)
        b1, b2 = int(model.geom_bodyid[g1]), int(model.geom_bodyid[g2])
        r1, r2 = b1 in robot.robot_bodies, b2 in robot.robot_bodies
        if r1 == r2 or c.dist >= 0:
            continue
        rg, og = (g1, g2) if r1 else (g2, g1)
        key = (rg, og)
        depth = -float(c.dist)
        if key not in out or depth > out[key]["penetration_mm"] / 1e3:
            other_body = model.body(int(model.geom_bodyid[og])).name
            out[key] = {
                "robot_geom": geom_label(model, rg),
                "robot_part": robot_part(robot, rg),
                "other": _other_kind(model, og, target),
                "other_body": other_body,
                "penetration_mm": round(depth * 1e3, 2),
            }
    return sorted(out.values(), key=lambda r: -r["penetration_mm"])


def _other_kind(model: mujoco.MjModel, g: int, target: str | None) -> str:
    body = model.body(int(model.geom_bodyid[g])).name
    if model.geom_bodyid[g] == 0:
        return "table" if model.geom(g).name == "table" else "world"
    if body == target:
        return "target"
    return "object"


def planned_pose_geometry(
    scene: Scene,
    grasp: GraspBatch,
    width: float,
    target: str | None,
    reference: np.ndarray | None = None,
    tcp_shift: float = 0.0,
) -> Record | None:
    """The grasp posed kinematically: arm by IK at the planned tcp (moved back along the
    approach by ``tcp_shift``, as the executor's tcp rule does), fingers at ``width``, objects
    as they are now; returns the geometry (relative to ``reference``, default the planned tcp)
    and the penetrations, or None if unreachable. Leaves ``scene.data`` untouched."""
    robot = scene.robot
    T_plan = planned_tcp(grasp)
    T_tcp = T_plan.copy()
    T_tcp[:3, 3] -= tcp_shift * T_tcp[:3, 0]
    try:
        q = robot.ik(scene.data, T_tcp, robot.arm_q(scene.data))
    except Exception:  # UnreachableError: nothing to pose
        return None
    d = mujoco.MjData(scene.model)
    d.qpos[:] = scene.data.qpos
    robot.set_configuration(d, q, width=width)
    geo = gripper_pose_geometry(robot, d, T_plan if reference is None else reference)
    geo["penetrations"] = _penetrations(scene, d, target)
    return geo


def planned_tcp(grasp: GraspBatch) -> np.ndarray:
    """``T_world_tcp`` of the grasp at its depth, as the executor plans it."""
    T = grasp[0].tool_poses()[0].copy()
    T[:3, 3] = T[:3, 3] + float(grasp.depths[0]) * T[:3, 0]
    return T


# --- instrumenting one executed grasp -----------------------------------------------------------


class Trace:
    """What the instrumentation saw during one ``execute_grasp`` (a plain class, so that the
    script also loads through importlib without being in ``sys.modules``)."""

    def __init__(self) -> None:
        self.events: dict[tuple[int, int], Record] = {}  # (robot geom, other geom) -> event
        self.opened: float | None = None  # the gap once open_gripper returned
        self.at_depth: Record | None = None  # geometry when the approach reached the depth
        self.qpos_at_depth: list[float] | None = None
        self.target_shift_mm: float | None = None  # how far the approach pushed the target
        self.closed: float | None = None  # the gap close_gripper ended at
        self.held_contacts: list[Record] = []
        self.close_table_contacts: dict[str, Record] = {}
        self.target_contacts: dict[str, Record] = {}  # approach: robot geom -> peak force


@contextlib.contextmanager
def _instrumented(
    scene: Scene,
    grasp: GraspBatch,
    target: str | None,
    reference: np.ndarray | None = None,
    tcp_shift: float = 0.0,
) -> Iterator[Trace]:
    """Run ``execute_grasp`` inside this to get a :class:`Trace` of it (see the docstring);
    geometry is measured relative to ``reference`` (default: the grasp's planned tcp); the tcp
    error against the tcp the executor aims at (``tcp_shift`` back along the approach)."""
    trace = Trace()
    model, robot = scene.model, scene.robot
    T_ref = planned_tcp(grasp) if reference is None else reference
    T_aim = T_ref.copy()
    T_aim[:3, 3] -= tcp_shift * T_aim[:3, 0]
    target_id = model.body(target).id if target else None
    target_start = None if target_id is None else scene.data.xpos[target_id].copy()
    base_monitor = executor_lib._ContactMonitor
    orig_open, orig_close = robot_lib.open_gripper, robot_lib.close_gripper
    force = np.zeros(6)

    class TracingMonitor(base_monitor):  # type: ignore[misc, valid-type]
        def __call__(self, data: mujoco.MjData) -> bool:
            stop = super().__call__(data)
            if self.phase not in ("transit", "approach", "close") or data.ncon == 0:
                return stop
            geoms = data.contact.geom[: data.ncon]
            is_robot = self.geom_role[geoms] == self._ROBOT
            for i in np.flatnonzero(is_robot[:, 0] ^ is_robot[:, 1]):
                first = is_robot[i, 0]
                rg, og = (geoms[i, 0], geoms[i, 1]) if first else (geoms[i, 1], geoms[i, 0])
                ob = int(self.geom_body[og])
                if self.geom_role[og] == self._EXCLUDED:
                    if self.phase == "approach":  # the target is no obstacle, but it pushes
                        mujoco.mj_contactForce(model, data, int(i), force)
                        key = geom_label(model, int(rg))
                        tc = trace.target_contacts.setdefault(
                            key,
                            {
                                "robot_geom": key,
                                "robot_part": robot_part(robot, int(rg)),
                                "peak_force": 0.0,
                            },
                        )
                        tc["peak_force"] = round(max(tc["peak_force"], abs(float(force[0]))), 2)
                    continue
                if self.phase == "close" and ob != 0:
                    continue  # while closing only the table is of interest (a jammed close)
                mujoco.mj_contactForce(model, data, int(i), force)
                f = abs(float(force[0]))
                if f < self.cfg.contact_force_threshold:
                    continue
                depth = max(-float(data.contact.dist[i]), 0.0)
                if self.phase == "close":
                    key = geom_label(model, int(rg))
                    ev = trace.close_table_contacts.setdefault(
                        key, {"robot_geom": key, "peak_force": 0.0, "penetration_mm": 0.0}
                    )
                    ev["peak_force"] = round(max(ev["peak_force"], f), 2)
                    ev["penetration_mm"] = round(max(ev["penetration_mm"], depth * 1e3), 2)
                    continue
                k = (int(rg), int(og))
                ev = trace.events.get(k)
                if ev is None:
                    trace.events[k] = {
                        "phase": self.phase,
                        "robot_geom": geom_label(model, int(rg)),
                        "robot_part": robot_part(robot, int(rg)),
                        "robot_body": model.body(int(self.geom_body[rg])).name,
                        "other": _other_kind(model, int(og), target),
                        "other_body": model.body(ob).name,
                        "other_geom": geom_label(model, int(og)),
                        "peak_force": round(f, 2),
                        "penetration_mm": round(depth * 1e3, 2),
                        "first_time": round(float(data.time - self.t0), 4),
                        "pos": [round(float(v), 4) for v in data.contact.pos[i]],
                    }
                else:
                    ev["peak_force"] = round(max(ev["peak_force"], f), 2)
                    ev["penetration_mm"] = round(max(ev["penetration_mm"], depth * 1e3), 2)
            return stop

    def open_gripper(r: Robot, data: mujoco.MjData, width: float, *a: Any, **k: Any) -> float:
        got = orig_open(r, data, width, *a, **k)
        trace.opened = round(float(got), 5)
        return got

    def close_gripper(r: Robot, data: mujoco.MjData, *a: Any, **k: Any) -> float:
        mujoco.mj_forward(model, data)
        trace.at_depth = gripper_pose_geometry(r, data, T_ref)
        aimed = gripper_pose_geometry(r, data, T_aim)
        trace.at_depth["tcp_error_mm"] = aimed["tcp_error_mm"]
        trace.at_depth["tcp_offset_along_approach_mm"] = aimed["tcp_offset_along_approach_mm"]
        trace.at_depth["tcp_shift_mm"] = round(tcp_shift * 1e3, 2)
        trace.qpos_at_depth = [round(float(v), 6) for v in data.qpos]
        if target_id is not None and target_start is not None:
            shift = data.xpos[target_id] - target_start
            trace.target_shift_mm = round(float(np.linalg.norm(shift)) * 1e3, 2)
        got = orig_close(r, data, *a, **k)
        trace.closed = round(float(got), 5)
        trace.held_contacts = _held_contacts(scene, data)
        return got

    executor_lib._ContactMonitor = TracingMonitor
    robot_lib.open_gripper, robot_lib.close_gripper = open_gripper, close_gripper
    try:
        yield trace
    finally:
        executor_lib._ContactMonitor = base_monitor
        robot_lib.open_gripper, robot_lib.close_gripper = orig_open, orig_close


def _held_contacts(scene: Scene, data: mujoco.MjData) -> list[Record]:
    """Gripper geoms touching objects after the close: (geom, part, object, normal force)."""
    model, robot = scene.model, scene.robot
    objects = set(scene.object_body_ids)
    force = np.zeros(6)
    acc: dict[tuple[str, str], Record] = {}
    for i in range(data.ncon):
        g1, g2 = int(data.contact.geom1[i]), int(data.contact.geom2[i])
        b1, b2 = int(model.geom_bodyid[g1]), int(model.geom_bodyid[g2])
        if b1 in robot.robot_bodies and b2 in objects:
            rg, ob = g1, b2
        elif b2 in robot.robot_bodies and b1 in objects:
            rg, ob = g2, b1
        else:
            continue
        mujoco.mj_contactForce(model, data, i, force)
        key = (geom_label(model, rg), model.body(ob).name)
        entry = acc.setdefault(
            key,
            {
                "robot_geom": key[0],
                "robot_part": robot_part(robot, rg),
                "object": key[1],
                "force": 0.0,
                "contacts": 0,
            },
        )
        entry["force"] = round(entry["force"] + abs(float(force[0])), 2)
        entry["contacts"] += 1
    return sorted(acc.values(), key=lambda r: -r["force"])


def execute_traced(
    scene: Scene,
    grasps: GraspBatch,
    rank: int | None,
    cfg: ExecutorConfig | None = None,
    reference: np.ndarray | None = None,
) -> tuple[AttemptResult, int | None, Trace | None, Record | None]:
    """Execute like the bench (``rank`` None: the first reachable of the ranked list) or
    exactly grasp ``rank``; returns (result, rank executed, trace, kinematic grasp pose).
    ``reference``: the tcp pose geometry is measured against (default: the grasp's own)."""
    cfg = scene.task.executor if cfg is None else cfg
    if len(grasps) == 0:
        return AttemptResult(GraspOutcome.NO_GRASP), None, None, None
    ranks = range(min(len(grasps), MAX_REACHABILITY_TRIES)) if rank is None else [rank]
    result = None
    for r in ranks:
        g = grasps[r]
        target = executor_lib.intended_target(scene, g[0].tool_poses()[0][:3, 3])
        target_name = None if target is None else scene.model.body(target).name
        width = min(float(g.widths[0]) + cfg.width_margin, MAX_WIDTH)
        shift = scene.robot.fingertip_offset(width) if cfg.tcp_follows_opening else 0.0
        kinematic = planned_pose_geometry(scene, g, width, target_name, reference, shift)
        with _instrumented(scene, g, target_name, reference, shift) as trace:
            result = executor_lib.execute_grasp(scene, g, cfg)
        if result.outcome is not GraspOutcome.UNREACHABLE:
            return result, r, trace, kinematic
        if rank is not None:
            return result, r, trace, kinematic
    assert result is not None
    return (
        AttemptResult(
            GraspOutcome.NO_GRASP,
            message=f"none of the top {MAX_REACHABILITY_TRIES} grasps is reachable",
        ),
        None,
        None,
        None,
    )


# --- two scenes with identical objects ----------------------------------------------------------


def with_gripper(task: TaskConfig, gripper: str) -> TaskConfig:
    return task.replace(robot=dataclasses.replace(task.robot, gripper=gripper))


def _object_qpos_slices(scene: Scene) -> list[tuple[slice, slice]]:
    model = scene.model
    out = []
    for b in scene.object_body_ids:
        j = model.body_jntadr[b]
        q, v = int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])
        out.append((slice(q, q + 7), slice(v, v + 6)))
    return out


def object_state(scene: Scene) -> dict[str, Any]:
    """A copy of the objects' state (free-joint qpos, qvel) and of the removed set."""
    sl = _object_qpos_slices(scene)
    return {
        "names": [o.name for o in scene.objects],
        "qpos": [scene.data.qpos[q].copy() for q, _ in sl],
        "qvel": [scene.data.qvel[v].copy() for _, v in sl],
        "removed": set(scene.removed),
    }


def pose_difference(a: Scene, b: Scene) -> dict[str, float]:
    """Largest object position [mm] and orientation [deg] difference between two scenes with the
    same objects, from the free joints' qpos (``xpos`` lags ``qpos`` by a step after mj_step)."""
    dp, da = 0.0, 0.0
    for (qa, _), (qb, _) in zip(_object_qpos_slices(a), _object_qpos_slices(b)):
        pa, pb = a.data.qpos[qa], b.data.qpos[qb]
        dp = max(dp, float(np.linalg.norm(pa[:3] - pb[:3])))
        dot = abs(float(np.dot(pa[3:], pb[3:]) / np.linalg.norm(pa[3:]) / np.linalg.norm(pb[3:])))
        da = max(da, math.degrees(2 * math.acos(min(1.0, dot))))
    return {"max_position_mm": round(dp * 1e3, 4), "max_angle_deg": round(da, 4)}


def set_object_state(scene: Scene, state: dict[str, Any]) -> None:
    """Put ``state`` (from :func:`object_state` of a scene with the same objects) into ``scene``;
    the robot goes to the start pose with the fingers open, as between the bench's attempts."""
    if [o.name for o in scene.objects] != state["names"]:
        raise RuntimeError(
            f"different objects: {[o.name for o in scene.objects]} vs {state['names']}"
        )
    for (q, v), qpos, qvel in zip(_object_qpos_slices(scene), state["qpos"], state["qvel"]):
        scene.data.qpos[q] = qpos
        scene.data.qvel[v] = qvel
    scene.removed = set(state["removed"])
    scene.robot.set_configuration(scene.data, HOME_Q, width=MAX_WIDTH)


def twin_scene(scene: Scene, gripper: str, task: TaskConfig | None = None) -> tuple[Scene, Record]:
    """Scene ``scene`` rebuilt with another gripper, with the same objects in the same state.

    It is generated from the same seed (what ``ncd-bench bench`` with ``robot.gripper`` set
    would get) and the settled poses are compared; if the generation drew other objects (a
    resample decided by the robot's geometry), the model is built from ``scene``'s objects.
    Either way the objects then get ``scene``'s exact state. ``task``: the task ``scene`` was
    generated from (default ``scene.task``, which is the same unless ``randomize`` varied it).
    """
    info: Record = {}
    twin = generate_scene(with_gripper(task or scene.task, gripper), scene.seed)
    task = with_gripper(scene.task, gripper)
    if [o.name for o in twin.objects] == [o.name for o in scene.objects]:
        info["settled_difference"] = pose_difference(scene, twin)
        info["built"] = "generated with the same seed"
    else:
        info["settled_difference"] = None
        info["built"] = "other objects drawn: rebuilt from the ncd scene's objects"
        model, intrinsics = build_model(task, scene.assets)
        apply_physics_variation(model, scene.variation)
        data = mujoco.MjData(model)
        twin = Scene(
            task=task,
            seed=scene.seed,
            model=model,
            data=data,
            robot=Robot.from_model(model),
            intrinsics=intrinsics,
            assets=list(scene.assets),
            objects=list(scene.objects),
            object_body_ids=[model.body(o.body).id for o in scene.objects],
            variation=dict(scene.variation),
        )
    set_object_state(twin, object_state(scene))
    mujoco.mj_forward(twin.model, twin.data)
    info["after_copy"] = pose_difference(scene, twin)
    return twin, info


# --- the replay ---------------------------------------------------------------------------------


def _side_record(
    result: AttemptResult, trace: Trace | None, kinematic: Record | None, commanded: float | None
) -> Record:
    rec: Record = {
        "outcome": result.outcome.value,
        "success": result.success,
        "collided": result.collided,
        "grasped_object": result.grasped_object,
        "target_object": result.target_object,
        "lifted_height": round(result.lifted_height, 4),
        "collision_events": [c.to_dict() for c in result.collisions],
        "message": result.message,
        "width_commanded": None if commanded is None else round(commanded, 5),
    }
    if trace is not None:
        rec.update(
            {
                "geom_events": sorted(trace.events.values(), key=lambda e: e["first_time"]),
                "width_opened": trace.opened,
                "at_depth": trace.at_depth,
                "target_shift_mm": trace.target_shift_mm,
                "width_closed": trace.closed,
                "held_contacts": trace.held_contacts,
                "close_table_contacts": list(trace.close_table_contacts.values()),
                "approach_target_contacts": sorted(
                    trace.target_contacts.values(), key=lambda c: -c["peak_force"]
                ),
                "qpos_at_depth": trace.qpos_at_depth,
            }
        )
    rec["kinematic"] = kinematic
    return rec


def replay_scene(
    task: TaskConfig,
    policy_name: str,
    scene_index: int,
    attempts: int | None = None,
    on_record: Callable[[Record], None] | None = None,
    backend: str = "auto",
) -> list[Record]:
    """Replay one scene's attempts (see the module docstring); returns the records."""
    from ncd_bench.episode import objects_on_table
    from ncd_bench.runner import observe_and_plan
    from ncd_bench.wrist_camera import WristCamera

    seed = task.protocol.scene_seed(scene_index)
    policy = make_policy(policy_name)
    t0 = time.perf_counter()
    scene_a = generate_scene(with_gripper(task, "ncd"), seed)
    scene_b, twin_info = twin_scene(scene_a, "menagerie", task)
    setup_s = time.perf_counter() - t0
    records: list[Record] = []
    failed: list[GraspBatch] = []
    n_attempts = task.protocol.attempts_per_scene if attempts is None else attempts
    configs = variant_configs(task.executor)
    with WristCamera(scene_a, backend=backend, rgb=False) as camera:
        for attempt in range(n_attempts):
            left = objects_on_table(scene_a)
            if not left and task.protocol.stop_when_clear:
                break
            t1 = time.perf_counter()
            _, grasps, _ = observe_and_plan(policy, camera, scene_a, seed, attempt, failed)
            t2 = time.perf_counter()
            state = object_state(scene_a)
            res_a, rank, trace_a, kin_a = execute_traced(scene_a, grasps, None, configs["ncd"])
            t3 = time.perf_counter()
            commanded = None
            shift_a = reach = None
            if rank is not None:
                commanded = min(float(grasps.widths[rank]) + configs["ncd"].width_margin, MAX_WIDTH)
                shift_a = scene_a.robot.fingertip_offset(commanded)
                set_object_state(scene_b, state)
                diff = pose_difference(scene_a_state_view(scene_a, state), scene_b)
                # (b) Menagerie's with the tool point fixed at its open tips (the rule off).
                res_b, _, trace_b, kin_b = execute_traced(
                    scene_b, grasps, rank, configs["menagerie"]
                )
                # (c) Menagerie's again with the executor's tcp rule: the tool point moved back
                # by how far its pad tips reach beyond the tcp at the commanded opening (what
                # the real robot's tcp compensation does), so its pad tips are where the plan
                # puts them, as ours are.
                reach = scene_b.robot.fingertip_offset(commanded)
                set_object_state(scene_b, state)
                res_c, _, trace_c, kin_c = execute_traced(
                    scene_b, grasps, rank, configs["menagerie_tcp"]
                )
            else:
                diff = None
                res_b, trace_b, kin_b = res_a, None, None
                res_c, trace_c, kin_c = res_a, None, None
            t4 = time.perf_counter()
            record: Record = {
                "task": task.name,
                "policy": policy_name,
                "scene": scene_index,
                "seed": seed,
                "attempt": attempt,
                "objects_before": len(left),
                "candidates": len(grasps),
                "grasp_rank": rank,
                "grasp": None
                if rank is None
                else [round(float(v), 6) for v in grasps[rank].to_array()[0]],
                "grasp_depth": None if rank is None else round(float(grasps.depths[rank]), 4),
                "grasp_width": None if rank is None else round(float(grasps.widths[rank]), 4),
                "planned_tcp": None
                if rank is None
                else [round(float(v), 5) for v in planned_tcp(grasps[rank])[:3, 3]],
                "approach": None
                if rank is None
                else [round(float(v), 4) for v in planned_tcp(grasps[rank])[:3, 0]],
                "scenes_setup": twin_info if attempt == 0 else None,
                "start_pose_difference": diff,
                "ncd": {
                    **_side_record(res_a, trace_a, kin_a, commanded),
                    "tcp_shift_mm": None if shift_a is None else round(shift_a * 1e3, 2),
                },
                "menagerie": {
                    **_side_record(res_b, trace_b, kin_b, commanded),
                    "tcp_shift_mm": 0.0,
                },
                "menagerie_tcp": {
                    **_side_record(res_c, trace_c, kin_c, commanded),
                    "tcp_shift_mm": None if reach is None else round(reach * 1e3, 2),
                },
                "plan_s": round(t2 - t1, 2),
                "execute_ncd_s": round(t3 - t2, 2),
                "execute_menagerie_s": round(t4 - t3, 2),
                "setup_s": round(setup_s, 2) if attempt == 0 else None,
            }
            # A goes on as the bench would.
            if res_a.success and res_a.grasped_object is not None:
                scene_a.remove_object(res_a.grasped_object)
            elif rank is not None:
                failed.append(grasps[rank])
            scene_a.robot.set_configuration(scene_a.data, HOME_Q, width=MAX_WIDTH)
            records.append(record)
            if on_record is not None:
                on_record(record)
    return records


def pad_reach(scene: Scene, width: float) -> float:
    """How far the pad tips reach beyond the tcp along the approach [m] at opening ``width``
    (fingers free, posed kinematically), measured on the model: what
    ``Robot.fingertip_offset`` gives (the tests compare them)."""
    robot = scene.robot
    d = mujoco.MjData(scene.model)
    robot.set_configuration(d, HOME_Q, width=width)
    Ti = np.linalg.inv(robot.T_world_tcp(d))
    pts = np.concatenate(
        [_geom_points(scene.model, d, g) for side in robot.pad_geom_groups for g in side]
    )
    return float((pts @ Ti[:3, :3].T + Ti[:3, 3])[:, 0].max())


def shifted_depth(grasp: GraspBatch, delta: float) -> GraspBatch:
    """``grasp`` (one) with its depth changed by ``delta``: the tcp moves along the approach."""
    a = grasp.to_array().copy()
    a[:, 8] += delta
    return GraspBatch.from_array(a, scores=grasp.scores, object_ids=grasp.object_ids)


def scene_a_state_view(scene_a: Scene, state: dict[str, Any]) -> Scene:
    """``scene_a`` as it was when ``state`` was taken (a copy of its data with that state)."""
    data = mujoco.MjData(scene_a.model)
    mujoco.mj_copyData(data, scene_a.model, scene_a.data)
    for (q, v), qpos, qvel in zip(_object_qpos_slices(scene_a), state["qpos"], state["qvel"]):
        data.qpos[q] = qpos
        data.qvel[v] = qvel
    mujoco.mj_forward(scene_a.model, data)
    return dataclasses.replace(scene_a, data=data)


# --- classifying disagreements --------------------------------------------------------------------


def _mm(v: float | None) -> str:
    return "?" if v is None else f"{v * 1e3:.1f}"


def _pad_low(side: Record, where: str = "at_depth") -> float | None:
    """Lowest world z of the pads [m] (``at_depth``: measured; ``kinematic``: posed)."""
    geo = side.get(where)
    if not geo:
        return None
    return min(p["low_z"] for p in geo["pads"].values())


def _pad_tip(side: Record, where: str = "at_depth") -> float | None:
    """How far the pad tips reach beyond the planned tcp along the approach [m]."""
    geo = side.get(where)
    if not geo:
        return None
    return max(p["tip_x"] for p in geo["pads"].values())


def _pad_tilt(side: Record) -> float | None:
    geo = side.get("at_depth")
    if not geo:
        return None
    return max(p.get("tilt_deg", 0.0) for p in geo["pads"].values())


Cause = tuple[str, str, str, float | None]  # kind, cause, detail, value (mm or deg) or None


def _collision_cause(rec: Record, who: str, other: str) -> Cause:
    """Why ``who`` collided during transit/approach where ``other`` did not."""
    side, twin = rec[who], rec[other]
    events = side.get("geom_events") or []
    if not events:
        return ("collision", f"{who}: collision without geom detail", "", None)
    twin_kinds = {(e["robot_part"], e["other"]) for e in twin.get("geom_events") or []}
    new = [e for e in events if (e["robot_part"], e["other"]) not in twin_kinds] or events
    ev = max(new, key=lambda e: e["peak_force"])
    part, obstacle = ev["robot_part"], ev["other"]
    low_w, low_o = _pad_low(side, "kinematic"), _pad_low(twin, "kinematic")
    tip_w, tip_o = _pad_tip(side, "kinematic"), _pad_tip(twin, "kinematic")
    deeper = None if tip_w is None or tip_o is None else tip_w - tip_o
    force = f"{ev['peak_force']:.0f} N"
    if obstacle in ("table", "world"):
        if part == "pad" and low_w is not None and low_o is not None:
            if low_o - low_w > GEOMETRY_TOLERANCE:
                return (
                    "collision",
                    f"{who}: pad tips reach deeper than {other}'s at the commanded opening "
                    "-> pads into the table",
                    f"reach beyond the planned tcp {_mm(tip_w)} vs {_mm(tip_o)} mm, pad bottom "
                    f"z {_mm(low_w)} vs {_mm(low_o)} mm (posed), {force}",
                    (low_o - low_w) * 1e3,
                )
            return (
                "collision",
                f"{who}: pad into the table (pads not lower than {other}'s)",
                f"pad bottom z {_mm(low_w)} vs {_mm(low_o)} mm (posed), {force}",
                None,
            )
        return ("collision", f"{who}: {part} into the table", f"{ev['robot_geom']}, {force}", None)
    what = "the target" if obstacle == "target" else "a neighbouring object"
    detail = f"{ev['robot_geom']} vs {ev['other_body']}, {force}"
    if part == "pad":
        if deeper is not None and deeper > GEOMETRY_TOLERANCE:
            return (
                "collision",
                f"{who}: pad (reaching deeper than {other}'s) touched {what}",
                detail + f", {deeper * 1e3:.1f} mm deeper",
                deeper * 1e3,
            )
        return ("collision", f"{who}: pad touched {what}", detail, None)
    if part == "finger_link":
        name = "linkage (not the pad)" if "menagerie" in who else "finger body (not the pad)"
        return ("collision", f"{who}: {name} touched {what}", detail, None)
    return ("collision", f"{who}: {part} touched {what}", detail, None)


def _success_cause(rec: Record, who: str, other: str) -> Cause:
    """Why ``who`` failed where ``other`` lifted the object, from the measurements."""
    side, twin = rec[who], rec[other]
    outcome = side["outcome"]
    if outcome == "unreachable":
        return (
            "success",
            f"{who}: the same grasp is unreachable (tool point offset)",
            side.get("message", ""),
            None,
        )
    close_table = side.get("close_table_contacts") or []
    table_approach = [
        e
        for e in side.get("geom_events") or []
        if e["other"] in ("table", "world") and e["robot_part"] == "pad"
    ]
    cmd = side.get("width_commanded")
    at = side.get("at_depth") or {}
    narrowed = None if cmd is None or "width" not in at else (cmd - at["width"]) * 1e3
    tilt = _pad_tilt(side)
    if outcome == "empty":
        shift = side.get("target_shift_mm")
        if shift is not None and shift > 5.0 and (twin.get("target_shift_mm") or 0.0) < shift / 2:
            return (
                "success",
                f"{who}: the approach pushed the target away -> empty",
                f"target moved {shift:.0f} mm ({other}: {twin.get('target_shift_mm') or 0:.0f})",
                shift,
            )
        if close_table:
            return (
                "success",
                f"{who}: pad tips on the table while closing -> empty",
                ", ".join(f"{c['robot_geom']} {c['peak_force']:.0f} N" for c in close_table),
                None,
            )
        return ("success", f"{who}: closed on nothing", "", None)
    if outcome in ("slipped", "dropped"):
        held = [h for h in side.get("held_contacts") or [] if h["object"] == side["grasped_object"]]
        f_who = sum(h["force"] for h in held)
        f_other = sum(
            h["force"]
            for h in twin.get("held_contacts") or []
            if h["object"] == twin["grasped_object"]
        )
        detail = (
            f"pads tilted {tilt or 0:.0f} deg, gap {narrowed or 0:.1f} mm narrower than commanded "
            f"at depth; squeeze on the object {f_who:.0f} N vs {f_other:.0f} N ({other}); held by "
            f"{sorted({h['robot_geom'] for h in held})}"
        )
        tips = {f"{robot_lib.GRIPPER_PREFIX}{side[0]}" for side in robot_lib.MENAGERIE_PADS}
        held_geoms = {h["robot_geom"] for h in held}
        closed = side.get("width_closed")
        if (
            "menagerie" in who
            and held_geoms
            and not held_geoms & tips
            and closed is not None
            and closed < 0.002
        ):
            return (
                "success",
                f"{who}: object only on the upper pad halves -> the underactuated linkage "
                f"curled in (encompassing), tips met, weak squeeze -> {outcome}",
                detail + f"; gap after closing {_mm(closed)} mm",
                f_who,
            )
        folded = (tilt or 0) > 10.0 or (narrowed or 0) > 2.0
        pushed = [c for c in side.get("approach_target_contacts") or [] if c["peak_force"] > 5.0]
        if table_approach and folded:
            return (
                "success",
                f"{who}: pads pressed onto the table during the approach folded the "
                f"linkage (pads tilted, gap narrowed) -> {outcome}",
                detail,
                tilt,
            )
        if pushed and folded:
            top = max(pushed, key=lambda c: c["peak_force"])
            return (
                "success",
                f"{who}: pads pressed onto the target during the approach folded the "
                f"linkage (pads tilted, gap narrowed) -> {outcome}",
                detail + f"; {top['robot_geom']} on the target {top['peak_force']:.0f} N",
                tilt,
            )
        if close_table or table_approach:
            return (
                "success",
                f"{who}: pad tips on the table while closing -> {outcome}",
                detail,
                None,
            )
        return (
            "success",
            f"{who}: lost the object in the lift/hold, no geometric cause found -> {outcome}",
            detail,
            None,
        )
    return ("success", f"{who}: {outcome}", side.get("message", ""), None)


def classify(rec: Record, a: str = "ncd", b: str = "menagerie") -> list[Cause]:
    """The disagreements between variants ``a`` and ``b`` of one replayed attempt.

    Each is (kind, cause, detail, value): ``kind`` is ``success`` (one lifted the object, the
    other did not), ``outcome`` (both failed, differently), ``collision`` (one collided during
    transit/approach, the other did not) or ``width`` (an opening not reached as commanded);
    ``value`` is the cause's key measurement (mm, or deg for a tilt) when it has one.
    Agreeing attempts give an empty list.
    """
    out: list[Cause] = []
    if rec.get("grasp_rank") is None or b not in rec:
        return out
    sa, sb = rec[a], rec[b]
    if sa["success"] != sb["success"]:
        who, other = (b, a) if sa["success"] else (a, b)
        out.append(_success_cause(rec, who, other))
    elif sa["outcome"] != sb["outcome"]:
        out.append(("outcome", f"{a} {sa['outcome']} vs {b} {sb['outcome']}", "", None))
    if sa["collided"] != sb["collided"]:
        who, other = (b, a) if sb["collided"] else (a, b)
        out.append(_collision_cause(rec, who, other))
    for name, side in ((a, sa), (b, sb)):
        cmd, opened = side.get("width_commanded"), side.get("width_opened")
        if cmd is not None and opened is not None and abs(opened - cmd) > WIDTH_TOLERANCE:
            out.append(
                (
                    "width",
                    f"{name}: opening not reached as commanded",
                    f"{_mm(opened)} vs {_mm(cmd)} mm",
                    (opened - cmd) * 1e3,
                )
            )
    return out


# --- gripper dimensions over the stroke ------------------------------------------------------------


def gripper_dimensions(gripper: str) -> Record:
    """Key dimensions of one gripper, measured on its compiled model (no objects).

    In the tcp frame (x approach, y closing, origin at the tcp the executor places): for the
    fully open, half-open (42.5 mm) and closed fingers, the pad boxes (size, centre, how far the
    tip reaches beyond the tcp), the finger's outer extent, the palm face; the pad friction and
    the flange -> tcp distance.
    """
    from ncd_bench.config import RobotConfig

    spec = mujoco.MjSpec.from_file(str(robot_lib.SCENE_XML))
    robot_lib.attach_robot(spec, RobotConfig(gripper=gripper))
    model = spec.compile()
    robot = Robot.from_model(model)
    data = mujoco.MjData(model)
    out: Record = {"gripper": gripper, "flange_to_tcp_mm": round(robot.T_flange_tcp[2, 3] * 1e3, 2)}
    pad = robot.pad_geom_groups[0]
    out["pad_boxes"] = len(pad)
    out["pad_friction"] = [round(float(model.geom_friction[g][0]), 2) for g in pad]
    out["pad_box_own_mm"] = [
        sorted(round(float(v) * 2e3, 2) for v in model.geom_size[g]) for g in pad
    ]
    if robot.width_table is not None:
        out["max_opening_mm"] = round(float(robot.width_table[0, 1]) * 1e3, 2)
    else:
        finger_joint = [
            j for j in range(model.njnt) if model.jnt_qposadr[j] == robot.finger_qpos_adr[0]
        ]
        out["max_opening_mm"] = round(2 * float(model.jnt_range[finger_joint[0]][1]) * 1e3, 2)
    strokes = []
    for label, width in (("open", MAX_WIDTH), ("half", MAX_WIDTH / 2), ("closed", 0.0)):
        robot.set_configuration(data, HOME_Q, width=width)
        T = robot.T_world_tcp(data)
        Ti = np.linalg.inv(T)
        pts = np.concatenate([_geom_points(model, data, g) for g in pad])
        loc = pts @ Ti[:3, :3].T + Ti[:3, 3]
        finger = [g for g in _gripper_collision_geoms(robot) if robot_part(robot, g) != "palm"]
        palm = [g for g in _gripper_collision_geoms(robot) if robot_part(robot, g) == "palm"]
        fl = np.concatenate([_geom_points(model, data, g) for g in finger])
        fl = fl @ Ti[:3, :3].T + Ti[:3, 3]
        pl = np.concatenate([_geom_points(model, data, g) for g in palm])
        pl = pl @ Ti[:3, :3].T + Ti[:3, 3]
        R = Ti[:3, :3] @ data.geom_xmat[pad[0]].reshape(3, 3)
        strokes.append(
            {
                "state": label,
                "width_mm": round(robot.gripper_width(data) * 1e3, 2),
                # each pad box's full size along the tcp axes (approach, closing, across)
                "pad_box_mm": [
                    [
                        round(float(v) * 2e3, 1)
                        for v in np.abs(
                            (Ti[:3, :3] @ data.geom_xmat[g].reshape(3, 3)) @ model.geom_size[g]
                        )
                    ]
                    for g in pad
                ],
                "pad_extent_mm": {
                    "x": [
                        round(float(loc[:, 0].min()) * 1e3, 1),
                        round(float(loc[:, 0].max()) * 1e3, 1),
                    ],
                    "y": [
                        round(float(loc[:, 1].min()) * 1e3, 1),
                        round(float(loc[:, 1].max()) * 1e3, 1),
                    ],
                    "z": [
                        round(float(loc[:, 2].min()) * 1e3, 1),
                        round(float(loc[:, 2].max()) * 1e3, 1),
                    ],
                },
                "pad_tilt_deg": round(_tilt(R), 1),
                "pad_tip_beyond_tcp_mm": round(float(loc[:, 0].max()) * 1e3, 1),
                "finger_tip_beyond_tcp_mm": round(float(fl[:, 0].max()) * 1e3, 1),
                "finger_outer_half_width_mm": round(float(np.abs(fl[:, 1]).max()) * 1e3, 1),
                "finger_half_depth_mm": round(float(np.abs(fl[:, 2]).max()) * 1e3, 1),
                "palm_face_behind_tcp_mm": round(float(-pl[:, 0].max()) * 1e3, 1),
                "palm_half_width_mm": round(float(np.abs(pl[:, 1]).max()) * 1e3, 1),
                "palm_half_depth_mm": round(float(np.abs(pl[:, 2]).max()) * 1e3, 1),
            }
        )
    out["stroke"] = strokes
    return out


def _tilt(R_tcp_pad: np.ndarray) -> float:
    """Angle [deg] between the pad box's most approach-aligned axis and the approach."""
    col = int(np.argmax(np.abs(R_tcp_pad[0, :])))
    return math.degrees(math.acos(min(1.0, abs(float(R_tcp_pad[0, col])))))


def tip_reach_curve(gripper: str, widths: Sequence[float]) -> list[float]:
    """How far the pad tips reach beyond the tcp [m] at each opening (fingers free)."""
    from ncd_bench.config import RobotConfig

    spec = mujoco.MjSpec.from_file(str(robot_lib.SCENE_XML))
    robot_lib.attach_robot(spec, RobotConfig(gripper=gripper))
    model = spec.compile()
    robot = Robot.from_model(model)
    data = mujoco.MjData(model)
    out = []
    for w in widths:
        robot.set_configuration(data, HOME_Q, width=float(w))
        Ti = np.linalg.inv(robot.T_world_tcp(data))
        pts = np.concatenate([_geom_points(model, data, g) for g in robot.pad_geom_groups[0]])
        out.append(float((pts @ Ti[:3, :3].T + Ti[:3, 3])[:, 0].max()))
    return out


# --- the report ---------------------------------------------------------------------------------


def _rate(n: int, d: int) -> str:
    return f"{n}/{d} ({100 * n / d:.0f}%)" if d else "0/0"


def _stat(vals: Sequence[float | None]) -> str:
    v = [x for x in vals if x is not None]
    if not v:
        return "-"
    return f"{np.median(v):.1f} [{min(v):.1f}, {max(v):.1f}]"


#: Per-attempt quantities at the grasp depth: label -> function of one variant's record.
_DEPTH_ROWS: dict[str, Callable[[Record], float | None]] = {
    "pad tip beyond the planned tcp, posed [mm]": lambda s: (
        None if not s.get("kinematic") else _pad_tip(s, "kinematic") * 1e3
    ),
    "pad tip beyond the planned tcp, measured [mm]": lambda s: (
        None if not s.get("at_depth") else _pad_tip(s) * 1e3
    ),
    "pad bottom above the table, posed [mm]": lambda s: (
        None if not s.get("kinematic") else (_pad_low(s, "kinematic") - TABLE_Z) * 1e3
    ),
    "pad bottom above the table, measured [mm]": lambda s: (
        None if not s.get("at_depth") else (_pad_low(s) - TABLE_Z) * 1e3
    ),
    "pad tilt from the approach, measured [deg]": _pad_tilt,
    "tcp actual - planned, along the approach [mm]": lambda s: (
        None if not s.get("at_depth") else s["at_depth"]["tcp_offset_along_approach_mm"]
    ),
    "tcp error |actual - planned| [mm]": lambda s: (
        None if not s.get("at_depth") else s["at_depth"]["tcp_error_mm"]
    ),
    "opening reached - commanded, before the approach [mm]": lambda s: (
        None
        if s.get("width_opened") is None or s.get("width_commanded") is None
        else (s["width_opened"] - s["width_commanded"]) * 1e3
    ),
    "opening at depth - commanded [mm]": lambda s: (
        None
        if not s.get("at_depth") or s.get("width_commanded") is None
        else (s["at_depth"]["width"] - s["width_commanded"]) * 1e3
    ),
    "target pushed during the approach [mm]": lambda s: s.get("target_shift_mm"),
}


def _unit(cause: str) -> str:
    """What a cause's key measurement is (see :func:`classify`)."""
    if "folded" in cause:
        return "deg pad tilt"
    if "encompassing" in cause:
        return "N squeeze on the object"
    if "pads into the table" in cause:
        return "mm lower than the other's pads"
    if "deeper" in cause:
        return "mm deeper than the other's"
    if "pushed the target" in cause:
        return "mm target shift"
    if "opening" in cause:
        return "mm reached - commanded"
    return ""


def cause_table(records: Sequence[Record], a: str, b: str) -> tuple[list[str], int]:
    """Markdown rows of the causes of the disagreements between ``a`` and ``b``; and how many
    attempts disagree (success, outcome or collided)."""
    causes: Counter[tuple[str, str]] = Counter()
    gone: Counter[tuple[str, str]] = Counter()  # ... that the compensated-tcp run does not have
    values: dict[tuple[str, str], list[float]] = defaultdict(list)
    examples: dict[tuple[str, str], str] = {}
    counterfactual = b == "menagerie" and all("menagerie_tcp" in r for r in records)
    n_dis = 0
    for r in records:
        found = classify(r, a, b)
        if any(k in ("success", "outcome", "collision") for k, *_ in found):
            n_dis += 1
        kinds_left = {k for k, *_ in classify(r, a, "menagerie_tcp")} if counterfactual else set()
        for kind, cause, detail, value in found:
            causes[(kind, cause)] += 1
            if counterfactual and kind not in kinds_left:
                gone[(kind, cause)] += 1
            if value is not None:
                values[(kind, cause)].append(value)
            examples.setdefault(
                (kind, cause), f"scene {r['scene']} attempt {r['attempt']}: {detail}"
            )
    extra = " gone with the tcp compensated |" if counterfactual else ""
    rows = [
        "| kind | cause | count |" + extra + " key measurement, median [min, max] | example |",
        "| --- | --- | --- |" + (" --- |" if counterfactual else "") + " --- | --- |",
    ]
    for (kind, cause), n in sorted(causes.items(), key=lambda kv: (kv[0][0], -kv[1])):
        v = values.get((kind, cause))
        g = f" {gone[(kind, cause)]} |" if counterfactual else ""
        rows.append(
            f"| {kind} | {cause} | {n} |{g} "
            f"{_stat(v) + ' ' + _unit(cause) if v else '-'} | "
            f"{examples[(kind, cause)]} |"
        )
    return rows, n_dis


def agreement(records: Sequence[Record], a: str = "ncd", b: str = "menagerie_tcp") -> Record:
    """How often variants ``a`` and ``b`` agree, over all attempts: in the outcome, in
    success, and in "collided or not" (counts and the number of attempts)."""
    n = len(records)
    return {
        "attempts": n,
        "outcome": sum(r[a]["outcome"] == r[b]["outcome"] for r in records),
        "success": sum(bool(r[a]["success"]) == bool(r[b]["success"]) for r in records),
        "collided": sum(bool(r[a]["collided"]) == bool(r[b]["collided"]) for r in records),
    }


def agreement_markdown(records: Sequence[Record]) -> list[str]:
    """Agreement of ``ncd`` with each Menagerie variant, per policy (Markdown rows)."""
    by_policy: dict[str, list[Record]] = defaultdict(list)
    for r in records:
        by_policy[r["policy"]].append(r)
    rows = [
        "| policy | compared | attempts | same outcome | same success | same collided-or-not |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for policy, recs in by_policy.items():
        for b in ("menagerie_tcp", "menagerie"):
            if not all(b in r for r in recs):
                continue
            ag = agreement(recs, "ncd", b)
            n = ag["attempts"]
            rows.append(
                f"| {policy} | ncd vs {b} | {n} | {_rate(ag['outcome'], n)} | "
                f"{_rate(ag['success'], n)} | {_rate(ag['collided'], n)} |"
            )
    return rows


def summarize(records: Sequence[Record]) -> str:
    """The Markdown tables: outcomes, collision contacts by part, geometry at the grasp depth,
    and the disagreement causes (ours vs Menagerie's; ours vs Menagerie's with the tcp
    compensated)."""
    lines: list[str] = [
        "### Agreement (ncd and menagerie_tcp: tcp rule on; menagerie: rule off)",
        "",
        *agreement_markdown(records),
        "",
    ]
    by_policy: dict[str, list[Record]] = defaultdict(list)
    for r in records:
        by_policy[r["policy"]].append(r)
    for policy, recs in by_policy.items():
        variants = [v for v in VARIANTS if all(v in r for r in recs)]
        ex = [r for r in recs if r.get("grasp_rank") is not None]
        scenes = len({r["scene"] for r in recs})
        head = "| | " + " | ".join(variants) + " |"
        sep = "| --- |" + " --- |" * len(variants)
        lines += [
            f"### {policy}: {len(recs)} attempts on {scenes} scenes ({len(ex)} executed)",
            "",
            head,
            sep,
        ]
        for label, key in (("success", "success"), ("attempts with a collision", "collided")):
            cells = [_rate(sum(bool(r[v][key]) for r in recs), len(recs)) for v in variants]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        for o in sorted({r[v]["outcome"] for r in recs for v in variants}):
            cells = [str(sum(r[v]["outcome"] == o for r in recs)) for v in variants]
            lines.append(f"| outcome {o} | " + " | ".join(cells) + " |")
        ev: dict[str, Counter[str]] = {v: Counter() for v in variants}
        forces: dict[str, dict[str, list[float]]] = {v: defaultdict(list) for v in variants}
        for r in recs:
            for v in variants:
                for e in r[v].get("geom_events") or []:
                    k = f"{e['phase']}: {e['robot_part']} vs {e['other']}"
                    ev[v][k] += 1
                    forces[v][k].append(e["peak_force"])
        keys = sorted(set().union(*(set(c) for c in ev.values())))
        if keys:
            lines += [
                "",
                "Collision contacts (robot geom x obstacle pairs, transit and "
                "approach; count, median peak force):",
                "",
                head,
                sep,
            ]
            for k in keys:
                cells = [
                    f"{ev[v][k]} ({np.median(forces[v][k]):.0f} N)" if ev[v][k] else "0"
                    for v in variants
                ]
                lines.append(f"| {k} | " + " | ".join(cells) + " |")
        lines += [
            "",
            "When the approach has reached the grasp depth (executed attempts; median [min, max]):",
            "",
            head,
            sep,
        ]
        for label, fn in _DEPTH_ROWS.items():
            lines.append(
                f"| {label} | " + " | ".join(_stat([fn(r[v]) for r in ex]) for v in variants) + " |"
            )
        pen = [
            _rate(
                sum(
                    any(
                        p["other"] == "table"
                        for p in (r[v].get("kinematic") or {}).get("penetrations", [])
                    )
                    for r in ex
                ),
                len(ex),
            )
            for v in variants
        ]
        lines.append("| grasp pose (posed) penetrates the table | " + " | ".join(pen) + " |")
        for b in variants[1:]:
            rows, n_dis = cause_table(recs, "ncd", b)
            lines += ["", f"Disagreements ncd vs {b}: {n_dis} of {len(recs)} attempts", ""]
            lines += rows
        lines.append("")
    return "\n".join(lines)


def dimensions_markdown() -> str:
    """Side-by-side dimension table of both grippers (measured on the compiled models)."""
    dims = [gripper_dimensions(g) for g in GRIPPERS]
    lines = ["| dimension [mm] | " + " | ".join(d["gripper"] for d in dims) + " |"]
    lines.append("| --- | " + " | ".join("---" for _ in dims) + " |")
    lines.append("| flange -> tcp | " + " | ".join(str(d["flange_to_tcp_mm"]) for d in dims) + " |")
    lines.append("| max opening | " + " | ".join(str(d["max_opening_mm"]) for d in dims) + " |")
    lines.append("| pad boxes per finger | " + " | ".join(str(d["pad_boxes"]) for d in dims) + " |")
    lines.append("| pad friction | " + " | ".join(str(d["pad_friction"]) for d in dims) + " |")
    lines.append(
        "| pad box(es), own axes, sorted | "
        + " | ".join(str(d["pad_box_own_mm"]) for d in dims)
        + " |"
    )
    keys = [
        ("width_mm", "opening"),
        ("pad_box_mm", "pad box(es) x/y/z (approach, closing, across)"),
        ("pad_extent_mm", "pad extent in the tcp frame"),
        ("pad_tilt_deg", "pad tilt from the approach [deg]"),
        ("pad_tip_beyond_tcp_mm", "pad tip beyond the tcp (+ = deeper)"),
        ("finger_tip_beyond_tcp_mm", "finger (any link) tip beyond the tcp"),
        ("finger_outer_half_width_mm", "finger outer half-width (closing axis)"),
        ("finger_half_depth_mm", "finger half-depth (across)"),
        ("palm_face_behind_tcp_mm", "palm face behind the tcp"),
        ("palm_half_width_mm", "palm half-width (closing axis)"),
        ("palm_half_depth_mm", "palm half-depth (across)"),
    ]
    for i, state in enumerate(("open", "half", "closed")):
        for key, label in keys:
            vals = []
            for d in dims:
                v = d["stroke"][i][key]
                if isinstance(v, dict):
                    v = ", ".join(f"{a} {lo}..{hi}" for a, (lo, hi) in v.items())
                vals.append(str(v))
            lines.append(f"| {state}: {label} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


# --- pictures ---------------------------------------------------------------------------------------


def pick_cases(records: Sequence[Record], n: int) -> list[Record]:
    """Up to ``n`` typical disagreements: the most common causes first, one case each."""
    seen: dict[str, Record] = {}
    counts: Counter[str] = Counter()
    for r in records:
        for kind, cause, _, _ in classify(r):
            if (
                kind in ("success", "collision")
                and r["ncd"].get("qpos_at_depth")
                and r["menagerie"].get("qpos_at_depth")
            ):
                counts[cause] += 1
                seen.setdefault(cause, r)
    return [seen[c] for c, _ in counts.most_common(n)]


def render_case(task: TaskConfig, rec: Record, path: Path, size: int = 480) -> Path:
    """Both grippers (and Menagerie's with the tcp compensated) at the grasp depth of ``rec``,
    side by side, seen across the closing plane from about table level, objects see-through;
    saved as a PNG. Rebuilds the scenes from the record's seed and poses them from its
    ``qpos_at_depth``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scene_a = generate_scene(with_gripper(task, "ncd"), rec["seed"])
    scene_b, _ = twin_scene(scene_a, "menagerie", task)
    T = np.eye(4)
    T[:3, 3] = rec["planned_tcp"]
    approach = np.array(rec["approach"])
    # the grasp frame's z (across the fingers) is the viewing direction: we see the closing plane
    g = GraspBatch.from_array(np.array([rec["grasp"]]))
    T_tcp = planned_tcp(g)
    view = T_tcp[:3, 2]
    images = []
    titles = []
    panels = [
        (v, scene_a if v == "ncd" else scene_b)
        for v in VARIANTS
        if (rec.get(v) or {}).get("qpos_at_depth")
    ]
    for name, scene in panels:
        side = rec[name]
        scene.data.qpos[:] = side["qpos_at_depth"]
        mujoco.mj_forward(scene.model, scene.data)
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = T_tcp[:3, 3] - 0.02 * approach
        cam.distance = 0.22
        d = view if view[2] <= 0 else -view
        cam.azimuth = math.degrees(math.atan2(d[1], d[0]))
        cam.elevation = max(math.degrees(math.asin(float(np.clip(d[2], -1, 1)))), -8.0)
        opt = mujoco.MjvOption()
        opt.flags[mujoco.mjtVisFlag.mjVIS_CONTACTPOINT] = True
        with mujoco.Renderer(scene.model, size, size) as renderer:
            renderer.update_scene(scene.data, camera=cam, scene_option=opt)
            objects = set(scene.object_body_ids)
            for i in range(renderer.scene.ngeom):
                geom = renderer.scene.geoms[i]
                if (
                    geom.objtype == mujoco.mjtObj.mjOBJ_GEOM
                    and int(scene.model.geom_bodyid[geom.objid]) in objects
                ):
                    geom.rgba[3] = 0.35
            images.append(renderer.render().copy())
        low = _pad_low(side)
        titles.append(
            f"{name}: {side['outcome']}{', collided' if side['collided'] else ''}\n"
            f"pad bottom {_mm(low)} mm above table, tip {_mm(_pad_tip(side))} mm past tcp"
        )
    causes = "; ".join(c for _, c, _, _ in classify(rec))
    fig, axes = plt.subplots(1, len(images), figsize=(4.4 * len(images), 5.0))
    for ax, im, title in zip(axes, images, titles):
        ax.imshow(im)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    import textwrap

    fig.suptitle(
        textwrap.fill(
            f"{rec['policy']} scene {rec['scene']} attempt {rec['attempt']}: {causes}", 150
        ),
        fontsize=8,
    )
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.9))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def four_bar_tip_travel(opening: float) -> float:
    """Fingertip travel along the approach [m] at ``opening`` [m], relative to fully open, in the
    geometric model of the real 2F-85 (PhilNad/2f85-python-driver): since issue 20 part 2 the
    single source is :func:`ncd_bench.gripper.fingertip_travel`, which our fingers follow."""
    from ncd_bench.gripper import fingertip_travel

    return fingertip_travel(opening)


def plot_stroke(path: Path) -> Path:
    """Schematic: pad tip reach beyond the tcp vs opening, both grippers (from the models)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    widths = np.linspace(0.0, MAX_WIDTH, 18)
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    for g, style in zip(GRIPPERS, ("-o", "-s")):
        reach = tip_reach_curve(g, widths)
        ax.plot(widths * 1e3, np.array(reach) * 1e3, style, ms=3, label=g)
    ax.plot(
        widths * 1e3,
        [four_bar_tip_travel(w) * 1e3 for w in widths],
        "k--",
        lw=1,
        label="gripper.fingertip_travel: real 2F-85,\ngeometric model (PhilNad/2f85-python-driver)",
    )
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("opening between the pads [mm]")
    ax.set_ylabel("pad tip beyond the tcp [mm]\n(+ = deeper along the approach)")
    ax.set_title("Where the fingertips are, relative to the tcp site (the open tips)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# --- the command line ---------------------------------------------------------------------------


def machine_info() -> str:
    model = platform.processor() or ""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                model = line.split(":", 1)[1].strip()
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, mujoco {mujoco.__version__}"


def run(
    task_name: str,
    policies: Sequence[str],
    scenes: int,
    attempts: int | None,
    out: Path,
    backend: str = "auto",
) -> list[Record]:
    """Replay ``scenes`` scenes per policy into ``out`` (resuming what is there)."""
    task = load_task(task_name)
    out.mkdir(parents=True, exist_ok=True)
    results, done_path = out / "replays.jsonl", out / "scenes_done.jsonl"
    done = {(d["task"], d["policy"], d["scene"]) for d in _read_jsonl(done_path)}
    kept = [r for r in _read_jsonl(results) if (r["task"], r["policy"], r["scene"]) in done]
    tmp = results.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in kept))
    os.replace(tmp, results)
    with results.open("a") as f, done_path.open("a") as fd:
        for policy in policies:
            for i in range(scenes):
                if (task.name, policy, i) in done:
                    continue
                t0 = time.perf_counter()

                def write(rec: Record, policy: str = policy) -> None:
                    f.write(json.dumps(rec) + "\n")
                    f.flush()
                    a, b, c = rec["ncd"], rec["menagerie"], rec["menagerie_tcp"]
                    print(
                        f"  {policy} scene {rec['scene']} attempt {rec['attempt']}: "
                        f"ncd {a['outcome']}{'+C' if a['collided'] else ''} | "
                        f"menagerie {b['outcome']}{'+C' if b['collided'] else ''} | "
                        f"menagerie_tcp {c['outcome']}{'+C' if c['collided'] else ''}",
                        flush=True,
                    )

                recs = replay_scene(task, policy, i, attempts, on_record=write, backend=backend)
                fd.write(
                    json.dumps(
                        {"task": task.name, "policy": policy, "scene": i, "attempts": len(recs)}
                    )
                    + "\n"
                )
                fd.flush()
                print(
                    f"{policy} scene {i}: {len(recs)} attempts, {time.perf_counter() - t0:.0f} s",
                    flush=True,
                )
    return [r for r in _read_jsonl(results) if r["task"] == task.name]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="real_robot_table")
    ap.add_argument("--policy", action="append", help="default: antipodal (repeatable)")
    ap.add_argument("--scenes", type=int, default=10)
    ap.add_argument("--attempts", type=int, default=None, help="default: the task's")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "gripper_replay")
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--render", type=int, default=0, help="pictures of this many cases")
    ap.add_argument("--report-only", action="store_true", help="summarize what is in --out")
    args = ap.parse_args(argv)
    if DEFAULT_MENAGERIE_ROOT.is_dir():
        os.environ.setdefault("MENAGERIE_ROOT", str(DEFAULT_MENAGERIE_ROOT))
    policies = args.policy or ["antipodal"]
    if args.report_only:
        records = [r for r in _read_jsonl(args.out / "replays.jsonl") if r["task"] == args.task]
    else:
        records = run(args.task, policies, args.scenes, args.attempts, args.out, args.backend)
    text = [
        f"# Gripper replay: {args.task}",
        "",
        f"{time.strftime('%Y-%m-%d %H:%M')}, {machine_info()}",
        "",
        summarize(records),
        "## Dimensions (measured on the compiled models, tcp frame)",
        "",
        dimensions_markdown(),
        "",
    ]
    md = "\n".join(text)
    (args.out / "summary.md").write_text(md)
    print(md)
    if args.render:
        task = load_task(args.task)
        for k, rec in enumerate(pick_cases(records, args.render)):
            p = render_case(
                task,
                rec,
                args.out / f"case_{k + 1}_{rec['policy']}_s{rec['scene']}a{rec['attempt']}.png",
            )
            print("wrote", p)
        print("wrote", plot_stroke(args.out / "stroke.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
