"""The scenes of training shards, rebuilt in the simulator from their folder's manifest.

Scenes are deterministic in (task, seed), so a shard's scene can be made again
(:func:`shard_scene`): its complete geometry is the ground truth of the shard's collision
labels (:func:`shard_collision_points`), and its views captured again without depth noise tell
occlusion from noise (:func:`shard_reference`). :func:`training_task` and
:func:`training_pool` say which task and objects the training scenes are made of, for
:mod:`ncd_bench.datagen` and for the rebuild alike.

Layering: world (the scene, the camera), not the executor: the models' evaluation and mining
(:mod:`ncd_bench.models.evaluate`, :mod:`ncd_bench.models.mining`) use it; reading shards
needs only :mod:`ncd_bench.shards`.
"""

from __future__ import annotations

import dataclasses
import fnmatch
from pathlib import Path
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from ncd_bench.assets import ObjectAsset, available_object_sets
from ncd_bench.config import TaskConfig
from ncd_bench.exceptions import NcdBenchError, UnknownObjectError
from ncd_bench.scene import Scene, generate_scene, load_task_assets, resolve_object_set
from ncd_bench.shards import STREAM_TAG, DatagenConfig, shard_recipe
from ncd_bench.wrist_camera import WristCamera

__all__ = [
    "ShardReference",
    "shard_collision_points",
    "shard_reference",
    "shard_scene",
    "training_pool",
    "training_task",
]

FloatArray = npt.NDArray[np.float64]


def training_task(task: TaskConfig, cfg: DatagenConfig) -> TaskConfig:
    """The task as the training data sees it: the depth noise on when ``cfg.camera_noise``,
    and the object set pinned (``auto`` resolved, :func:`~ncd_bench.scene.resolve_object_set`).

    Pinning the set keeps a dataset's manifest, fingerprint and rebuilt scenes the same after
    a YCB import: ``auto`` would otherwise switch sets under an existing folder.
    """
    object_set = resolve_object_set(task)
    if object_set != task.objects.set:
        task = task.replace(objects=dataclasses.replace(task.objects, set=object_set))
    if not cfg.camera_noise or task.camera.noise:
        return task
    return task.replace(camera=dataclasses.replace(task.camera, noise=True))


def training_pool(task: TaskConfig, progress: bool = False) -> list[ObjectAsset]:
    """The task's objects without its novel split: the only objects of training scenes.

    Raises:
        NcdBenchError: fewer non-novel objects than ``objects.count``.
        UnknownObjectError: ``objects.novel`` names an object outside the set (a typo).
    """
    assets = load_task_assets(task, progress=progress)
    known = set(available_object_sets().get(resolve_object_set(task), ())) | {
        a.name for a in assets
    }
    # A typo would put the object into the training data: every entry must name something.
    unknown = sorted(
        entry
        for entry in task.objects.novel
        if not any(fnmatch.fnmatchcase(name, entry) for name in known)
    )
    if unknown:
        raise UnknownObjectError(
            f"task '{task.name}': objects.novel names {unknown}, not objects of the "
            f"'{resolve_object_set(task)}' set"
        )
    pool = [a for a in assets if task.objects.split_of(a.name) == "seen"]
    if len(pool) < task.objects.count:
        raise NcdBenchError(
            f"task '{task.name}': {len(pool)} non-novel objects, but objects.count = "
            f"{task.objects.count}; training scenes may only use non-novel objects"
        )
    return pool


# --- rebuilt shard scenes ---------------------------------------------------------------------


def _rebuild_shard_scene(folder: Path, index: int) -> tuple[Scene, DatagenConfig]:
    task, cfg, shards = shard_recipe(folder)
    if index not in shards:
        raise NcdBenchError(f"{folder}: no shard {index}; shards: {sorted(shards)[:10]}...")
    task = training_task(task, cfg)
    scene = generate_scene(task, int(shards[index]["seed"]), training_pool(task))
    names = [o.name for o in scene.objects]
    if sorted(names) != sorted(shards[index]["objects"]):
        raise NcdBenchError(
            f"{folder}: shard {index} holds {shards[index]['objects']}, the rebuilt scene {names}"
        )
    return scene, cfg


def shard_scene(folder: str | Path, index: int) -> Scene:
    """The simulated scene of shard ``index`` of a datagen folder, rebuilt from its manifest.

    Scenes are deterministic in (task, seed), so this is the scene the shard was captured
    from: its complete geometry is the ground truth of the shard's collision labels.

    Raises:
        NcdBenchError: no manifest, no such shard, or a rebuilt scene with other objects.
    """
    return _rebuild_shard_scene(Path(folder), index)[0]


def _collision_points(scene: Scene, cfg: DatagenConfig) -> FloatArray:
    return scene.geometry().collision_points(
        cfg.labels.collision_spacing,
        table_margin=cfg.ncd_table_margin,
        seed=cfg.labels.collision_seed,
    )


def shard_collision_points(folder: str | Path, index: int) -> FloatArray:
    """Complete geometry (object surfaces and table) of shard ``index``, as its NCD labels used."""
    return _collision_points(*_rebuild_shard_scene(Path(folder), index))


class ShardReference(NamedTuple):
    """The rebuilt scene of a shard, seen two ways the shard does not store.

    Attributes:
        collision_points: The complete geometry of its NCD labels (:func:`shard_collision_points`).
        noise_free_cloud: The shard's camera views captured again **without depth noise** and
            fused the same way (same views and voxels, a ``max_points`` subsample): what the
            cameras could show at best, to tell occlusion from noise in the evaluations.
    """

    collision_points: FloatArray
    noise_free_cloud: FloatArray


def shard_reference(folder: str | Path, index: int, backend: str = "auto") -> ShardReference:
    """:class:`ShardReference` of shard ``index`` (one scene rebuild for both)."""
    scene, cfg = _rebuild_shard_scene(Path(folder), index)
    # Before the capture, as shard_collision_points reads them: a capture ends in mj_forward,
    # which moves the bodies' poses by ~1e-8 m to agree with the settled qpos.
    collision = _collision_points(scene, cfg)
    with WristCamera(scene, backend=backend, rgb=False, noise=False) as camera:
        cloud = camera.capture(np.random.default_rng(0)).cloud.points  # no noise: rng unused
    if len(cloud) > cfg.max_points:
        rng = np.random.default_rng([int(scene.seed), STREAM_TAG])
        cloud = cloud[np.sort(rng.choice(len(cloud), size=cfg.max_points, replace=False))]
    return ShardReference(collision, np.asarray(cloud, np.float64))
