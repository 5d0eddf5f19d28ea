"""Training data of the learned grasp detector and of Neural Collision Detection (NCD).

One shard per training scene. Scene ``i`` of a task uses the seed
``task.protocol.seed + SEED_OFFSET + i`` (the benchmark uses ``protocol.seed + i`` with
``i < protocol.scenes``, far below the offset), and only the task's non-novel objects: novel
objects never appear in training data, evaluation scenes may contain them. Per scene:

1. **Scene and observation.** :func:`~ncd_bench.scene.generate_scene`, then one multi-view
   capture with the depth noise on (:class:`~ncd_bench.wrist_camera.WristCamera`; whatever the task's
   ``camera.noise`` says, when ``DatagenConfig.camera_noise`` is set): the fused, noisy cloud a
   policy sees. At most ``max_points`` of its points are kept (uniform random subsample).
2. **Analytic grasp labels** on the ground-truth meshes: :func:`~ncd_bench.labels.label_scene`
   with ``DatagenConfig.labels`` (per candidate: min-mu, collision, empty, object id).
3. **Per observed point** (:mod:`ncd_bench.point_labels`): ``objectness`` (within
   ``objectness_distance`` of an object mesh, and nearer to it than to the table plane),
   ``point_object_id`` (that object's id, else -1) and GSNet-style ``graspness`` (the fraction of
   good analytic candidates among those whose grasp point, ``label_grasp_points``, lies within
   ``graspness_radius``).
4. **NCD pairs** ``(G, C(P, G) > 0)`` (:mod:`ncd_bench.ncd_pairs`), labelled with the exact
   collision function on the **complete** scene geometry, never on the partial observed cloud:
   surface grasps around the observed cloud and hard near-misses walked from the labels'
   collision-free grasps until the label flips, each kept only when its label also holds
   ``label_margin`` inside the GSR's faces; ``ncd_pairs`` grasps, about 50/50, shuffled, rounded
   to float32 before they are labelled.

Shard ``scene_{i:05d}.npz`` (sizes and times in ``docs/datagen.md``); flags are uint8
(1 = true), ids int32, everything else float32:

=====================  =========  ==============================================================
key                    shape      meaning
=====================  =========  ==============================================================
``points``             (N, 3)     observed (fused, noisy) cloud, world frame [m]
``normals``            (N, 3)     its outward unit normals
``objectness``         (N,)       uint8, see 3.
``point_object_id``    (N,)       int32, see 3.
``graspness``          (N,)       float32 in [0, 1], see 3.
``label_grasps``       (M, 9)     analytic candidates ``(x, v, phi, w, d)``
``label_mu``           (M,)       min friction level of force closure (0 = none)
``label_collision``    (M,)       uint8, exact C(P, G) > 0 on the scene geometry
``label_empty``        (M,)       uint8, nothing between the fingers
``label_object_id``    (M,)       int32, object the candidate was sampled on
``label_grasp_points`` (M, 3)     where each candidate's approach axis enters its object
``ncd_grasps``         (K, 9)     NCD training grasps
``ncd_collision``      (K,)       uint8, 1 = collides (exact C(P, G) > 0)
``ncd_near_miss``      (K,)       uint8, 1 = from a near-miss walk, 0 = surface grasp
=====================  =========  ==============================================================

plus ``scene_{i:05d}.json`` (seed, objects, counts, timings, the npz's size and SHA-256) and, for
the whole folder, ``manifest.json`` (the shards with their counts, the task and the
:class:`DatagenConfig`). Each file is written to a temporary name and renamed into place, the
npz before its json, so a json that names an npz with the right size and hash marks a complete
shard: a rerun with ``resume`` skips those and redoes missing, truncated or corrupt ones. Scenes
are independent, seeded jobs, so the data do not depend on ``workers``.

This module drives the data: one scene's shard (:func:`generate_scene_data`) and the folder
(:func:`generate_dataset`). The per-point labels and the NCD pairs, which need no simulator, are
:mod:`ncd_bench.point_labels`'s and :mod:`ncd_bench.ncd_pairs`'s. Reading the data back (the layout, :class:`DatagenConfig`, the seeds and
:func:`fingerprint`, :func:`load_shard`, :class:`GraspSceneDataset`) is :mod:`ncd_bench.shards`'s,
which imports no simulator, so training does not depend on the executor; a shard's scene rebuilt
(:func:`shard_scene`, :func:`shard_collision_points`, :func:`shard_reference`) and the training
task and pool are :mod:`ncd_bench.shard_scenes`'s. Both are re-exported here.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from concurrent.futures import as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ncd_bench.assets import ObjectAsset
from ncd_bench.assets.pipeline import file_sha256
from ncd_bench.config import (
    TaskConfig,
    load_task,
)
from ncd_bench.exceptions import (
    NcdBenchError,
    SimulationError,
    UnreachableError,
)
from ncd_bench.grasp_trials import (
    TRIAL_LIFTED,
    TRIAL_UNREACHABLE,
    run_trials,
    sample_trial_candidates,
    trial_code,
)
from ncd_bench.io_utils import atomic_path
from ncd_bench.labels import label_scene
from ncd_bench.ncd_pairs import scene_ncd_pairs
from ncd_bench.point_labels import label_grasp_points, point_labels
from ncd_bench.process_pool import spawn_pool
from ncd_bench.scene import SceneGenerationError, generate_scene
from ncd_bench.shard_scenes import (
    ShardReference,
    shard_collision_points,
    shard_reference,
    shard_scene,
    training_pool,
    training_task,
)
from ncd_bench.shards import (
    FORMAT_VERSION,
    MANIFEST_NAME,
    SEED_OFFSET,
    SHARD_KEYS,
    SPLITS,
    STREAM_TAG,
    TRIAL_KEYS,
    DatagenConfig,
    GraspSceneDataset,
    check_format,
    fingerprint,
    load_shard,
    scene_seed,
    split_task,
    validate_shard,
)
from ncd_bench.wrist_camera import WristCamera

__all__ = [
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "SEED_OFFSET",
    "SHARD_KEYS",
    "SPLITS",
    "TRIAL_KEYS",
    "DatagenConfig",
    "GraspSceneDataset",
    "SceneData",
    "generate_dataset",
    "generate_scene_data",
    "load_shard",
    "scene_seed",
    "ShardReference",
    "shard_collision_points",
    "shard_reference",
    "shard_scene",
    "split_task",
    "training_pool",
    "training_task",
    "validate_shard",
    "write_shard",
    "fingerprint",
]

# The physics trials' random stream, apart from the others (added later; the others stay as
# they were).
_TRIAL_TAG = 0x7121A1


# --- one scene -------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SceneData:
    """The arrays of one shard (:data:`SHARD_KEYS`) and its metadata."""

    arrays: dict[str, np.ndarray]
    meta: dict[str, Any]


def generate_scene_data(
    task: TaskConfig,
    index: int,
    cfg: DatagenConfig | None = None,
    pool: Sequence[ObjectAsset] | None = None,
    backend: str = "auto",
) -> SceneData:
    """Everything of training scene ``index`` (module docstring), without writing anything.

    Args:
        task: The task (its non-novel objects, placement, camera).
        index: Training scene index (seed :func:`scene_seed`).
        cfg: Data parameters.
        pool: The training objects (default :func:`training_pool`).
        backend: Depth render backend.

    Returns:
        The shard arrays and the metadata (seed, objects, counts, timings).

    Raises:
        SceneGenerationError: the scene could not be generated.
        SimulationError: the physics diverged while the objects settled.
        UnreachableError: a camera view cannot be reached.
        NcdBenchError: ``pool`` contains a novel object.
    """
    cfg = cfg or DatagenConfig()
    task = training_task(task, cfg)
    seed = scene_seed(task, index)
    pool = list(pool) if pool is not None else training_pool(task)
    if any(task.objects.split_of(a.name) == "novel" for a in pool):
        raise NcdBenchError("the training pool contains novel objects")
    rng_capture, rng_points, rng_labels, *rngs = (
        np.random.default_rng(s) for s in np.random.SeedSequence([seed, STREAM_TAG]).spawn(5)
    )
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    tick = t0

    def lap(name: str) -> None:
        nonlocal tick
        now = time.perf_counter()
        timings[name] = round(now - tick, 4)
        tick = now

    scene = generate_scene(task, seed, pool)
    lap("scene_s")
    with WristCamera(scene, backend=backend, rgb=False) as camera:
        obs = camera.capture(rng_capture)
    cloud_points, cloud_normals = obs.cloud.points, obs.cloud.normals
    if len(cloud_points) > cfg.max_points:
        keep = np.sort(rng_points.choice(len(cloud_points), size=cfg.max_points, replace=False))
        cloud_points, cloud_normals = cloud_points[keep], cloud_normals[keep]
    lap("capture_s")

    geometry = scene.geometry()
    labels = label_scene(geometry, cfg.labels, rng_labels)
    lap("labels_s")
    grasp_points = label_grasp_points(geometry, labels)
    objectness, point_object_id, graspness = point_labels(
        cloud_points, geometry, labels, grasp_points, cfg
    )
    lap("points_s")

    ncd = scene_ncd_pairs(geometry, labels, cloud_points, cloud_normals, objectness, cfg, rngs)
    timings.update(ncd.timings)
    trials: dict[str, np.ndarray] = {}
    if cfg.physics_trials:
        tick = time.perf_counter()
        # A stream of its own: the other arrays are those of the same scene without trials.
        rng_trials = np.random.default_rng([seed, STREAM_TAG, _TRIAL_TAG])
        tried = sample_trial_candidates(labels, cfg.physics_trials, cfg.graspness_mu, rng_trials)
        results = run_trials(scene, labels.grasps[tried], task.executor)
        codes = np.array([trial_code(r) for r in results], dtype=np.int8)
        trials = {
            "trial_index": tried.astype(np.int32),
            "trial_reachable": (codes != TRIAL_UNREACHABLE).astype(np.uint8),
            "trial_lifted": (codes == TRIAL_LIFTED).astype(np.uint8),
        }
        lap("trials_s")

    arrays: dict[str, np.ndarray] = {
        "points": np.asarray(cloud_points, np.float32),
        "normals": np.asarray(cloud_normals, np.float32),
        "objectness": objectness,
        "point_object_id": point_object_id,
        "graspness": graspness,
        "label_grasps": labels.grasps.array.astype(np.float32),
        "label_mu": labels.mu.astype(np.float32),
        "label_collision": labels.collision.astype(np.uint8),
        "label_empty": labels.empty.astype(np.uint8),
        "label_object_id": labels.object_ids.astype(np.int32),
        "label_grasp_points": grasp_points.astype(np.float32),
        "ncd_grasps": ncd.grasps,
        "ncd_collision": ncd.collision,
        "ncd_near_miss": ncd.near_miss,
        **trials,
    }
    timings["total_s"] = round(time.perf_counter() - t0, 4)
    good = labels.good(cfg.graspness_mu)
    meta: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "status": "ok",
        "index": index,
        "seed": seed,
        "task": task.name,
        "camera_noise": task.camera.noise,
        "objects": [
            {
                "id": i,
                "name": o.name,
                "set": o.object_set,
                "on_table": i in geometry.object_ids,
            }
            for i, o in enumerate(scene.objects)
        ],
        "counts": {
            "points": int(len(cloud_points)),
            "points_captured": int(len(obs.cloud)),
            "object_points": int(objectness.sum()),
            "graspable_points": int((graspness > 0).sum()),
            "label_grasps": int(len(labels)),
            "label_collision_free": int((~labels.collision).sum()),
            "label_good": int(good.sum()),
            **ncd.counts,
            **(
                {
                    "trials": int(len(trials["trial_index"])),
                    "trials_lifted": int(trials["trial_lifted"].sum()),
                    "trials_unreachable": int((trials["trial_reachable"] == 0).sum()),
                }
                if trials
                else {}
            ),
        },
        "timings": timings,
    }
    return SceneData(arrays, meta)


# --- shards on disk --------------------------------------------------------------------------


def _shard_name(index: int) -> str:
    return f"scene_{index:05d}"


def _write_atomic(path: Path, write: Callable[[Any], None], mode: str = "wb") -> None:
    """Write through ``write(file)`` into a temporary file, then rename it onto ``path``
    (:func:`ncd_bench.io_utils.atomic_path`: fsync-ed, the temp file removed on an error)."""
    with atomic_path(path) as tmp, tmp.open(mode) as f:
        write(f)


def _write_json(path: Path, obj: Any) -> None:
    _write_atomic(path, lambda f: f.write(json.dumps(obj, indent=1)), mode="w")


def write_shard(out: Path, data: SceneData, fprint: str) -> dict[str, Any]:
    """Write ``scene_<i>.npz`` and then ``scene_<i>.json`` atomically; returns the json."""
    out = Path(out)
    name = _shard_name(int(data.meta["index"]))
    npz, meta_path = out / f"{name}.npz", out / f"{name}.json"
    # The json goes first and comes back last: in between, the shard reads as incomplete.
    meta_path.unlink(missing_ok=True)
    _write_atomic(npz, lambda f: np.savez_compressed(f, **data.arrays))
    meta = {
        **data.meta,
        "fingerprint": fprint,
        "npz": {"file": npz.name, "bytes": npz.stat().st_size, "sha256": file_sha256(npz)},
        "shapes": {k: list(v.shape) for k, v in data.arrays.items()},
    }
    _write_json(meta_path, meta)
    return meta


def _read_meta(out: Path, index: int) -> dict[str, Any] | None:
    path = out / f"{_shard_name(index)}.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return check_format(meta, path) if isinstance(meta, dict) else None  # old data: refused


def _is_complete(out: Path, meta: dict[str, Any]) -> bool:
    """The json's shard is there with the recorded size and hash (or the scene failed)."""
    if meta.get("status") == "failed":
        return True
    info = meta.get("npz")
    if meta.get("status") != "ok" or not isinstance(info, dict):
        return False
    npz = out / str(info.get("file"))
    try:
        if npz.stat().st_size != info.get("bytes"):
            return False
    except OSError:
        return False
    return file_sha256(npz) == info.get("sha256")


