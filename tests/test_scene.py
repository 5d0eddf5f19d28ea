"""Clutter scenes: deterministic, settled, on the table; captures match the true geometry."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

import ncd_bench.scene as scene_lib
from ncd_bench import assets
from ncd_bench.cli import main
from ncd_bench.config import TASKS_DIR, load_task
from ncd_bench.gripper import MAX_WIDTH
from ncd_bench.robot import HOME_Q
from ncd_bench.scene import SceneGenerationError, generate_scene
from ncd_bench.wrist_camera import WristCamera


@pytest.fixture(scope="module")
def pool() -> list[assets.ObjectAsset]:
    return assets.load_object_set("procedural", progress=False)


def _poses(scene) -> np.ndarray:
    return np.array([[*o.pos, *o.quat] for o in scene.objects])


def test_same_task_and_seed_give_the_same_scene(pool) -> None:
    task = load_task("pile")
    a, b = generate_scene(task, 3, pool), generate_scene(task, 3, pool)
    assert [o.name for o in a.objects] == [o.name for o in b.objects]
    np.testing.assert_array_equal(_poses(a), _poses(b))
    c = generate_scene(task, 4, pool)
    assert not np.array_equal(_poses(a), _poses(c))


@pytest.mark.parametrize("name", sorted(p.stem for p in TASKS_DIR.glob("*.yaml")))
def test_every_task_builds_a_settled_scene_that_runs_without_warnings(name: str, pool) -> None:
    task = load_task(name)
    scene = generate_scene(task, task.protocol.seed, pool)
    assert len(scene.objects) == scene.variation.get("object_count", task.objects.count)
    model, data = scene.model, scene.data
    dofs = [model.jnt_dofadr[model.body_jntadr[b]] for b in scene.object_body_ids]
    speeds = [np.linalg.norm(data.qvel[d : d + 3]) for d in dofs]
    assert max(speeds) < task.placement.settle_speed
    start = data.xpos[scene.object_body_ids].copy()
    check = task.placement.settle_check_time
    mujoco.mj_step(model, data, int(round(max(check, 1.0) / model.opt.timestep)))
    assert all(w.number == 0 for w in data.warning)
    # Settled objects stay put while the robot holds its pose: within the settle check's drift
    # over the checked time (the same simulation the check ran), within 1 cm where it is off.
    drift = np.linalg.norm(data.xpos[scene.object_body_ids] - start, axis=1).max()
    assert drift <= (task.placement.settle_drift if check >= 1.0 else 0.01)
    for o in scene.objects:
        assert abs(o.pos[0]) < 0.4 and abs(o.pos[1]) < 0.5 and o.pos[2] > 0


def test_packed_objects_stand_upright_without_overlap(pool) -> None:
    task = load_task("packed")
    scene = generate_scene(task, 1, pool)
    for body in scene.object_poses().values():
        assert body[2, 2] > 0.9  # object z axis still points up
    meshes = [scene.mesh_in_world(o.body) for o in scene.objects]
    for i in range(len(meshes)):
        for j in range(i + 1, len(meshes)):
            d = trimesh.proximity.closest_point(meshes[j], meshes[i].vertices[::10])[1]
            assert d.min() > 1e-3, f"{scene.objects[i].name} touches {scene.objects[j].name}"


def test_removed_object_leaves_the_table(pool) -> None:
    task = load_task("smoke")
    scene = generate_scene(task, 0, pool)
    body = scene.objects[0].body
    scene.remove_object(body)
    assert body not in scene.object_poses()
    mujoco.mj_step(scene.model, scene.data, 200)
    assert scene.data.body(body).xpos[2] < -0.5  # on the floor, not the table


def _distance_to_truth(scene, points: np.ndarray) -> np.ndarray:
    """Distance of each point to the nearest true surface: the table top or an object mesh."""
    dist = np.abs(points[:, 2])  # table top plane z = 0
    for o in scene.objects:
        mesh = scene.mesh_in_world(o.body)
        near = np.linalg.norm(points - mesh.centroid, axis=1) < np.linalg.norm(mesh.extents)
        if near.any():
            d = np.abs(trimesh.proximity.signed_distance(mesh, points[near]))
            dist[near] = np.minimum(dist[near], d)
    return dist


@pytest.mark.parametrize("noise", [False, True])
def test_fused_cloud_matches_true_geometry(pool, noise: bool) -> None:
    task = load_task("packed")
    task = task.replace(camera=type(task.camera)(**{**task.camera.__dict__, "noise": noise}))
    scene = generate_scene(task, 2, pool)
    with WristCamera(scene, rgb=False) as camera:
        obs = camera.capture(np.random.default_rng(0))
    assert len(obs.views) == task.camera.views
    points = obs.cloud.points
    assert len(points) > 5000
    lo, hi = np.asarray(task.camera.workspace)
    assert np.all(points >= lo - 1e-6) and np.all(points <= hi + 1e-6)
    dist = _distance_to_truth(scene, points)
    assert np.median(dist) < (0.0015 if not noise else 0.003)
    assert np.percentile(dist, 90) < 0.005
    # Points on object tops are within 3 mm of the true top surface.
    for o in scene.objects:
        mesh = scene.mesh_in_world(o.body)
        top = mesh.bounds[1, 2]
        inside = (
            (points[:, 0] > mesh.bounds[0, 0])
            & (points[:, 0] < mesh.bounds[1, 0])
            & (points[:, 1] > mesh.bounds[0, 1])
            & (points[:, 1] < mesh.bounds[1, 1])
        )
        if inside.sum() > 20:
            assert abs(points[inside, 2].max() - top) < 0.003 + (0.002 if noise else 0.0)


def test_scene_command_writes_every_output(tmp_path: Path) -> None:
    out = tmp_path / "scene"
    assert main(["scene", "smoke", "--seed", "5", "--out", str(out)]) == 0
    for name in ("scene.json", "camera.json", "depth.npy", "depth.png", "rgb.png", "points.npy"):
        assert (out / name).is_file(), name
    info = json.loads((out / "scene.json").read_text())
    assert info["seed"] == 5 and len(info["objects"]) == 3
    depth = np.load(out / "depth.npy")
    assert depth.dtype == np.float32 and depth.shape == (2, 480, 640)
    points = np.load(out / "points.npy")
    assert points.dtype == np.float32 and points.shape[1] == 3
    cams = json.loads((out / "camera.json").read_text())
    assert len(cams["views"]) == 2 and cams["intrinsics"]["width"] == 640


def test_scenes_command_resumes_only_its_own_task(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "scenes"
    assert main(["scenes", "smoke", "--scenes", "1", "--out", str(out)]) == 0
    assert (
        main(["scenes", "smoke", "--scenes", "1", "--out", str(out)]) == 0
    )  # resumed: nothing new
    assert len((out / "scenes.jsonl").read_text().splitlines()) == 1
    other = tmp_path / "two.yaml"
    other.write_text("objects:\n  set: procedural\n  count: 2\nprotocol:\n  seed: 7\n")
    assert main(["scenes", str(other), "--scenes", "1", "--out", str(out)]) == 2
    assert "another task config" in capsys.readouterr().err


def test_table_top_constant_matches_the_model(pool) -> None:
    from ncd_bench.table import TABLE_HALF_EXTENTS, TABLE_TOP_Z

    scene = generate_scene(load_task("smoke"), 0, pool)
    table = scene.model.geom("table")
    assert table.pos[2] + table.size[2] == pytest.approx(TABLE_TOP_Z)
    assert tuple(table.size[:2]) == pytest.approx(TABLE_HALF_EXTENTS)


class _StubScene:
    """Duck-typed :class:`~ncd_bench.scene.Scene`: what :meth:`~ncd_bench.scene.Scene.geometry`
    reads, without a simulation."""

    def __init__(self, meshes: list[trimesh.Trimesh], z: list[float]) -> None:
        from types import SimpleNamespace

        self._meshes = meshes
        self._z = z
        self.objects = [SimpleNamespace(body=f"object_{i}") for i in range(len(meshes))]
        self.removed: set[str] = set()

    def object_poses(self) -> dict[str, np.ndarray]:
        poses = {}
        for i, o in enumerate(self.objects):
            if o.body not in self.removed:
                t = np.eye(4)
                t[:3, 3] = [0.1 * i, 0.0, self._z[i]]
                poses[o.body] = t
        return poses

    def mesh_in_world(self, body: str) -> trimesh.Trimesh:
        i = int(body.split("_")[1])
        return self._meshes[i].copy().apply_transform(self.object_poses()[body])


def test_geometry_uses_the_objects_on_the_table() -> None:
    meshes = [trimesh.creation.box(extents=(0.04, 0.04, 0.04)) for _ in range(4)]
    scene = _StubScene(meshes, [0.02, 0.02, -0.5, 0.02])  # object 2 fell off the table
    scene.removed.add("object_3")  # object 3 was grasped
    g = scene_lib.Scene.geometry(scene)  # type: ignore[arg-type]
    assert g.object_ids == (0, 1)
    np.testing.assert_allclose(g.meshes[1].bounds.mean(axis=0), [0.1, 0.0, 0.02])
    assert g.table_z == 0.0 and g.table_half_extents == (0.4, 0.5)


def test_auto_uses_ycb_only_with_a_scene_worth_of_it(monkeypatch: pytest.MonkeyPatch) -> None:
    from ncd_bench import assets as asset_lib
    from ncd_bench.config import load_task
    from ncd_bench.scene import resolve_object_set

    task = load_task("pile")  # objects.set: auto, 5 per scene
    assert task.objects.set == "auto"
    for n, want in ((0, "procedural"), (2, "procedural"), (5, "ycb")):
        sets = {"procedural": ["x"], **({"ycb": [f"y{i}" for i in range(n)]} if n else {})}
        monkeypatch.setattr(asset_lib, "available_object_sets", lambda sets=sets: sets)
        assert resolve_object_set(task) == want, n


def _with_placement(task, **changes):
    return dataclasses.replace(task, placement=dataclasses.replace(task.placement, **changes))


#: A 20 cm ball at rest on a 0.3 deg slope (resting on its contact), a stop 2 cm downhill: it
#: passes the speed test (it starts at rest and accelerates at 0.04 m/s^2), then rolls on
#: into the stop about 1 s later.
_SLOW_ROLL_XML = """
<mujoco>
  <option timestep="0.002"/>
  <worldbody>
    <body euler="0 0.3 0">
      <geom type="plane" size="1 1 0.1"/>
      <geom type="box" pos="0.13 0 0.1" size="0.01 0.3 0.1"/>
    </body>
    <body name="ball" pos="0 0 0.0996">
      <freejoint/>
      <geom type="sphere" size="0.1" mass="0.5"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_settle_check_catches_a_slow_roll() -> None:
    """An object that passes the speed test and then rolls: the check sees it and settles on.

    (This used real-robot table seed 6, whose pile rolled 15 mm after passing the speed test
    with the old gripper model; with the four-bar gripper of issue 20 part 2 no seed of the
    first 400 rolls, since a pile's settling depends on the model's floating-point order,
    docs/gripper.md. So the roll is built here.)
    """
    task = load_task("real_robot_table")
    drifts, times = {}, {}
    for check in (0.0, 1.0):
        model = mujoco.MjModel.from_xml_string(_SLOW_ROLL_XML)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        ids = [model.body("ball").id]
        times[check] = scene_lib._settle(
            model, data, ids, _with_placement(task, settle_check_time=check)
        )
        start = data.xpos[ids].copy()
        mujoco.mj_step(model, data, int(round(1.0 / model.opt.timestep)))
        drifts[check] = np.linalg.norm(data.xpos[ids] - start, axis=1).max()
    assert times[0.0] is not None and times[0.0] < 0.1  # the speed test alone: at once
    assert drifts[0.0] > 0.01
    assert times[1.0] is not None and times[1.0] > 0.5  # settled on until it stopped
    assert drifts[1.0] <= task.placement.settle_drift


