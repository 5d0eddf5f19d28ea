"""Tests for ncd_bench.datagen: training shards of the grasp detector and of NCD."""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from conftest import light_datagen_config

from ncd_bench import datagen
from ncd_bench.collision import grasp_collides
from ncd_bench.config import TaskConfig, load_task
from ncd_bench.datagen import (
    MANIFEST_NAME,
    SEED_OFFSET,
    SHARD_KEYS,
    DatagenConfig,
    GraspSceneDataset,
    fingerprint,
    generate_dataset,
    load_shard,
    scene_seed,
    training_pool,
    training_task,
    validate_shard,
)
from ncd_bench.exceptions import NcdBenchError, UnknownObjectError
from ncd_bench.grasp import GraspBatch
from ncd_bench.labels import label_scene
from ncd_bench.ncd_pairs import sample_surface_grasps
from ncd_bench.point_labels import label_grasp_points, point_labels
from ncd_bench.scene import generate_scene, resolve_object_set
from ncd_bench.scene_collision import SceneCollider
from ncd_bench.scene_geometry import SceneGeometry
from ncd_bench.shards import shard_recipe

#: Procedural objects that need no convex decomposition (cheap on a cold asset cache).
NAMES = ("ball_tennis", "box_gelatin", "box_small", "can_tuna", "foam_brick", "marker")
NOVEL = ("ball_tennis", "marker")
#: Light settings: the tests need the logic, not the density.
CFG = light_datagen_config()


@pytest.fixture(scope="module")
def task() -> TaskConfig:
    """The smoke task restricted to six objects, two of them novel."""
    base = load_task("smoke")
    return base.replace(objects=replace(base.objects, names=NAMES, novel=NOVEL))


@pytest.fixture(scope="module")
def dataset(task: TaskConfig, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("datagen")
    generate_dataset(task, 1, out, progress=False, cfg=CFG)
    return out


@pytest.fixture(scope="module")
def shard(dataset: Path) -> dict[str, np.ndarray]:
    return load_shard(dataset / "scene_00000.npz")


def _meta(root: Path, index: int = 0) -> dict:
    return json.loads((root / f"scene_{index:05d}.json").read_text())


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


# --- shards ----------------------------------------------------------------------------------


def test_shard_has_every_key_with_consistent_shapes(
    dataset: Path, shard: dict[str, np.ndarray], task: TaskConfig
) -> None:
    validate_shard(shard)
    assert set(shard) == set(SHARD_KEYS)
    n, m, k = len(shard["points"]), len(shard["label_grasps"]), len(shard["ncd_grasps"])
    assert 1000 < n <= CFG.max_points
    assert m > 100
    assert k == CFG.ncd_pairs
    assert np.allclose(np.linalg.norm(shard["normals"], axis=1), 1.0, atol=1e-3)
    # Point labels: ids only on object points, graspness a fraction, only on object points.
    obj = shard["objectness"].astype(bool)
    assert 0 < obj.sum() < n
    assert np.all((shard["point_object_id"] >= 0) == obj)
    g = shard["graspness"]
    assert np.all((g >= 0) & (g <= 1)) and np.all(g[~obj] == 0)
    assert set(np.unique(shard["label_object_id"])) <= set(range(task.objects.count))

    meta = _meta(dataset)
    assert meta["status"] == "ok" and meta["seed"] == task.protocol.seed + SEED_OFFSET
    assert meta["camera_noise"] is True  # the smoke task has it off: datagen turns it on
    assert meta["counts"]["ncd_grasps"] == k and meta["counts"]["label_grasps"] == m
    assert meta["shapes"]["points"] == [n, 3]
    manifest = json.loads((dataset / MANIFEST_NAME).read_text())
    assert [s["file"] for s in manifest["shards"]] == ["scene_00000.npz"]
    assert manifest["config"]["ncd_pairs"] == CFG.ncd_pairs
    assert manifest["totals"]["ncd_grasps"] == k


def test_ncd_labels_are_the_exact_collision_on_the_full_scene(
    shard: dict[str, np.ndarray], task: TaskConfig
) -> None:
    train = training_task(task, CFG)
    scene = generate_scene(train, scene_seed(task, 0), training_pool(train))
    lc = CFG.labels
    points = scene.geometry().collision_points(
        lc.collision_spacing, table_margin=CFG.ncd_table_margin, seed=lc.collision_seed
    )
    rng = np.random.default_rng(0)
    near = np.flatnonzero(shard["ncd_near_miss"] == 1)
    surface = np.flatnonzero(shard["ncd_near_miss"] == 0)
    subset = np.concatenate([rng.choice(near, 150, replace=False), rng.choice(surface, 250)])
    got = grasp_collides(points, shard["ncd_grasps"][subset].astype(np.float64))
    np.testing.assert_array_equal(got, shard["ncd_collision"][subset].astype(bool))


def test_ncd_labels_are_balanced(shard: dict[str, np.ndarray]) -> None:
    rate = shard["ncd_collision"].mean()
    assert 0.3 <= rate <= 0.7
    near = shard["ncd_near_miss"] == 1
    # Near-misses come in (free, colliding) pairs.
    assert abs(near.sum() - CFG.near_miss_fraction * CFG.ncd_pairs) <= 0.05 * CFG.ncd_pairs
    assert shard["ncd_collision"][near].mean() == pytest.approx(0.5)
    # Surface grasps stay within the sampling ranges.
    g = shard["ncd_grasps"]
    assert np.all((g[:, 7] >= 0.01 - 1e-6) & (g[:, 7] <= 0.085 + 1e-6))
    assert np.all((g[:, 8] >= 0.005 - 1e-6) & (g[:, 8] <= 0.04 + 1e-6))
    assert np.all((g[:, 6] >= 0) & (g[:, 6] <= math.pi + 1e-6))


def test_resume_skips_finished_and_redoes_broken_shards(
    dataset: Path, shard: dict[str, np.ndarray], task: TaskConfig, tmp_path: Path
) -> None:
    out = tmp_path / "copy"
    shutil.copytree(dataset, out)
    npz = out / "scene_00000.npz"
    before = npz.stat().st_mtime_ns
    generate_dataset(task, 1, out, progress=False, cfg=CFG)
    assert npz.stat().st_mtime_ns == before

    # Truncated (a crash while copying): redone, in a worker process, to the same data.
    data = npz.read_bytes()
    npz.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError):
        load_shard(npz)
    generate_dataset(task, 1, out, workers=2, progress=False, cfg=CFG)
    _same(load_shard(npz), shard)

    # Corrupt in place (same size): the hash in the json catches it.
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0xFF
    npz.write_bytes(bytes(data))
    generate_dataset(task, 1, out, progress=False, cfg=CFG)
    _same(load_shard(npz), shard)
    assert _meta(out)["npz"]["sha256"] != ""


