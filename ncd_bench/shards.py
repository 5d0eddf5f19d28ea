"""Training shards on disk: their format, their folder's recipe, and reading them back.

A datagen folder (:func:`ncd_bench.datagen.generate_dataset`; the keys are defined in
:mod:`ncd_bench.datagen`'s docstring) holds one ``scene_{i:05d}.npz`` shard per training scene
and a ``manifest.json`` with the task and the :class:`DatagenConfig` it was made with. This
module is what reading such a folder needs: the layout (:data:`SHARD_KEYS`,
:data:`TRIAL_KEYS`, :data:`MANIFEST_NAME`), the recipe (:class:`DatagenConfig`, the seeds and
splits, :func:`fingerprint`, :func:`shard_recipe`), :func:`load_shard` and
:class:`GraspSceneDataset`. It imports no MuJoCo, no scene and no executor, so training
(:mod:`ncd_bench.models`) reads shards without the simulator. Rebuilding a shard's scene (its
complete geometry, a capture without noise) needs the simulator:
:mod:`ncd_bench.shard_scenes`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from ncd_bench.config import TaskConfig, from_dict, plain_data
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.grasp import GRASP_ARRAY_LEN
from ncd_bench.gripper import MAX_WIDTH, SIM_GRIPPER_REVISION
from ncd_bench.labels import LabelConfig

__all__ = [
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "SEED_OFFSET",
    "SHARD_KEYS",
    "SPLITS",
    "STREAM_TAG",
    "TRIAL_KEYS",
    "DatagenConfig",
    "GraspSceneDataset",
    "check_format",
    "fingerprint",
    "load_manifest",
    "load_shard",
    "scene_seed",
    "shard_recipe",
    "split_task",
    "validate_shard",
]

#: Version of the shard layout and the folder's manifest (bumped on any change of keys or
#: definitions). 2: the fingerprint is of the whole task and config (1 left out the keys added
#: later at the values of before them); a folder of another version is refused
#: (:func:`load_manifest`): regenerate it.
FORMAT_VERSION = 2
#: Training scene ``i`` uses seed ``protocol.seed + SEED_OFFSET + i``: benchmark scenes use
#: ``protocol.seed + i`` with ``i < protocol.scenes``, so the two never meet.
SEED_OFFSET = 10_000
#: The folder's index of shards.
MANIFEST_NAME = "manifest.json"

#: Every shard key with its dtype and shape (``N`` points, ``M`` labels, ``K`` NCD pairs).
SHARD_KEYS: dict[str, tuple[type[np.generic], tuple[str | int, ...]]] = {
    "points": (np.float32, ("N", 3)),
    "normals": (np.float32, ("N", 3)),
    "objectness": (np.uint8, ("N",)),
    "point_object_id": (np.int32, ("N",)),
    "graspness": (np.float32, ("N",)),
    "label_grasps": (np.float32, ("M", GRASP_ARRAY_LEN)),
    "label_mu": (np.float32, ("M",)),
    "label_collision": (np.uint8, ("M",)),
    "label_empty": (np.uint8, ("M",)),
    "label_object_id": (np.int32, ("M",)),
    "label_grasp_points": (np.float32, ("M", 3)),
    "ncd_grasps": (np.float32, ("K", GRASP_ARRAY_LEN)),
    "ncd_collision": (np.uint8, ("K",)),
    "ncd_near_miss": (np.uint8, ("K",)),
}
#: Keys of shards made with ``DatagenConfig.physics_trials`` > 0 (``T`` trials): the label
#: candidates executed in physics, whether the arm reached each (a grasp without an IK solution
#: says nothing about itself) and whether it lifted its object (:mod:`ncd_bench.grasp_trials`).
TRIAL_KEYS: dict[str, tuple[type[np.generic], tuple[str | int, ...]]] = {
    "trial_index": (np.int32, ("T",)),
    "trial_reachable": (np.uint8, ("T",)),
    "trial_lifted": (np.uint8, ("T",)),
}
#: Distinguishes the datagen random streams of a seed from any other use of that seed.
STREAM_TAG = 0xDA7A


# --- configuration ---------------------------------------------------------------------------


def _default_labels() -> LabelConfig:
    # GraspNet's grid, thinned (1 cm point spacing, 4 views per point instead of 0.8 cm and 6):
    # 0.4x the candidates, which keeps a 5-object scene near 10 s and its shard near 4 MB.
    return LabelConfig(point_spacing=0.01, views_per_point=4)


@dataclass(frozen=True)
class DatagenConfig:
    """Parameters of the training data (definitions in the module docstring).

    Attributes:
        ncd_pairs: NCD grasps per scene ``K``.
        near_miss_fraction: Fraction of ``K`` that are near-misses (half free, half colliding).
        max_points: Observed points kept per scene (uniform random subsample).
        camera_noise: Capture with the depth noise on, whatever the task's ``camera.noise``.
        labels: Analytic label parameters (point spacing, views, angles, depths, ...); its
            collision spacing and seed also give the NCD's collision points.
        objectness_distance: A point within this of an object mesh is an object point [m].
        graspness_radius: Candidates whose grasp point is this close count for graspness [m].
        graspness_mu: Friction level of a good grasp for graspness.
        width_range: Widths of the surface grasps [m].
        depth_range: Depths of the surface grasps [m].
        center_offset_range: Centre offsets ``s`` along the inward normal [m] (negative:
            outside the surface).
        normal_cone: Half-angle of the narrow approach cone around the inward normal [rad].
        approach_cone: Half-angle of the wide approach cone [rad].
        cone_fraction: Probability of the wide cone.
        object_seed_fraction: Probability that a seed point is an object point.
        max_approach_z: Approaches with a larger world z component (from below the table) are
            mirrored.
        ncd_round: Surface candidates drawn and labelled per round.
        ncd_max_candidates: Surface candidates drawn at most per scene.
        ncd_table_margin: Table points of the NCD's collision points cover this much around the
            objects [m] (the whole table by default, so that grasps near the workspace edges see
            the table as well).
        near_miss_step: Position and width/depth change per walk unit [m].
        near_miss_step_rad: Rotation per walk unit [rad].
        near_miss_max_units: Walks that have not flipped after this many units are dropped.
        near_miss_resolution: The two grasps of a pair are at most this many units apart.
        near_miss_min_seeds: Fewer collision-free labels than this: free surface grasps join
            the seeds.
        label_margin: An NCD grasp is kept only if its label also holds with the GSR grown
            (free) or shrunk (colliding) by this much [m], so that no scene point lies within
            round-off of a GSR face and any exact collision kernel gives the same label.
        physics_trials: Collision-free label candidates executed in physics per scene, each
            alone from the settled scene (half label-good, half not;
            :mod:`ncd_bench.grasp_trials`), stored as ``trial_index``, ``trial_reachable``, ``trial_lifted``.
            0: none.
    """

    ncd_pairs: int = 20_000
    near_miss_fraction: float = 0.3
    max_points: int = 20_000
    camera_noise: bool = True
    labels: LabelConfig = field(default_factory=_default_labels)
    objectness_distance: float = 0.003
    graspness_radius: float = 0.01
    graspness_mu: float = 0.6
    width_range: tuple[float, float] = (0.01, MAX_WIDTH)
    depth_range: tuple[float, float] = (0.005, 0.04)
    center_offset_range: tuple[float, float] = (-0.01, 0.02)
    normal_cone: float = math.radians(15.0)
    approach_cone: float = math.radians(60.0)
    cone_fraction: float = 0.5
    object_seed_fraction: float = 0.9
    max_approach_z: float = 0.5
    ncd_round: int = 50_000
    ncd_max_candidates: int = 400_000
    ncd_table_margin: float = 0.5
    near_miss_step: float = 0.001
    near_miss_step_rad: float = math.radians(1.0)
    near_miss_max_units: float = 16.0
    near_miss_resolution: float = 0.5
    near_miss_min_seeds: int = 32
    label_margin: float = 1e-6
    physics_trials: int = 0

    def __post_init__(self) -> None:
        for name in ("width_range", "depth_range", "center_offset_range"):
            lo, hi = (float(v) for v in getattr(self, name))
            object.__setattr__(self, name, (lo, hi))
            _require(lo <= hi, name, "must be (lo, hi) with lo <= hi")
        _require(self.ncd_pairs >= 2, "ncd_pairs", "must be >= 2")
        _require(0.0 <= self.near_miss_fraction <= 1.0, "near_miss_fraction", "must be in [0, 1]")
        _require(self.max_points >= 1, "max_points", "must be >= 1")
        _require(self.objectness_distance > 0, "objectness_distance", "must be > 0")
        _require(self.graspness_radius > 0, "graspness_radius", "must be > 0")
        _require(self.graspness_mu > 0, "graspness_mu", "must be > 0")
        _require(self.width_range[0] >= 0, "width_range", "must be >= 0")
        _require(self.depth_range[0] > 0, "depth_range", "must be > 0")
        _require(0 < self.normal_cone <= math.pi, "normal_cone", "must be in (0, pi]")
        _require(0 < self.approach_cone <= math.pi, "approach_cone", "must be in (0, pi]")
        for name in ("cone_fraction", "object_seed_fraction"):
            _require(0.0 <= getattr(self, name) <= 1.0, name, "must be in [0, 1]")
        _require(-1 <= self.max_approach_z <= 1, "max_approach_z", "must be in [-1, 1]")
        _require(self.ncd_round >= 1, "ncd_round", "must be >= 1")
        _require(self.ncd_max_candidates >= 1, "ncd_max_candidates", "must be >= 1")
        _require(self.ncd_table_margin >= 0, "ncd_table_margin", "must be >= 0")
        _require(self.near_miss_step > 0, "near_miss_step", "must be > 0")
        _require(self.near_miss_step_rad > 0, "near_miss_step_rad", "must be > 0")
        _require(
            0 < self.near_miss_resolution <= self.near_miss_max_units,
            "near_miss_resolution",
            "must be in (0, near_miss_max_units]",
        )
        _require(self.near_miss_min_seeds >= 0, "near_miss_min_seeds", "must be >= 0")
        _require(0 <= self.label_margin < 1e-3, "label_margin", "must be in [0, 1 mm)")
        _require(self.physics_trials >= 0, "physics_trials", "must be >= 0")

    @property
    def near_miss_pair_count(self) -> int:
        """Near-miss pairs per scene (each pair is one free and one colliding grasp)."""
        return int(round(self.near_miss_fraction * self.ncd_pairs / 2))

    def to_dict(self) -> dict[str, Any]:
        """Plain data (lists for tuples), every key, as recorded in the manifest."""
        return plain_data(dataclasses.asdict(self))


def _require(ok: bool, name: str, message: str) -> None:
    if not ok:
        raise ValueError(f"DatagenConfig.{name} {message}")


# --- scenes and seeds ------------------------------------------------------------------------


def scene_seed(task: TaskConfig, index: int) -> int:
    """Seed of training scene ``index`` (never a benchmark scene's seed)."""
    return task.protocol.seed + SEED_OFFSET + index


#: Held-out evaluation splits and the shift of their protocol seed (train: 0). Training scene
#: ``i`` has seed ``protocol.seed + SEED_OFFSET + i``; a shift of 10^5 per split keeps every
#: split's seeds apart for up to 90 000 scenes.
SPLITS = {"train": 0, "test-seen": 100_000, "test-novel": 200_000}


def split_task(task: TaskConfig, split: str) -> TaskConfig:
    """The task whose training scenes are the scenes of ``split``.

    * ``train``: the task itself (non-novel objects, seeds ``protocol.seed + SEED_OFFSET + i``);
    * ``test-seen``: held-out scenes of the same (seen) objects, other seeds;
    * ``test-novel``: held-out scenes of the novel objects only (never in training data).

    Raises:
        NcdBenchError: unknown split, or a task without novel objects for ``test-novel``.
    """
    if split not in SPLITS:
        raise NcdBenchError(f"unknown split '{split}'; splits: {', '.join(SPLITS)}")
    if split == "train":
        return task
    protocol = dataclasses.replace(task.protocol, seed=task.protocol.seed + SPLITS[split])
    if split == "test-seen":
        return task.replace(name=f"{task.name}[{split}]", protocol=protocol)
    if not task.objects.novel:
        raise NcdBenchError(f"task '{task.name}' has no novel objects (objects.novel)")
    objects = dataclasses.replace(task.objects, names=tuple(task.objects.novel), novel=())
    return task.replace(name=f"{task.name}[{split}]", protocol=protocol, objects=objects)


def fingerprint(task: TaskConfig, cfg: DatagenConfig) -> str:
    """Hash of everything the data depend on (task, config, layout version).

    The task's name, description and benchmark protocol (scene count, attempts) do not change
    the data and are left out; the protocol's seed does. Every other key of the task and the
    config enters. Data with physics trials also name the simulated gripper's revision
    (:data:`~ncd_bench.gripper.SIM_GRIPPER_REVISION`) and the task's ``executor`` section: the
    trials ran on them. The labels do not, so data without trials leave the section out.
    """
    data_task = task.to_dict()
    for key in ("name", "description"):
        data_task.pop(key, None)
    data_task["protocol"] = {"seed": task.protocol.seed}
    if not cfg.physics_trials:  # trials depend on how a grasp is executed, labels do not
        data_task.pop("executor", None)
    identity = {"format": FORMAT_VERSION, "task": data_task, "config": cfg.to_dict()}
    if cfg.physics_trials:  # trial outcomes depend on the simulated gripper, labels do not
        identity["sim_gripper_revision"] = SIM_GRIPPER_REVISION
    blob = json.dumps(identity, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# --- reading shards --------------------------------------------------------------------------


def validate_shard(arrays: Mapping[str, np.ndarray]) -> None:
    """Check keys, dtypes and the consistency of ``N``, ``M`` and ``K``.

    Raises:
        ValueError: a key is missing or an array has the wrong dtype or shape.
    """
    missing = [k for k in SHARD_KEYS if k not in arrays]
    if missing:
        raise ValueError(f"shard is missing {missing}")
    present_trials = [k for k in TRIAL_KEYS if k in arrays]
    if present_trials and len(present_trials) != len(TRIAL_KEYS):
        raise ValueError(f"shard has {present_trials} but not all of {list(TRIAL_KEYS)}")
    keys = {**SHARD_KEYS, **(TRIAL_KEYS if present_trials else {})}
    sizes: dict[str, int] = {}
    for key, (dtype, shape) in keys.items():
        a = arrays[key]
        if a.dtype != dtype:
            raise ValueError(f"{key}: dtype {a.dtype}, expected {np.dtype(dtype)}")
        if a.ndim != len(shape):
            raise ValueError(f"{key}: shape {a.shape}, expected {shape}")
        for dim, want in zip(a.shape, shape, strict=True):
            if isinstance(want, int):
                if dim != want:
                    raise ValueError(f"{key}: shape {a.shape}, expected {shape}")
            elif sizes.setdefault(want, dim) != dim:
                raise ValueError(f"{key}: {want} = {dim}, but {sizes[want]} elsewhere")
    if present_trials and len(arrays["trial_index"]):
        index = arrays["trial_index"]
        if index.min() < 0 or index.max() >= sizes["M"]:
            raise ValueError(f"trial_index: out of range of the {sizes['M']} labels")


def load_shard(path: str | Path) -> dict[str, np.ndarray]:
    """Read one shard into plain arrays (all of :data:`SHARD_KEYS`).

    Raises:
        ValueError: the file is not a complete, consistent shard (truncated, corrupt, or an
            older layout).
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
        # Truncated files fail to open, corrupt ones on reading (CRC, inflate, header).
        raise ValueError(f"{path}: not a readable shard: {exc}") from exc
    try:
        validate_shard(arrays)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return arrays


def load_manifest(folder: str | Path) -> dict[str, Any]:
    """A datagen folder's ``manifest.json``, of this version's layout (:data:`FORMAT_VERSION`).

    Raises:
        NcdBenchError: no manifest, or one of another format version (written by another
            version of ncd-bench: regenerate the folder).
    """
    path = Path(folder) / MANIFEST_NAME
    if not path.is_file():
        raise NcdBenchError(f"{folder}: no {MANIFEST_NAME}; is it an ncd-bench datagen folder?")
    manifest = json.loads(path.read_text())
    check_format(manifest, path)
    return manifest


def check_format(meta: dict[str, Any] | None, path: str | Path) -> dict[str, Any] | None:
    """``meta`` (a manifest, or a shard's json), refused when it is of another format version
    than :data:`FORMAT_VERSION`; None passes.

    Raises:
        NcdBenchError: another version, naming the file, both versions and what to do.
    """
    if meta is not None and meta.get("format_version") != FORMAT_VERSION:
        raise NcdBenchError(
            f"{path}: data format version {meta.get('format_version')}, but this version of "
            f"ncd-bench reads version {FORMAT_VERSION} only (its fingerprints are computed "
            "otherwise); regenerate the data (ncd-bench datagen into a new folder)"
        )
    return meta


def shard_recipe(
    folder: str | Path,
) -> tuple[TaskConfig, DatagenConfig, dict[int, dict[str, Any]]]:
    """The task, the config and the shards (by index) of a datagen folder, from its manifest.

    Raises:
        NcdBenchError: no manifest, one of another format version, or one whose task and
            config do not give its fingerprint.
    """
    manifest = load_manifest(folder)
    task = from_dict(TaskConfig, manifest["task"])
    cfg = from_dict(DatagenConfig, manifest["config"])
    if fingerprint(task, cfg) != manifest["fingerprint"]:
        raise NcdBenchError(
            f"{folder}: its manifest's task and config do not give its fingerprint "
            "(edited, or written by another version of ncd-bench); regenerate the shards"
        )
    return task, cfg, {int(s["index"]): s for s in manifest["shards"]}


class GraspSceneDataset(Dataset):
    """The shards of a :func:`~ncd_bench.datagen.generate_dataset` folder, one scene per item.

    Items are dicts of tensors with the :data:`SHARD_KEYS` (uint8 flags become ``torch.bool``,
    int32 ids ``torch.int64``, float32 stays) plus ``scene_index``; batching scenes of different
    sizes is left to the model code.

    Args:
        root: The folder (its ``manifest.json`` lists the shards; without one, every
            ``scene_*.npz`` is used).
        keys: Only these keys (default: all).
    """

    def __init__(self, root: str | Path, keys: Sequence[str] | None = None) -> None:
        self.root = Path(root)
        if (self.root / MANIFEST_NAME).is_file():
            shards = load_manifest(self.root)["shards"]
            self.files = [self.root / s["file"] for s in shards]
            self.indices = [int(s["index"]) for s in shards]
        else:
            self.files = sorted(self.root.glob("scene_*.npz"))
            self.indices = [int(p.stem.split("_")[1]) for p in self.files]
        unknown = set(keys or ()) - set(SHARD_KEYS)
        if unknown:
            raise KeyError(f"unknown shard keys {sorted(unknown)}; valid: {list(SHARD_KEYS)}")
        self.keys = tuple(keys) if keys is not None else tuple(SHARD_KEYS)

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        arrays = load_shard(self.files[item])
        out: dict[str, torch.Tensor] = {}
        for key in self.keys:
            a = arrays[key]
            if a.dtype == np.uint8:
                out[key] = torch.from_numpy(a.astype(bool))
            elif a.dtype == np.int32:
                out[key] = torch.from_numpy(a.astype(np.int64))
            else:
                out[key] = torch.from_numpy(a)
        out["scene_index"] = torch.tensor(self.indices[item], dtype=torch.int64)
        return out
