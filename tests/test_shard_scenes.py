"""Training shards' scenes rebuilt (shard_scenes): exact label geometry, noise-free views."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import light_datagen_config
from scipy.spatial import cKDTree

from ncd_bench.collision import grasp_collides
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.grasp import GraspBatch
from ncd_bench.shard_scenes import shard_collision_points, shard_reference, shard_scene

CFG = light_datagen_config()


def test_shard_scene_is_rebuilt_with_the_geometry_of_its_labels(
    dataset: Path, shard: dict[str, np.ndarray], tmp_path: Path
) -> None:
    # The rebuilt scene's complete geometry gives back the shard's exact NCD labels.
    truth = shard_collision_points(dataset, 0)
    grasps = GraspBatch.from_array(shard["ncd_grasps"])
    assert np.array_equal(grasp_collides(truth, grasps), shard["ncd_collision"] == 1)
    with pytest.raises(NcdBenchError, match="no shard 7"):
        shard_scene(dataset, 7)
    with pytest.raises(NcdBenchError, match="manifest.json"):
        shard_scene(tmp_path, 0)


def test_shard_reference_recaptures_the_views_without_noise(
    dataset: Path, shard: dict[str, np.ndarray]
) -> None:
    ref = shard_reference(dataset, 0)
    assert np.array_equal(ref.collision_points, shard_collision_points(dataset, 0))
    again = shard_reference(dataset, 0)
    assert np.array_equal(ref.noise_free_cloud, again.noise_free_cloud)  # deterministic
    noisy, clean = shard["points"].astype(np.float64), ref.noise_free_cloud
    assert 0.5 * len(noisy) < len(clean) <= CFG.max_points
    # Without noise the fused points sit on the scene's surfaces (within the 3 mm voxels),
    # and closer to them than the noisy cloud of the same views does.
    tree = cKDTree(ref.collision_points)
    d_clean, d_noisy = tree.query(clean)[0], tree.query(noisy)[0]
    assert np.quantile(d_clean, 0.95) < 0.004
    assert np.mean(d_clean) < np.mean(d_noisy)