def test_resume_refuses_data_of_another_config(dataset: Path, task: TaskConfig) -> None:
    with pytest.raises(NcdBenchError, match="another task or config"):
        generate_dataset(task, 1, dataset, progress=False, cfg=replace(CFG, ncd_pairs=1000))


def test_novel_objects_never_appear_in_training_scenes(dataset: Path, task: TaskConfig) -> None:
    names = {o["name"] for o in _meta(dataset)["objects"]}
    assert names and not names & set(NOVEL)
    pool = {a.name for a in training_pool(task)}
    assert pool == set(NAMES) - set(NOVEL)
    # Training seeds never coincide with the benchmark's.
    assert scene_seed(task, 0) >= task.protocol.seed + task.protocol.scenes
    too_few = task.replace(objects=replace(task.objects, count=5))
    with pytest.raises(NcdBenchError, match="non-novel"):
        training_pool(too_few)


def test_dataset_yields_tensors(dataset: Path, shard: dict[str, np.ndarray]) -> None:
    ds = GraspSceneDataset(dataset)
    assert len(ds) == 1
    item = ds[0]
    assert int(item["scene_index"]) == 0
    assert item["points"].dtype == torch.float32 and item["points"].shape == shard["points"].shape
    assert item["ncd_collision"].dtype == torch.bool
    assert item["point_object_id"].dtype == torch.int64
    assert torch.equal(item["ncd_collision"], torch.from_numpy(shard["ncd_collision"] == 1))
    only = GraspSceneDataset(dataset, keys=["ncd_grasps", "ncd_collision"])[0]
    assert set(only) == {"ncd_grasps", "ncd_collision", "scene_index"}
    with pytest.raises(KeyError):
        GraspSceneDataset(dataset, keys=["nope"])


# --- the pieces ------------------------------------------------------------------------------