# --- the dataset -----------------------------------------------------------------------------


def _failed_meta(task: TaskConfig, index: int, error: Exception) -> dict[str, Any]:
    return {
        "format_version": FORMAT_VERSION,
        "status": "failed",
        "index": index,
        "seed": scene_seed(task, index),
        "task": task.name,
        "error": f"{type(error).__name__}: {error}",
    }


def _scene_job(
    args: tuple[TaskConfig, int, DatagenConfig, str, str, str],
) -> dict[str, Any]:
    """One scene, generated and written (runs in a worker process or in this one)."""
    task, index, cfg, out, backend, fprint = args
    try:
        data = generate_scene_data(task, index, cfg, training_pool(task), backend)
    except (SceneGenerationError, SimulationError, UnreachableError) as exc:
        # Deterministic: the same seed fails again, so the failure is recorded as the result.
        meta = {**_failed_meta(task, index, exc), "fingerprint": fprint}
        _write_json(Path(out) / f"{_shard_name(index)}.json", meta)
        return meta
    return write_shard(Path(out), data, fprint)


def _manifest(out: Path, task: TaskConfig, cfg: DatagenConfig, fprint: str) -> dict[str, Any]:
    shards, failed = [], []
    for path in sorted(out.glob("scene_*.json")):
        try:
            meta = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if meta.get("fingerprint") != fprint or not _is_complete(out, meta):
            continue
        if meta["status"] == "failed":
            failed.append({k: meta[k] for k in ("index", "seed", "error")})
            continue
        shards.append(
            {
                "index": meta["index"],
                "seed": meta["seed"],
                "file": meta["npz"]["file"],
                "bytes": meta["npz"]["bytes"],
                "objects": [o["name"] for o in meta["objects"]],
                "counts": meta["counts"],
                "seconds": meta["timings"]["total_s"],
            }
        )
    totals = {
        key: int(sum(s["counts"][key] for s in shards))
        for key in ("points", "label_grasps", "ncd_grasps", "ncd_colliding", "ncd_near_miss")
    }
    if cfg.physics_trials:
        for key in ("trials", "trials_lifted", "trials_unreachable"):
            totals[key] = int(sum(s["counts"].get(key, 0) for s in shards))
    return {
        "format_version": FORMAT_VERSION,
        "fingerprint": fprint,
        "seed_offset": SEED_OFFSET,
        "task": task.to_dict(),
        "config": cfg.to_dict(),
        "novel_objects": list(task.objects.novel),
        "shards": shards,
        "failed": failed,
        "totals": {**totals, "scenes": len(shards), "bytes": sum(s["bytes"] for s in shards)},
    }