def test_a_pile_that_starts_inside_the_gripper_is_redrawn(monkeypatch) -> None:
    """Real-robot table seed 20: the drop column reaches the gripper at its home pose."""
    task = load_task("real_robot_table")
    pool = scene_lib.load_task_assets(task)
    place, inside = scene_lib._place_objects, []

    def spy(model, data, chosen, body_ids, task, rng):
        found = place(model, data, chosen, body_ids, task, rng)
        inside.append(scene_lib._starts_inside_something(model, data, body_ids))
        return found

    monkeypatch.setattr(scene_lib, "_place_objects", spy)
    legacy = generate_scene(_with_placement(task, redraw_start_contacts=False), 20, pool)
    # Without the check the first draw, which starts inside, is simulated. What its violent
    # start does next is chaotic (on some CPUs it settles and is kept, on others it blows up or
    # throws an object off the table and a later check rejects it), so only that is asserted.
    assert inside[0] and legacy.resamples == len(inside) - 1
    inside.clear()
    scene = generate_scene(task, 20, pool)
    assert inside[0] and not inside[-1]
    assert scene.resamples == len(inside) - 1 >= 1


def test_packed_outlines_are_tested_by_separating_axes() -> None:
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert scene_lib._apart(square, square + [1.02, 0.0], 0.01)
    assert not scene_lib._apart(square, square + [1.005, 0.0], 0.01)
    assert not scene_lib._apart(square, square + [0.5, 0.5], 0.0)
    # Two long thin bars side by side: their bounding circles overlap, the bars do not.
    bar = np.array([[0.0, 0.0], [0.2, 0.0], [0.2, 0.02], [0.0, 0.02]])
    assert scene_lib._apart(bar, bar + [0.0, 0.03], 0.005)
    # A diamond next to a square's corner: apart only along the diamond's own edge normal.
    diamond = np.array([[0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]) * 0.5 + [1.6, 1.6]
    assert scene_lib._apart(square, diamond, 0.01)
    # A flat projection (all points on a line) falls back to its bounding box.
    flat = scene_lib._footprint(np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]]))
    assert flat.shape == (4, 2) and np.ptp(flat[:, 0]) == pytest.approx(0.2)


def test_packed_placements_never_overlap(pool) -> None:
    task = load_task("packed")
    for seed in range(5):  # five draws of fresh spots for each scene's objects
        scene = generate_scene(task, seed, pool)
        model, data = scene.model, mujoco.MjData(scene.model)
        scene.robot.set_configuration(data, HOME_Q, width=MAX_WIDTH)  # as generate_scene does
        rng = np.random.default_rng(seed)
        ids = scene.object_body_ids
        assert scene_lib._place_objects(model, data, scene.assets, ids, task, rng)
        assert not scene_lib._starts_inside_something(model, data, ids)


def test_no_valid_scene_names_the_reasons(pool) -> None:
    task = _with_placement(load_task("packed"), region=((0.0, 0.0), (0.04, 0.04)), max_attempts=2)
    with pytest.raises(SceneGenerationError, match="no free spot for a packed object: 2"):
        generate_scene(task, 0, pool)