def test_surface_grasps_follow_the_sampling_rules() -> None:
    rng = np.random.default_rng(1)
    # Seeds 10 cm apart: a centre (at most 2 cm off its seed) is nearest to its own seed.
    grid = np.stack(np.meshgrid(*[np.arange(5) * 0.1] * 3, indexing="ij"), axis=-1)
    points = grid.reshape(-1, 3)
    # Upward-facing normals (as seen from above): no approach comes from below the table.
    dirs = rng.normal(size=(5000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    normals = dirs[dirs[:, 2] >= 0.5][: len(points)]
    mask = np.arange(len(points)) < 25
    arr = sample_surface_grasps(points, normals, mask, 4000, CFG, rng)
    assert arr.shape == (4000, 9) and arr.dtype == np.float32
    v = arr[:, 3:6]
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-5)
    seed = np.argmin(np.linalg.norm(arr[:, None, :3] - points[None], axis=2), axis=1)
    # The centre lies on the seed's normal line, within the offset range along -n.
    off = arr[:, :3] - points[seed]
    along = np.einsum("ij,ij->i", off, -normals[seed])
    assert np.allclose(np.linalg.norm(off, axis=1), np.abs(along), atol=1e-5)
    lo, hi = CFG.center_offset_range
    assert np.all((along >= lo - 1e-5) & (along <= hi + 1e-5))
    # Approaches within the wide cone of -n; about half in the narrow one (plus the part of
    # the wide cone that lies inside it: (1 - cos 15) / (1 - cos 60) of it).
    cos = np.einsum("ij,ij->i", v, -normals[seed])
    assert np.all(cos >= math.cos(CFG.approach_cone) - 1e-5)
    assert 0.48 < np.mean(cos >= math.cos(CFG.normal_cone) - 1e-5) < 0.6
    assert np.all((arr[:, 6] >= 0) & (arr[:, 6] < math.pi))
    # Most seeds are object points (object_seed_fraction = 0.9).
    assert np.mean(seed < 25) > 0.85
    # Sideways normals: approaches that would come from below the table are mirrored.
    side = np.column_stack([np.ones(len(points)), np.zeros((len(points), 2))])
    arr = sample_surface_grasps(points, side, mask, 4000, CFG, rng)
    assert np.all(arr[:, 5] <= CFG.max_approach_z + 1e-6)


def test_point_labels_follow_their_definitions() -> None:
    box = trimesh.creation.box(extents=(0.05, 0.04, 0.06))
    box.apply_translation([0.0, 0.0, 0.03])
    geometry = SceneGeometry((box,), (0,))
    labels = label_scene(geometry, CFG.labels, np.random.default_rng(0))
    grasp_points = label_grasp_points(geometry, labels)
    # Grasp points lie on the box surface, on each candidate's approach axis behind its centre.
    _, dist, _ = trimesh.proximity.closest_point(box, grasp_points)
    assert np.all(dist < 1e-6)
    back = np.einsum("ij,ij->i", grasp_points - labels.grasps.centers, labels.grasps.approaches)
    assert np.all(back <= 1e-9)

    rng = np.random.default_rng(0)
    on_box, _ = trimesh.sample.sample_surface(box, 300, seed=1)
    on_box = on_box[on_box[:, 2] > 0.004]  # not the bottom face (on the table)
    table = np.column_stack([rng.uniform(0.05, 0.1, 50), rng.uniform(-0.1, 0.1, 50), np.zeros(50)])
    beside = np.array([[0.0265, 0.0, 0.0]])  # on the table, 1.5 mm from the box's base
    hover = np.array([[0.0, 0.0, 0.065]])  # 5 mm above the top face
    points = np.concatenate([on_box, table, beside, hover])
    objectness, ids, graspness = point_labels(points, geometry, labels, grasp_points, CFG)
    n_box = len(on_box)
    assert objectness[:n_box].all() and not objectness[n_box:].any()
    assert np.all(ids[:n_box] == 0) and np.all(ids[n_box:] == -1)
    # Brute force: fraction of candidates within 1 cm (by grasp point) that are good at 0.6.
    good = labels.good(CFG.graspness_mu)
    near = np.linalg.norm(on_box[:, None] - grasp_points[None], axis=2) <= CFG.graspness_radius
    total = near.sum(axis=1)
    expected = np.where(total > 0, (near & good).sum(axis=1) / np.maximum(total, 1), 0.0)
    np.testing.assert_allclose(graspness[:n_box], expected, atol=1e-6)
    assert graspness[:n_box].max() > 0 and np.all(graspness[n_box:] == 0)


def test_labels_are_kept_only_when_they_hold_a_margin_inside_the_gsr() -> None:
    # A top-down grasp whose fingertips (at x = d, i.e. z = 0.1 - d) end just above or below a
    # point under the left finger (y = -(w/2 + w_f/2)).
    w, d = 0.04, 0.02
    grasp = np.array([[0.0, 0.0, 0.1, 0.0, 0.0, -1.0, 0.0, w, d]], dtype=np.float32)
    y = float(GraspBatch.from_array(grasp.astype(np.float64)).rotations()[0, :, 1] @ [0, 1, 0])
    tip = 0.1 - float(np.float32(d))
    # Half a micrometre above the tip is inside the finger, below it outside.
    for offset, inside in ((-5e-7, False), (5e-7, True)):
        point = np.array([[0.0, -y * (w / 2 + 0.005), tip + offset]])
        collide = SceneCollider.from_points(
            np.concatenate([point, point]), -1.0, np.random.default_rng(0)
        )
        assert collide(grasp)[0] == inside
        # Within 1 um of a face: ambiguous either way.
        assert not collide.unambiguous(grasp, inside, 1e-6)[0]
        assert collide.unambiguous(grasp, inside, 1e-7)[0]


def test_load_shard_rejects_non_shards(tmp_path: Path) -> None:
    bad = tmp_path / "bad.npz"
    np.savez(bad, points=np.zeros((3, 3), np.float32))
    with pytest.raises(ValueError, match="missing"):
        load_shard(bad)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable shard"):
        load_shard(tmp_path / "junk.npz")


def test_config_validates() -> None:
    with pytest.raises(ValueError, match="near_miss_fraction"):
        DatagenConfig(near_miss_fraction=1.5)
    with pytest.raises(ValueError, match="width_range"):
        DatagenConfig(width_range=(0.08, 0.02))
    assert DatagenConfig().near_miss_pair_count == 3000


def test_surface_grasps_skip_points_without_a_normal() -> None:
    """A fused cloud can hold points with a degenerate (zero) normal: they are never seeds."""
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.05, 0.05, (50, 3))
    nrm = np.tile([0.0, 0.0, 1.0], (50, 1))
    nrm[::5] = 0.0
    g = sample_surface_grasps(pts, nrm, np.ones(50, bool), 500, CFG, rng)
    assert np.isfinite(g).all()
    with pytest.raises(ValueError, match="normal"):
        sample_surface_grasps(pts, np.zeros_like(nrm), np.ones(50, bool), 5, CFG, rng)


