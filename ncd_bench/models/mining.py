"""Candidate mining: the detector's own candidates on the training scenes, with exact labels.

NCD judges the detector's candidates at inference, but the shards' NCD pairs are grasps sampled
around the surface (random widths, depths and offsets) and sub-millimetre near-misses; the
analytic label grasps (``loss.ncd_label_fraction``) are closer, yet they are the ideal grasps,
not the detector's slightly-off ones. :func:`mine_candidates` runs a trained network on every
training shard's observed cloud and labels each candidate it proposes (before NMS) by the exact
``C(P, G)`` on the complete scene geometry, rebuilt from the shard's seed
(:func:`~ncd_bench.shard_scenes.shard_collision_points`). A later training stage draws part of its
NCD pairs from them (``loss.ncd_candidate_fraction``, ``TrainConfig.candidates``): on-policy
hard examples, as in hard-negative mining.

Output folder: ``scene_XXXXX.npz`` per shard and ``mined.json`` naming the data fingerprint,
the weights (sha256) and the settings; a rerun resumes, and refuses a folder mined from other
data, weights or settings. A shard's file holds ``grasps`` ``(M, 9)`` float32 and ``collision``
``(M,)`` uint8; with ``MiningConfig.housing`` (``--housing``) also ``housing`` ``(M,)`` uint8, a
point of the complete geometry in the palm housing
(:func:`~ncd_bench.gsr.housing_region`), and the housing flags of the shard's own NCD
pairs and label grasps, ``ncd_housing`` and ``label_housing``: what an NCD trained on the
``"body"`` region needs.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from ncd_bench.assets.pipeline import file_sha256
from ncd_bench.collision import PointIndex, grasp_collides, housing_collisions
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.grasp import GraspBatch
from ncd_bench.io_utils import atomic_path, atomic_write_text
from ncd_bench.models.network import InferenceConfig, NCDGraspNet, load_model
from ncd_bench.process_pool import spawn_pool
from ncd_bench.shards import load_manifest, load_shard

__all__ = ["MINED_NAME", "MiningConfig", "load_mined", "mine_candidates"]

#: The mining folder's manifest.
MINED_NAME = "mined.json"


@dataclass(frozen=True)
class MiningConfig:
    """How candidates are drawn per scene.

    Attributes:
        draws: Plans per scene, each on another random subsample of the cloud (more diverse
            seeds than the single fixed draw of inference).
        views_per_seed: Best views kept per seed (inference keeps 1).
        bins_per_view: Best (angle, depth) bins kept per view (inference keeps 4): the
            runners-up are the near-misses of the detector's own making.
        housing: Also label the palm housing (``*_housing``, module docstring) of the
            candidates and of the shard's NCD pairs and label grasps, for a ``"body"`` NCD
            (about 2.5x the mining time).
    """

    draws: int = 2
    views_per_seed: int = 2
    bins_per_view: int = 6
    housing: bool = False

    def __post_init__(self) -> None:
        for name in ("draws", "views_per_seed", "bins_per_view"):
            if getattr(self, name) < 1:
                raise NcdBenchError(f"mining.{name}: must be >= 1, got {getattr(self, name)}")


def _write_npz(path: Path, **arrays: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        np.savez_compressed(tmp, **arrays)


def mine_candidates(
    weights: str | Path,
    data: str | Path,
    out: str | Path,
    cfg: MiningConfig | None = None,
    max_scenes: int | None = None,
    workers: int = 1,
    progress: bool = True,
) -> dict[str, Any]:
    """Mine and label the candidates of ``weights`` on every shard of ``data`` into ``out``.

    Returns the ``mined.json`` manifest (with per-scene counts). Resumable: shards already in
    ``out`` are kept. ``workers`` > 1 mines shards in that many processes (one thread each).

    Raises:
        NcdBenchError: no datagen manifest in ``data`` (or one of another format version), or
            ``out`` mined from other data, weights or settings.
    """
    cfg = cfg or MiningConfig()
    weights, data, out = Path(weights), Path(data), Path(out)
    data_manifest = load_manifest(data)  # none, or one of another format version: refused
    load_model(weights)  # fails early and clearly on missing or mismatched weights
    recipe = {
        "data_fingerprint": data_manifest["fingerprint"],
        "weights_sha256": file_sha256(weights),
        "config": {
            "draws": cfg.draws,
            "views_per_seed": cfg.views_per_seed,
            "bins_per_view": cfg.bins_per_view,
            "housing": cfg.housing,
        },
    }
    out.mkdir(parents=True, exist_ok=True)
    mined_path = out / MINED_NAME
    if mined_path.is_file():
        old = json.loads(mined_path.read_text())
        differs = [k for k in recipe if old.get(k) != recipe[k]]
        if differs:
            raise NcdBenchError(
                f"{out} was mined with another {', '.join(differs)}; use a new folder"
            )
        scenes = dict(old.get("scenes", {}))
    else:
        scenes = {}
    shards = sorted(data_manifest["shards"], key=lambda s: int(s["index"]))[:max_scenes]
    todo = [
        s
        for s in shards
        if not (Path(s["file"]).stem in scenes and (out / f"{Path(s['file']).stem}.npz").is_file())
    ]
    job = functools.partial(
        _mine_shard, weights=weights, sha256=recipe["weights_sha256"], data=data, cfg=cfg
    )
    if workers > 1 and len(todo) > 1:
        pool = spawn_pool(min(workers, len(todo)), initializer=_one_thread)
        results: Iterable[tuple[str, dict[str, np.ndarray]]] = pool.map(job, todo)
    else:
        pool, results = None, map(job, todo)
    try:
        for name, arrays in tqdm(
            results, total=len(todo), desc="mining candidates", unit="scene", disable=not progress
        ):
            _write_npz(out / f"{name}.npz", **arrays)
            scenes[name] = {
                "candidates": len(arrays["grasps"]),
                "colliding": int(arrays["collision"].sum()),
            }
            if "housing" in arrays:
                scenes[name]["housing"] = int(arrays["housing"].sum())
            _write_manifest(mined_path, {**recipe, "scenes": scenes})
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    manifest = {**recipe, "scenes": scenes}
    _write_manifest(mined_path, manifest)
    return manifest


def _mine_shard(
    shard: Mapping[str, Any], weights: Path, sha256: str, data: Path, cfg: MiningConfig
) -> tuple[str, dict[str, np.ndarray]]:
    """(shard name, its arrays of the mining folder: module docstring) of one shard."""
    # the scene is rebuilt in the simulator: imported here, not with this module (training
    # reads load_mined from it without MuJoCo)
    from ncd_bench.shard_scenes import shard_collision_points

    model = _cached_model(weights, sha256)
    index = int(shard["index"])
    arrays = load_shard(data / shard["file"])
    infer = InferenceConfig(views_per_seed=cfg.views_per_seed, bins_per_view=cfg.bins_per_view)
    grasps = []
    for draw in range(cfg.draws):
        plan = model.plan(
            arrays["points"],
            arrays["normals"],
            use_ncd=False,
            cfg=infer,
            rng=np.random.default_rng([index, draw]),
        )
        grasps.append(plan.candidates.to_array())
    g = np.concatenate(grasps).astype(np.float32)
    cloud = PointIndex(shard_collision_points(data, index))

    def housing(a: np.ndarray) -> np.ndarray:
        return (housing_collisions(cloud, a.astype(np.float64)) > 0).astype(np.uint8)

    batch = GraspBatch.from_array(g.astype(np.float64))
    out = {"grasps": g, "collision": grasp_collides(cloud, batch).astype(np.uint8)}
    if cfg.housing:
        out["housing"] = housing(g)
        out["ncd_housing"] = housing(arrays["ncd_grasps"])
        out["label_housing"] = housing(arrays["label_grasps"])
    return Path(shard["file"]).stem, out


def _one_thread() -> None:
    """A worker process: one torch thread, so N workers share N cores."""
    torch.set_num_threads(1)


@functools.lru_cache(maxsize=2)
def _cached_model(weights: Path, sha256: str) -> NCDGraspNet:
    """The network of ``weights``, loaded once per process (keyed by content: a file rewritten
    in place is loaded again)."""
    return load_model(weights)[0]


def _write_manifest(path: Path, manifest: Mapping[str, Any]) -> None:
    atomic_write_text(path, json.dumps(manifest, indent=2))


def load_mined(folder: str | Path, data_fingerprint: str) -> dict[str, dict[str, np.ndarray]]:
    """Mined candidates per shard name (``scene_XXXXX``): ``cand_grasps``, ``cand_collision``,
    ``cand_housing``, and the housing flags of the shard's pairs, ``ncd_housing`` and
    ``label_housing`` (missing from folders mined before housing labels existed).

    Raises:
        NcdBenchError: no mining manifest, or one mined from data of another fingerprint.
    """
    folder = Path(folder)
    path = folder / MINED_NAME
    if not path.is_file():
        raise NcdBenchError(
            f"no mined candidates at {folder} ({MINED_NAME} missing); make them with "
            "`ncd-bench mine --data DIR --out DIR`"
        )
    manifest = json.loads(path.read_text())
    if manifest["data_fingerprint"] != data_fingerprint:
        raise NcdBenchError(
            f"{folder}: mined from data {manifest['data_fingerprint']}, but the training data "
            f"is {data_fingerprint}; mine again"
        )
    out = {}
    for name in manifest["scenes"]:
        with np.load(folder / f"{name}.npz") as z:
            out[name] = {
                "cand_grasps": z["grasps"].astype(np.float32),
                "cand_collision": z["collision"].astype(np.uint8),
            }
            for key, as_key in (
                ("housing", "cand_housing"),
                ("ncd_housing", "ncd_housing"),
                ("label_housing", "label_housing"),
            ):
                if key in z.files:
                    out[name][as_key] = z[key].astype(np.uint8)
    return out
