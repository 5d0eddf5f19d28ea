"""The training targets (models/targets.py) and the scene loss (models/losses.py)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from ncd_bench.config import ConfigError
from ncd_bench.models.losses import LossConfig, _ncd_pairs, scene_loss
from ncd_bench.models.network import ModelConfig, NCDGraspNet
from ncd_bench.models.targets import SceneTargets, label_quality

SMALL_LOSS = LossConfig(num_points=4096, num_seeds=64, ncd_pairs=512, reg_seeds=16)


# --- targets ---------------------------------------------------------------------------------


def test_label_quality_orders_good_above_bad() -> None:
    q = label_quality(
        np.array([0.2, 1.2, 0.4, 0.0]), np.array([0, 0, 1, 0]), np.array([0, 0, 0, 0])
    )
    assert q[0] == pytest.approx(1.0) and q[1] > 0 and q[2] == 0 and q[3] == 0


def test_physics_trials_replace_the_analytic_quality_where_the_arm_reached() -> None:
    from ncd_bench.models.targets import trial_corrected_quality

    analytic = label_quality(
        np.array([0.2, 0.0, 0.6, 0.4]), np.array([0, 0, 0, 0]), np.array([0, 0, 0, 0])
    )
    arrays = {
        "trial_index": np.array([0, 1, 3], np.int32),
        "trial_reachable": np.array([1, 1, 0], np.uint8),
        "trial_lifted": np.array([0, 1, 0], np.uint8),
    }
    q = trial_corrected_quality(analytic, arrays)
    # A good label that slipped scores 0, a no-force-closure grasp that lifted scores 1, an
    # unreachable trial and an untried candidate keep the analytic value.
    assert q[0] == 0 and q[1] == 1 and q[2] == analytic[2] and q[3] == analytic[3]
    with pytest.raises(ValueError, match="physics_trials"):
        trial_corrected_quality(analytic, {})


def test_seed_targets_reflect_the_labels(shard: dict[str, np.ndarray]) -> None:
    cfg = ModelConfig().detector
    tg = SceneTargets(shard, cfg)
    good = label_quality(shard["label_mu"], shard["label_collision"], shard["label_empty"]) > 0
    assert good.any()
    # a seed at the grasp point of a good label sees that label's view as a labelled view
    i = int(np.flatnonzero(good)[0])
    points = shard["label_grasp_points"][i : i + 1].astype(np.float32)
    st = tg.seeds(points, np.array([0]), np.random.default_rng(0))
    assert st.view_mask[0, tg.view[i]]
    assert st.view_target[0, tg.view[i]] >= tg.quality[i] - 1e-6
    assert st.score_mask.any()


# --- loss ------------------------------------------------------------------------------------


def test_loss_terms_are_finite_and_switchable(shard: dict[str, np.ndarray]) -> None:
    torch.manual_seed(0)
    model = NCDGraspNet()
    tg = SceneTargets(shard, model.cfg.detector)
    out = scene_loss(model, shard, tg, SMALL_LOSS, np.random.default_rng(0))
    for key in ("total", "grasp", "collision", "reg", "ffc", "sym", "sa"):
        assert torch.isfinite(out[key]), key
    assert float(out["grasp"].detach()) > 0 and float(out["collision"].detach()) > 0
    off = replace(SMALL_LOSS, use_collision=False, use_regularizers=False)
    out_off = scene_loss(model, shard, tg, off, np.random.default_rng(0))
    assert float(out_off["collision"]) == 0 and float(out_off["reg"]) == 0
    assert out_off["total"].item() == pytest.approx(out_off["grasp"].item())


def test_a_tiny_training_run_lowers_the_loss(shard: dict[str, np.ndarray]) -> None:
    torch.manual_seed(0)
    model = NCDGraspNet()
    tg = SceneTargets(shard, model.cfg.detector)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(12):
        out = scene_loss(model, shard, tg, SMALL_LOSS, np.random.default_rng(0))  # same draws
        opt.zero_grad()
        out["total"].backward()
        opt.step()
        losses.append(out["total"].item())
    assert losses[-1] < 0.8 * losses[0], losses


def test_ncd_pairs_mix_label_grasps_balanced(shard: dict[str, np.ndarray]) -> None:
    cfg = replace(SMALL_LOSS, ncd_label_fraction=0.5)
    grasps, collide = _ncd_pairs(shard, cfg, np.random.default_rng(0))
    assert grasps.shape == (cfg.ncd_pairs, 9) and collide.shape == (cfg.ncd_pairs,)
    n_label = cfg.ncd_pairs // 2
    n_free = min(int((shard["label_collision"] == 0).sum()), n_label // 2)
    labels = {tuple(g) for g in shard["label_grasps"]}
    from_labels = np.array([tuple(g) in labels for g in grasps])
    assert from_labels[:n_label].all()  # the label part comes first: free, then colliding
    assert (collide[:n_free] == 0).all() and (collide[n_free:n_label] == 1).all()
    only_ncd, _ = _ncd_pairs(shard, SMALL_LOSS, np.random.default_rng(0))
    ncd = {tuple(g) for g in shard["ncd_grasps"]}
    assert all(tuple(g) in ncd for g in only_ncd)  # fraction 0: the shard's NCD pairs only
    with pytest.raises(ConfigError, match="ncd_label_fraction"):
        LossConfig(ncd_label_fraction=1.5)


def test_loss_skips_points_without_a_normal(shard: dict[str, np.ndarray]) -> None:
    arrays = dict(shard)
    arrays["normals"] = shard["normals"].copy()
    arrays["normals"][::50] = 0.0  # degenerate normals, as a fused cloud can have
    model = NCDGraspNet()
    cfg = replace(SMALL_LOSS, num_points=len(arrays["points"]))
    out = scene_loss(
        model, arrays, SceneTargets(arrays, model.cfg.detector), cfg, np.random.default_rng(0)
    )
    assert torch.isfinite(out["total"])