def test_datagen_pins_the_object_set(dataset: Path, task: TaskConfig) -> None:
    # "auto" resolved once, at generation: a later YCB import must not change what the
    # folder's manifest (and the scenes rebuilt from it) mean.
    manifest = json.loads((dataset / MANIFEST_NAME).read_text())
    assert manifest["task"]["objects"]["set"] == resolve_object_set(task) != "auto"
    auto = task.replace(objects=replace(task.objects, set="auto"))
    assert training_task(auto, CFG).objects.set == resolve_object_set(auto) != "auto"
    # the shipped weights' training task names its set
    assert load_task("train_scenes").objects.set == "procedural"


def test_a_misspelt_novel_object_is_refused(task: TaskConfig) -> None:
    typo = task.replace(objects=replace(task.objects, novel=("marker", "ball_tenis")))
    with pytest.raises(UnknownObjectError, match="ball_tenis"):
        training_pool(typo)


def test_every_placement_key_enters_the_fingerprint(task: TaskConfig) -> None:
    # The fingerprint is of the whole task and config (format 2): pinned for the shipped
    # weights' training task, so that a change of it is seen (docs/datagen.md).
    assert fingerprint(load_task("train_scenes"), DatagenConfig()) == "ef3faa892c57ffe3"
    flip = not task.placement.redraw_start_contacts
    other = task.replace(placement=replace(task.placement, redraw_start_contacts=flip))
    assert fingerprint(other, CFG) != fingerprint(task, CFG)
    check = task.replace(placement=replace(task.placement, settle_check_time=0.5))
    drift = check.replace(placement=replace(check.placement, settle_drift=0.01))
    assert len({fingerprint(t, CFG) for t in (task, check, drift)}) == 3
    assert CFG.to_dict()["physics_trials"] == 0  # every key of the config too


def _as_0_1_0_wrote_it(meta: dict) -> dict:
    """A manifest (or a shard's json) as ncd-bench 0.1.0 wrote it: format version 1."""
    return {**meta, "format_version": 1}