def generate_dataset(
    task: TaskConfig | str,
    n_scenes: int,
    out: Path,
    workers: int = 1,
    resume: bool = True,
    progress: bool = True,
    cfg: DatagenConfig | None = None,
    backend: str = "auto",
) -> Path:
    """Generate training scenes ``0 .. n_scenes - 1`` of a task into ``out``.

    Args:
        task: A task config or a task name / YAML path.
        n_scenes: Scenes to generate.
        out: Output folder (created).
        workers: Parallel processes over scenes (the data do not depend on it).
        resume: Keep complete shards already in ``out`` (their json names an npz of the
            recorded size and hash); without it every scene is regenerated.
        progress: Show a tqdm bar.
        cfg: Data parameters.
        backend: Depth render backend.

    Returns:
        The path of ``manifest.json``.

    Raises:
        NcdBenchError: ``out`` holds shards of another task or config (with ``resume``), or the
            task has too few non-novel objects.
    """
    from tqdm import tqdm

    cfg = cfg or DatagenConfig()
    task = load_task(task) if isinstance(task, str) else task
    task = training_task(task, cfg)
    if n_scenes < 0:
        raise ValueError(f"n_scenes must be >= 0, got {n_scenes}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fprint = fingerprint(task, cfg)
    training_pool(task, progress=progress)  # fail fast, and build the asset cache once
    todo = []
    for i in range(n_scenes):
        meta = _read_meta(out, i) if resume else None
        if meta is not None and meta.get("fingerprint") != fprint:
            raise NcdBenchError(
                f"{out / (_shard_name(i) + '.json')} was generated with another task or "
                "config; use another output folder (or resume=False to overwrite)"
            )
        if meta is None or not _is_complete(out, meta):
            todo.append(i)
    jobs = [(task, i, cfg, str(out), backend, fprint) for i in todo]
    bar = tqdm(total=len(jobs), desc=f"{task.name} datagen", disable=not progress)
    manifest = out / MANIFEST_NAME
    try:
        if workers > 1 and jobs:
            # Spawned, not forked: a fork of a process that has rendered before (an earlier
            # in-process scene) deadlocks in the software GL driver's threads.
            with spawn_pool(min(workers, len(jobs))) as pool:
                futures = [pool.submit(_scene_job, job) for job in jobs]
                for fut in as_completed(futures):
                    fut.result()
                    bar.update(1)
        else:
            for job in jobs:
                _scene_job(job)
                bar.update(1)
    finally:
        bar.close()
        # Written even after an error, so the finished shards are indexed.
        _write_json(manifest, _manifest(out, task, cfg, fprint))
    return manifest