def test_data_of_another_format_version_are_refused_naming_it(
    dataset: Path, task: TaskConfig, tmp_path: Path
) -> None:
    """A folder of 0.1.0 (format version 1: fingerprints that left out the keys added later)
    is neither read (recipe, training, mining, the dataset), nor resumed by datagen: the error
    names the file, both versions and says to regenerate."""
    from ncd_bench.models.mining import mine_candidates
    from ncd_bench.models.train import _load_scenes
    from ncd_bench.shards import FORMAT_VERSION, load_manifest

    assert FORMAT_VERSION == 2 and load_manifest(dataset)["format_version"] == FORMAT_VERSION
    old = tmp_path / "old"
    shutil.copytree(dataset, old)
    manifest = json.loads((old / MANIFEST_NAME).read_text())
    (old / MANIFEST_NAME).write_text(json.dumps(_as_0_1_0_wrote_it(manifest)))
    message = (
        rf"{old / MANIFEST_NAME}: data format version 1, but this version of ncd-bench reads "
        rf"version {FORMAT_VERSION} only .*regenerate the data"
    )
    with pytest.raises(NcdBenchError, match=message):
        shard_recipe(old)
    with pytest.raises(NcdBenchError, match=message):
        GraspSceneDataset(old)
    with pytest.raises(NcdBenchError, match=message):
        _load_scenes(old, None)  # type: ignore[arg-type]  # refused before the config is read
    with pytest.raises(NcdBenchError, match=message):
        mine_candidates("no-weights.pt", old, tmp_path / "mined")
    (old / "scene_00000.json").write_text(json.dumps(_as_0_1_0_wrote_it(_meta(dataset))))
    with pytest.raises(NcdBenchError, match=r"scene_00000\.json: data format version 1"):
        generate_dataset(task, 1, old, progress=False, cfg=CFG)
    assert (
        load_shard(old / "scene_00000.npz").keys() == load_shard(dataset / "scene_00000.npz").keys()
    )


def test_the_executor_section_enters_the_fingerprint_only_with_physics_trials() -> None:
    task, trials = load_task("train_scenes"), DatagenConfig(physics_trials=6)
    other = task.replace(executor=replace(task.executor, success_height=0.15))
    assert fingerprint(other, DatagenConfig()) == fingerprint(task, DatagenConfig())  # labels
    assert fingerprint(other, trials) != fingerprint(task, trials)  # trial outcomes use it
    assert fingerprint(task, trials) != fingerprint(task, DatagenConfig())


# --- physics trials ----------------------------------------------------------------------------


def test_physics_trials_execute_label_candidates_and_leave_the_rest_of_the_shard_alone(
    task: TaskConfig,
    dataset: Path,
    shard: dict[str, np.ndarray],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from ncd_bench.datagen import TRIAL_KEYS

    cfg = replace(CFG, physics_trials=6)
    assert fingerprint(task, cfg) != fingerprint(task, CFG)
    # Trial outcomes depend on the simulated gripper (labels do not): its revision is named.
    with_trials, without = fingerprint(task, cfg), fingerprint(task, CFG)
    with monkeypatch.context() as patch:
        patch.setattr("ncd_bench.shards.SIM_GRIPPER_REVISION", 1)
        assert fingerprint(task, cfg) != with_trials
        assert fingerprint(task, CFG) == without
    # The trials run with the task's executor section; this one changes only which contacts
    # are collision events, which the stored outcomes do not record.
    task = task.replace(executor=replace(task.executor, contact_force_threshold=0.6))
    real_run_trials, executors = datagen.run_trials, []

    def run_trials(scene, grasps, executor):
        executors.append(executor)
        return real_run_trials(scene, grasps, executor)

    monkeypatch.setattr(datagen, "run_trials", run_trials)
    generate_dataset(task, 1, tmp_path, progress=False, cfg=cfg)
    assert executors == [task.executor]
    tried = load_shard(tmp_path / "scene_00000.npz")
    assert set(tried) == set(SHARD_KEYS) | set(TRIAL_KEYS)
    # Same scene, labels and NCD pairs as without trials (the trials draw from their own stream,
    # and the scene state they start from is restored).
    _same({k: tried[k] for k in SHARD_KEYS}, shard)
    index, lifted = tried["trial_index"], tried["trial_lifted"].astype(bool)
    assert len(index) == 6 and len(np.unique(index)) == 6
    assert not tried["label_collision"][index].any()  # only collision-free candidates
    assert not (lifted & ~tried["trial_reachable"].astype(bool)).any()  # no lift without IK
    assert lifted.any(), "the sampled half of label-good grasps lifted nothing"
    counts = _meta(tmp_path)["counts"]
    assert counts["trials"] == 6 and counts["trials_lifted"] == int(lifted.sum())
    # A shard with some of the trial keys only is refused.
    broken = dict(tried)
    del broken["trial_lifted"]
    with pytest.raises(ValueError, match="not all of"):
        validate_shard(broken)
