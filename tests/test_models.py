"""Tests for ncd_bench.models: backbone, heads, NCD, loss, training, weights, learned policies."""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from conftest import light_datagen_config
from scipy.spatial import cKDTree

from ncd_bench.collision import grasp_collides
from ncd_bench.config import ConfigError, load_task
from ncd_bench.datagen import (
    DatagenConfig,
    generate_dataset,
    load_shard,
    shard_collision_points,
    shard_reference,
    shard_scene,
)
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.grasp import GraspBatch, rotations_torch
from ncd_bench.gripper import FINGER_LENGTH, FINGER_WIDTH, MAX_WIDTH
from ncd_bench.models.backbone import Conv3d, GridSpec, VoxelUNet, sample_field, voxelize
from ncd_bench.models.detector import DetectorConfig, GraspHeads, farthest_point_sampling
from ncd_bench.models.evaluate import evaluate_ncd, ncd_eval_markdown
from ncd_bench.models.losses import LossConfig, _ncd_pairs, scene_loss
from ncd_bench.models.ncd import gsr_keypoints, positional_encoding
from ncd_bench.models.network import (
    WEIGHTS_FORMAT,
    ModelConfig,
    NCDGraspNet,
    _dict_hash,
    config_hash,
    load_model,
    save_model,
)
from ncd_bench.models.policy import SHIPPED_WEIGHTS
from ncd_bench.models.targets import SceneTargets, label_quality
from ncd_bench.models.train import load_train_config, train

NAMES = ("box_gelatin", "box_small", "can_tuna", "foam_brick", "marker")
CFG = light_datagen_config()
SMALL_LOSS = LossConfig(num_points=4096, num_seeds=64, ncd_pairs=512, reg_seeds=16)

needs_weights = pytest.mark.skipif(
    not SHIPPED_WEIGHTS.is_file(), reason=f"no shipped weights at {SHIPPED_WEIGHTS} (make train)"
)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = load_task("smoke")
    task = base.replace(objects=replace(base.objects, names=NAMES, count=3))
    out = tmp_path_factory.mktemp("models-data")
    generate_dataset(task, 2, out, progress=False, cfg=CFG)
    return out


@pytest.fixture(scope="module")
def shard(dataset: Path) -> dict[str, np.ndarray]:
    return load_shard(dataset / "scene_00000.npz")


# --- building blocks -------------------------------------------------------------------------


def test_positional_encoding_has_the_nerf_layout() -> None:
    x = torch.tensor([[0.25, -0.5]])
    enc = positional_encoding(x, 8)
    assert enc.shape == (1, 2 * 17)
    assert torch.allclose(enc[0, :2], x[0])
    # channel 0, frequency 0: sin(pi x)
    assert math.isclose(float(enc[0, 2]), math.sin(math.pi * 0.25), abs_tol=1e-6)


def test_keypoints_lie_on_the_gripper() -> None:
    # approach straight down at the origin, closing axis along world y (phi = 0 for v = -z)
    g = torch.tensor([[0.0, 0.0, 0.1, 0.0, 0.0, -1.0, 0.0, 0.06, 0.02]])
    k = gsr_keypoints(g)[0]
    assert torch.allclose(k[0], g[0, :3])  # the centre
    # fingertips: d = 0.02 below the centre along the approach, w/2 + w_f/2 to each side
    tips = k[1:3]
    assert torch.allclose(tips[:, 2], torch.full((2,), 0.08))
    assert torch.allclose(tips[:, 1].abs(), torch.full((2,), 0.03 + FINGER_WIDTH / 2))
    assert float(tips[0, 1]) * float(tips[1, 1]) < 0
    assert bool((k[7:, 2] > 0.1).all())  # palm and approach path behind the centre


def test_fast_conv3d_matches_the_reference() -> None:
    torch.manual_seed(0)
    fast = Conv3d(8, 8, 3, padding=1)
    ref = torch.nn.Conv3d(8, 8, 3, padding=1)
    ref.load_state_dict(fast.state_dict())
    x = torch.randn(1, 8, 8, 8, 8)
    assert torch.allclose(fast(x), ref(x), atol=1e-4)


def test_voxelize_and_sample_a_field() -> None:
    grid = GridSpec()
    pts = torch.tensor([[0.0, 0.0, 0.05], [0.1, -0.1, 0.02], [5.0, 0.0, 0.0]])  # last: outside
    nrm = torch.tensor([[0.0, 0.0, 1.0]] * 3)
    vox = voxelize(pts, nrm, grid)
    assert vox.shape == (1, 8, *grid.shape)
    assert int(vox[0, 0].sum()) == 2  # two occupied voxels; the outside point is dropped
    fine, coarse = VoxelUNet()(vox)
    feats = sample_field(coarse, pts, grid)
    assert feats.shape == (3, coarse.shape[1])
    assert torch.equal(feats[2], torch.zeros_like(feats[2]))  # outside the grid reads zero


def test_farthest_point_sampling_spreads_out() -> None:
    pts = torch.tensor([[0.0, 0, 0], [0.01, 0, 0], [1.0, 0, 0], [0.5, 0, 0]])
    idx = farthest_point_sampling(pts, 2, start=0)
    assert idx.tolist() == [0, 2]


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


# --- loss, training, weights -----------------------------------------------------------------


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


def test_train_writes_curves_checkpoints_and_resumes(dataset: Path, tmp_path: Path) -> None:
    cfg_path = tmp_path / "train.yaml"
    cfg_path.write_text(
        yaml.safe_dump(
            {
                "data": str(dataset),
                "out": "run",
                "epochs": 1,
                "val_scenes": 1,
                "loss": {"num_points": 4096, "num_seeds": 64, "ncd_pairs": 512, "reg_seeds": 16},
            }
        )
    )
    cfg, base = load_train_config(cfg_path)
    final = train(cfg, base, progress=False)
    run = tmp_path / "run"
    for name in ("metrics.csv", "curves.png", "last.pt", "model.pt", "config.json"):
        assert (run / name).is_file(), name
    cfg2, _ = load_train_config(cfg_path, epochs=2)
    train(cfg2, base, resume=True, progress=False)
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    assert [int(r["epoch"]) for r in rows] == [1, 2]  # resumed at epoch 2, epoch 1 kept
    model, meta = load_model(final)
    assert meta["trained_epochs"] == 2 and meta["train_scenes"] == 1
    # A finished run, resumed again: nothing trains and model.pt keeps its bytes (mining and
    # benchmark folders key on its hash, so `make train` can be rerun).
    digest = hashlib.sha256(final.read_bytes()).hexdigest()
    train(cfg2, base, resume=True, progress=False)
    assert hashlib.sha256(final.read_bytes()).hexdigest() == digest
    # A crash after the metrics row but before the checkpoint: the resumed run has one row
    # per epoch.
    with (run / "metrics.csv").open("a") as fh:
        fh.write(",".join(["3"] + [""] * (len(rows[0]) - 1)) + "\n")
    cfg3, _ = load_train_config(cfg_path, epochs=3)
    train(cfg3, base, resume=True, progress=False)
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]
    # Another training config is refused, naming what differs; epochs may change.
    other, _ = load_train_config(cfg_path, epochs=4, lr=0.01)
    with pytest.raises(NcdBenchError, match="lr"):
        train(other, base, resume=True, progress=False)
    # Checkpoints and model.pt are of the weight format, with the complete model config.
    ckpt = torch.load(run / "last.pt", weights_only=False)
    assert ckpt["format"] == WEIGHTS_FORMAT and ckpt["config"] == cfg.model.to_dict()
    blob = torch.load(final, weights_only=True)
    assert blob["format"] == WEIGHTS_FORMAT and blob["config"] == cfg.model.to_dict()
    assert set(blob["config"]) == {f.name for f in dataclasses.fields(ModelConfig)}
    # A checkpoint of another format (0.1.0's had none) is refused, saying what to do.
    del ckpt["format"]
    torch.save(ckpt, run / "last.pt")
    with pytest.raises(NcdBenchError, match=r"last\.pt: checkpoint format None.*without --resume"):
        train(cfg3, base, resume=True, progress=False)
    # A fresh run in the folder starts clean: a later resume cannot pick up the old checkpoint.
    train(cfg, base, progress=False)
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    assert [int(r["epoch"]) for r in rows] == [1]


def test_train_on_several_data_folders_validates_on_each(dataset: Path, tmp_path: Path) -> None:
    import json
    import shutil

    second = tmp_path / "second-corpus"
    shutil.copytree(dataset, second)
    raw = {
        "data": [str(dataset), str(second)],
        "out": "run",
        "epochs": 1,
        "val_scenes": 1,
        "loss": {"num_points": 4096, "num_seeds": 64, "ncd_pairs": 512, "reg_seeds": 16},
    }
    cfg_path = tmp_path / "train.yaml"
    cfg_path.write_text(yaml.safe_dump(raw))
    cfg, base = load_train_config(cfg_path)
    assert cfg.data_folders == (str(dataset), str(second))
    _, meta = load_model(train(cfg, base, progress=False))
    # Each folder gives its last shard to validation and its first to training.
    assert meta["train_scenes"] == 2 and meta["val_scenes"] == 2
    fingerprint = json.loads((dataset / "manifest.json").read_text())["fingerprint"]
    assert meta["data"]["fingerprint"] == [fingerprint, fingerprint]
    cfg_path.write_text(yaml.safe_dump({**raw, "candidates": "mined"}))
    with pytest.raises(ConfigError, match="1 folders for 2 data folders"):
        load_train_config(cfg_path)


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


def test_a_second_stage_starts_from_its_init_weights(dataset: Path, tmp_path: Path) -> None:
    torch.manual_seed(3)
    first = NCDGraspNet()
    save_model(tmp_path / "stage1.pt", first, {"trained_epochs": 5})
    cfg_path = tmp_path / "stage2.yaml"
    cfg_path.write_text(
        yaml.safe_dump(
            {
                "data": str(dataset),
                "out": "run2",
                "init": "stage1.pt",
                "epochs": 1,
                "lr": 1e-9,  # so the weights barely move: they must start at stage 1's
                "val_scenes": 1,
                "loss": {
                    "num_points": 4096,
                    "num_seeds": 64,
                    "ncd_pairs": 512,
                    "reg_seeds": 16,
                    "ncd_label_fraction": 0.5,
                },
            }
        )
    )
    cfg, base = load_train_config(cfg_path)
    model, meta = load_model(train(cfg, base, progress=False))
    assert meta["init"]["path"] == "stage1.pt" and meta["init"]["trained_epochs"] == 5
    a = first.state_dict()
    for k, v in model.state_dict().items():
        if v.dtype.is_floating_point:
            assert torch.allclose(v, a[k], atol=1e-5), k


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


def test_evaluate_ncd_reports_every_kind_of_grasp(dataset: Path) -> None:
    torch.manual_seed(0)
    results = evaluate_ncd(NCDGraspNet().eval(), {"seen": dataset}, max_scenes=1, progress=False)
    entry = results["seen"]
    assert entry["scenes"] == 1
    for det in ("ncd", "exact_on_observed_cloud"):
        assert entry["candidates"][det]["n"] > 0
        # "all" is the surface pairs and the near misses together
        kinds = [entry[k][det] for k in ("all", "surface", "near_miss")]
        everything, surface, near = kinds
        assert all(m["n"] > 0 for m in kinds), det
        assert everything["n"] == surface["n"] + near["n"]
        assert everything["positives"] == surface["positives"] + near["positives"]
        weighted = surface["accuracy"] * surface["n"] + near["accuracy"] * near["n"]
        assert everything["accuracy"] == pytest.approx(weighted / everything["n"])
    # The exact check on the observed cloud tells the surface pairs apart (0.97 measured) but
    # not the near misses, which differ below the cloud's resolution (0.54 measured).
    exact = {
        k: entry[k]["exact_on_observed_cloud"]["balanced_accuracy"]
        for k in ("surface", "near_miss")
    }
    assert exact["surface"] > 0.9 and exact["near_miss"] < 0.7, exact
    assert entry["candidates"]["exact_on_noise_free_cloud"]["n"] == entry["candidates"]["ncd"]["n"]
    assert "exact_on_noise_free_cloud" not in entry["surface"]
    md = ncd_eval_markdown(results)
    assert "candidates" in md and "without noise" in md


TRAIN_CONFIGS = Path(__file__).parent.parent / "tasks" / "train"


@pytest.mark.parametrize(
    "path", sorted(TRAIN_CONFIGS.glob("**/*.yaml")), ids=lambda p: str(p.relative_to(TRAIN_CONFIGS))
)
def test_shipped_training_configs_load(path: Path) -> None:
    cfg, base = load_train_config(path)
    # Each later stage starts from the one before it (a run's model.pt) or from shipped weights
    # (the pilots), and a candidate share has its folder.
    assert cfg.init is None or cfg.init.endswith("model.pt") or (base / cfg.init).is_file()
    assert (cfg.loss.ncd_candidate_fraction > 0) == (cfg.candidates is not None)


def test_train_config_rejects_unknown_keys(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("data: x\nout: y\nepochs: 2\nlearning_rate: 0.1\n")
    with pytest.raises(ConfigError, match="learning_rate"):
        load_train_config(p)


def test_weights_round_trip_and_hash_checks(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = NCDGraspNet()
    path = tmp_path / "m.pt"
    save_model(path, model, {"note": "test"})
    loaded, meta = load_model(path, expected=ModelConfig())
    assert meta == {"note": "test"}
    for (k, a), (_, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert torch.equal(a, b), k
    other = replace(ModelConfig(), coarse_channels=16)
    assert config_hash(other) != config_hash(ModelConfig())
    with pytest.raises(NcdBenchError, match="model config"):
        load_model(path, expected=other)
    blob = torch.load(path, weights_only=True)
    blob["config_hash"] = "0" * 16
    torch.save(blob, path)
    with pytest.raises(NcdBenchError, match="does not match"):
        load_model(path)
    with pytest.raises(NcdBenchError, match="not found"):
        load_model(tmp_path / "missing.pt")


def test_smaller_heads_round_trip_and_the_shipped_files_store_every_key(tmp_path: Path) -> None:
    """The later size options: a smaller head saves and loads with its own hash; the shipped
    files are of the current format, with every key of their config stored."""
    small = replace(ModelConfig(), detector=DetectorConfig(local_hidden=16, op_hidden=96))
    assert config_hash(small) != config_hash(ModelConfig())
    model = NCDGraspNet(small)
    assert model.heads.local_mlp[0].out_features == 16
    assert model.heads.op_head[0].out_features == 96
    save_model(tmp_path / "small.pt", model)
    loaded, _ = load_model(tmp_path / "small.pt", expected=small)
    assert loaded.cfg == small
    light = replace(small, light_decoder=not small.light_decoder)
    assert config_hash(light) != config_hash(small)
    voxels = torch.rand(1, 8, *GridSpec().shape)
    shapes = [f.shape for f in NCDGraspNet(small).backbone(voxels)]
    assert [f.shape for f in NCDGraspNet(light).backbone(voxels)] == shapes
    for path in sorted(SHIPPED_WEIGHTS.parent.glob("*.pt")):
        blob = torch.load(path, weights_only=True)
        cfg = load_model(path)[0].cfg
        assert blob["format"] == WEIGHTS_FORMAT and blob["config"] == cfg.to_dict(), path
        assert set(blob["config"]) == {f.name for f in dataclasses.fields(ModelConfig)}
        assert set(blob["config"]["detector"]) == {f.name for f in dataclasses.fields(cfg.detector)}
        assert config_hash(cfg) == blob["config_hash"]


def _grouped_points(sampling: str) -> torch.Tensor:
    """Grasp-frame points a cylinder at the centre of a dense 20 x 20 cm plate groups."""
    xs = torch.linspace(-0.1, 0.1, 101)
    plate = torch.stack(torch.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2)
    points = torch.cat([plate, torch.zeros(len(plate), 1)], 1)
    normals = torch.tensor([[0.0, 0.0, 1.0]]).expand_as(points).contiguous()
    heads = GraspHeads(DetectorConfig(cylinder_sampling=sampling), GridSpec(), 8)
    rot = rotations_torch(torch.tensor([[0.0, 0.0, -1.0]]), torch.zeros(1))
    local, _, inside = heads._cylinder(points, normals, torch.zeros(1, 3), rot)
    assert bool(inside.all())
    return local[0] * heads.cfg.cylinder_radius


def test_cylinder_grouping_spans_the_stroke() -> None:
    r = DetectorConfig().cylinder_radius
    uniform = _grouped_points("uniform")
    radial = uniform[:, 1:].norm(dim=1)
    assert bool((radial <= r + 1e-6).all())  # every pick inside the cylinder
    # a uniform subset reaches the rim (the gripper's half-stroke is 4.25 cm) ...
    assert float(radial.max()) > 0.8 * r
    assert torch.equal(uniform, _grouped_points("uniform"))  # the same on every call
    # ... the nearest neighbours only the seed's surroundings
    nearest = _grouped_points("nearest")[:, 1:].norm(dim=1)
    assert float(nearest.max()) < 0.5 * r


@pytest.mark.parametrize("n_points", [6000, 150])
def test_cylinder_picks_match_a_test_of_every_point(n_points: int) -> None:
    # The grouped query tests each seed group's nearby points only; the reference tests every
    # point of the cloud in the seed's frame and keeps the k inside ones of smallest key. 150
    # points: too few near a group, the query falls back to every point.
    torch.manual_seed(3)
    heads = GraspHeads(DetectorConfig(), GridSpec(), 8)
    cfg = heads.cfg
    points = torch.rand(n_points, 3) * torch.tensor([0.4, 0.4, 0.1]) - torch.tensor([0.2, 0.2, 0])
    seeds = points[torch.randperm(n_points)[:100]]
    approach = torch.nn.functional.normalize(torch.randn(100, 3) - torch.tensor([0, 0, 2.0]), dim=1)
    rot = rotations_torch(approach, torch.zeros(100))
    k = min(cfg.cylinder_samples, n_points)
    got = heads._uniform_picks(points, seeds, rot[:, :, 0], k)
    keys = torch.rand(n_points, generator=torch.Generator().manual_seed(0))
    above, below = cfg.cylinder_height
    checked = 0
    for i in range(len(seeds)):
        local = (points - seeds[i]) @ rot[i]  # x along the approach
        inside = (
            (local[:, 0] >= -above)
            & (local[:, 0] <= below)
            & (local[:, 1:].norm(dim=1) <= cfg.cylinder_radius)
        )
        # away from the boundary by round-off only: the two tests may split a point on it
        idx = torch.nonzero(inside).squeeze(1)
        want = idx[torch.argsort(keys[idx])][:k]
        assert torch.equal(got[i, : len(want)], want)
        checked += len(want)
    assert checked > 0


def test_angle_frames_turn_the_scores_with_the_object() -> None:
    # A bar along world x, seen from straight above: turning the bar by one angle step about
    # the approach shifts the per-angle outputs by one angle (weights shared across angles).
    torch.manual_seed(0)
    cfg = DetectorConfig()
    heads = GraspHeads(cfg, GridSpec(), 8)
    step = math.pi / cfg.num_angles
    t = torch.linspace(-0.04, 0.04, 41)

    def scores(yaw: float) -> torch.Tensor:
        bar = torch.stack([t * math.cos(yaw), t * math.sin(yaw), torch.zeros_like(t)], 1)
        normals = torch.tensor([[0.0, 0.0, 1.0]]).expand_as(bar).contiguous()
        s, _, _ = heads.operate(
            bar, normals, torch.zeros(1, 3), torch.tensor([[0.0, 0.0, -1.0]]), torch.zeros(1, 64)
        )
        return s[0]

    with torch.no_grad():
        base, turned = scores(0.3), scores(0.3 + step)
    # Seen along the approach (-z) the bar turned by +step about world z looks turned by
    # -step: the frame of angle a sees it as the frame of angle a + 1 saw the original.
    assert torch.allclose(turned[:-1], base[1:], atol=1e-5)
    assert not torch.allclose(base[0], base[3], atol=1e-3)  # angles are told apart


def test_folded_angle_frames_match_explicitly_turned_points() -> None:
    torch.manual_seed(1)
    cfg = DetectorConfig()
    heads = GraspHeads(cfg, GridSpec(), 8)
    points = torch.rand(600, 3) * 0.1 - 0.05
    normals = torch.nn.functional.normalize(torch.randn(600, 3), dim=1)
    seeds = points[:5]
    approach = torch.nn.functional.normalize(torch.randn(5, 3) - torch.tensor([0, 0, 2.0]), dim=1)
    feats = torch.randn(5, cfg.point_channels)
    with torch.no_grad():
        s, w, t = heads.operate(points, normals, seeds, approach, feats)
        # the reference: every angle's frame built explicitly, the cylinder grouped in it
        for a, phi in enumerate(heads.angles):
            rot = rotations_torch(approach, phi.expand(5))
            local, n_local, inside = heads._cylinder(points, normals, seeds, rot)
            f = heads.local_mlp(torch.cat([local, n_local], dim=-1))
            f = (f * inside[..., None]).max(dim=1).values
            up = rot[:, 2, :]
            out = heads.op_head(torch.cat([f, feats, up], dim=-1)).view(5, 3, -1)
            assert torch.allclose(s[:, a], out[:, 0], atol=1e-4)
            assert torch.allclose(w[:, a], out[:, 1] * MAX_WIDTH, atol=1e-4)


def test_unknown_cylinder_sampling_is_rejected() -> None:
    with pytest.raises(ConfigError, match="cylinder_sampling"):
        DetectorConfig(cylinder_sampling="random")


def _upgrade_script():
    import importlib.util

    path = Path(__file__).parents[1] / "bench" / "upgrade_weights.py"
    spec = importlib.util.spec_from_file_location("upgrade_weights", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _old_layout(blob: dict, fmt: int, drop: dict) -> dict:
    """``blob`` (a saved file) as format ``fmt`` wrote it: the keys of ``drop`` (model keys;
    ``"detector"``: a list of detector keys) left out of the config, the hash of what is left."""
    config = json.loads(json.dumps(blob["config"]))
    for key in drop.get("detector", ()):
        del config["detector"][key]
    for key in (k for k in drop if k != "detector"):
        del config[key]
    return {**blob, "format": fmt, "config": config, "config_hash": _dict_hash(config)}


def test_weights_of_an_older_format_are_refused_naming_the_upgrade(tmp_path: Path) -> None:
    path = tmp_path / "v2.pt"
    save_model(path, NCDGraspNet())
    blob = torch.load(path, weights_only=True)
    torch.save(_old_layout(blob, 2, {"ncd_region": 1, "detector": ["op_hidden"]}), path)
    with pytest.raises(NcdBenchError) as err:
        load_model(path)
    message = str(err.value)
    assert f"{path}: weight file format 2" in message and f"format {WEIGHTS_FORMAT} only" in message
    assert f"bench/upgrade_weights.py {path}" in message
    torch.save({**blob, "format": 99}, path)
    with pytest.raises(NcdBenchError, match="weight file format 99.*newer ncd-bench"):
        load_model(path)
    # a file of this format whose config lacks a key would take today's default: refused
    torch.save({**_old_layout(blob, 2, {"ncd_region": 1}), "format": WEIGHTS_FORMAT}, path)
    with pytest.raises(NcdBenchError, match="config is not complete.*ncd_region"):
        load_model(path)


def test_the_upgrade_script_turns_old_files_into_ones_that_plan_the_same(tmp_path: Path) -> None:
    """A format-1 file (nearest-point grouping, one operation-head pass, no later keys) and a
    format-2 one (the later keys left out at their defaults): upgraded, they load with the
    values they were trained with and plan bit for bit as the model that wrote them."""
    script = _upgrade_script()
    rng = np.random.default_rng(0)
    cloud = np.concatenate([rng.uniform(-0.1, 0.1, (1500, 3)) * [1, 1, 0.3] + [0, 0, 0.03]])
    normals = rng.normal(size=cloud.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    first = ModelConfig(detector=DetectorConfig(cylinder_sampling="nearest", angle_frames=False))
    cases = {
        1: (
            first,
            {
                "ncd_region": 1,
                "light_decoder": 1,
                "ncd_evidence": 1,
                "ncd_evidence_points": 1,
                "detector": ["cylinder_sampling", "angle_frames", "local_hidden", "op_hidden"],
            },
        ),
        2: (
            ModelConfig(),
            {
                "ncd_region": 1,
                "light_decoder": 1,
                "ncd_evidence": 1,
                "ncd_evidence_points": 1,
                "detector": ["local_hidden", "op_hidden"],
            },
        ),
    }
    for fmt, (cfg, drop) in cases.items():
        torch.manual_seed(fmt)
        model = NCDGraspNet(cfg).eval()
        current = tmp_path / f"current{fmt}.pt"
        save_model(current, model, {"note": fmt})
        old, new = tmp_path / f"v{fmt}.pt", tmp_path / f"v{fmt}_upgraded.pt"
        torch.save(_old_layout(torch.load(current, weights_only=True), fmt, drop), old)
        assert script.main([str(old), str(new)]) == 0
        loaded, meta = load_model(new, expected=cfg)
        assert loaded.cfg == cfg
        old_hash = torch.load(old, weights_only=True)["config_hash"]
        assert meta == {"note": fmt, "upgraded_from": {"format": fmt, "config_hash": old_hash}}
        assert torch.load(new, weights_only=True)["config_hash"] == config_hash(cfg)
        a = model.plan(cloud, normals, rng=np.random.default_rng(1))
        b = loaded.plan(cloud, normals, rng=np.random.default_rng(1))
        for key in ("s_grasp", "f", "objectness", "graspness"):
            assert np.array_equal(getattr(a, key), getattr(b, key), equal_nan=True), key
        assert np.array_equal(a.candidates.to_array(), b.candidates.to_array())
        assert np.array_equal(a.grasps.to_array(), b.grasps.to_array())
        assert script.main([str(new)]) == 0  # already upgraded: nothing to do
    # in place; a file whose hash does not match its config is not upgraded
    assert script.main([str(old)]) == 0 and load_model(old)[0].cfg == ModelConfig()
    bad = _old_layout(torch.load(current, weights_only=True), 2, {"ncd_region": 1})
    torch.save({**bad, "config_hash": "0" * 16}, old)
    assert script.main([str(old), str(new)]) == 1


@needs_weights
def test_the_shipped_weights_are_what_the_upgrade_makes_of_their_format_2_files(
    tmp_path: Path,
) -> None:
    """The shipped files were converted once (format 2 -> 3): in their format-2 layout (the
    later keys left out at the values of before them, as 0.1.0 saved them), the upgrade gives
    back their config, hash and tensors."""
    script = _upgrade_script()
    # what 0.1.0's ModelConfig.to_dict left out, at these values
    left_out = {"ncd_region": "gsr", "light_decoder": False, "ncd_evidence": []}
    left_out.update(ncd_evidence_points=20_000)
    detector_left_out = {"local_hidden": 64, "op_hidden": 256}
    for path in sorted(SHIPPED_WEIGHTS.parent.glob("*.pt")):
        blob = torch.load(path, weights_only=True)
        cfg = blob["config"]
        drop = {k: 1 for k, v in left_out.items() if cfg[k] == v}
        drop["detector"] = [k for k, v in detector_left_out.items() if cfg["detector"][k] == v]
        meta = {k: v for k, v in blob["meta"].items() if k != "upgraded_from"}
        old = _old_layout({**blob, "meta": meta}, 2, drop)
        # the format-2 file's own hash, as the conversion recorded it
        assert blob["meta"]["upgraded_from"] == {"format": 2, "config_hash": old["config_hash"]}
        upgraded = script.upgraded_blob(old, path.name)
        assert upgraded["config"] == cfg and upgraded["config_hash"] == blob["config_hash"]
        assert upgraded["meta"] == blob["meta"]
        assert upgraded["state_dict"].keys() == blob["state_dict"].keys()
        assert all(torch.equal(v, blob["state_dict"][k]) for k, v in upgraded["state_dict"].items())


# --- shipped weights -------------------------------------------------------------------------


@needs_weights
def test_shipped_weights_plan_deterministically(shard: dict[str, np.ndarray]) -> None:
    model, meta = load_model(SHIPPED_WEIGHTS)
    assert SHIPPED_WEIGHTS.stat().st_size <= 20 * 2**20
    a = model.plan(shard["points"], shard["normals"], rng=np.random.default_rng(3))
    b = model.plan(shard["points"], shard["normals"], rng=np.random.default_rng(3))
    assert len(a.grasps) > 0
    assert np.array_equal(a.grasps.to_array(), b.grasps.to_array())
    assert np.all(np.diff(a.grasps.scores) <= 1e-12)  # ranked best first
    assert np.all((a.f >= 0) & (a.f <= 1))


@needs_weights
@pytest.mark.parametrize("which", ["ncd", "ncd-evidence"])
def test_ncd_separates_grasps_through_and_around_an_isolated_box(which: str) -> None:
    """A 6 cm box on the table: grasps whose fingers pass through it collide, grasps that
    straddle it from above (opening 8 cm) are free; NCD must agree with the exact check."""
    import trimesh

    from ncd_bench.collision import PointIndex, grasp_collides
    from ncd_bench.models.policy import SHIPPED_EVIDENCE_WEIGHTS

    model, _ = load_model(SHIPPED_WEIGHTS if which == "ncd" else SHIPPED_EVIDENCE_WEIGHTS)
    box = trimesh.creation.box((0.06, 0.06, 0.06))
    box.apply_translation((0.0, 0.0, 0.03))
    pts, idx = trimesh.sample.sample_surface_even(box, 6000, seed=0)
    nrm = box.face_normals[idx]
    keep = pts[:, 2] > 1e-4  # the camera does not see the bottom face
    table = np.stack(np.meshgrid(np.linspace(-0.2, 0.2, 60), np.linspace(-0.2, 0.2, 60)), -1)
    table = np.column_stack([table.reshape(-1, 2), np.zeros(3600)])
    table = table[(np.abs(table[:, 0]) > 0.035) | (np.abs(table[:, 1]) > 0.035)]
    cloud = np.concatenate([pts[keep], table]).astype(np.float32)
    normals = np.concatenate([nrm[keep], np.tile([0.0, 0.0, 1.0], (len(table), 1))])
    # closing axis along a face normal (phi = 0 or pi/2), fingers 1-2 cm outside the faces
    free = GraspBatch.from_array(
        [
            [0.0, 0.0, 0.045, 0.0, 0.0, -1.0, a, w, 0.02]
            for a in (0.0, 1.5708)
            for w in (0.08, 0.075)
        ]
    )
    # same approach, fingers 1-1.5 cm inside the box (width 3-4 cm < 6 cm): through it
    through = GraspBatch.from_array(
        [[0.0, 0.0, 0.045, 0.0, 0.0, -1.0, a, w, 0.02] for a in (0.0, 1.5708) for w in (0.03, 0.04)]
    )
    grasps = GraspBatch.concatenate([free, through])
    exact = grasp_collides(cloud, grasps)
    assert not exact[:4].any() and exact[4:].all()
    with torch.no_grad():
        p, n = torch.from_numpy(cloud), torch.from_numpy(normals.astype(np.float32))
        index = PointIndex(cloud.astype(np.float64)) if model.cfg.ncd_evidence else None
        f = torch.sigmoid(
            model.ncd(model.fields(p, n), torch.from_numpy(grasps.to_array()).float(), index)
        )
    assert bool((f[:4] > 0.5).all()) and bool((f[4:] < 0.5).all()), f


@needs_weights
def test_shipped_evidence_weights_keep_the_ncd_detector(shard: dict[str, np.ndarray]) -> None:
    # ncd-evidence retrained only the NCD decoder of the shipped ncd weights: the same
    # candidates and s_grasp, another f; all shipped weights together stay within 20 MiB.
    from ncd_bench.models.policy import SHIPPED_EVIDENCE_WEIGHTS

    base, _ = load_model(SHIPPED_WEIGHTS)
    model, meta = load_model(SHIPPED_EVIDENCE_WEIGHTS)
    assert model.cfg.ncd_evidence and meta["train_config"]["train_only_ncd"]
    a, b = base.state_dict(), model.state_dict()
    assert all(torch.equal(v, a[k]) for k, v in b.items() if not k.startswith("ncd."))
    pa = base.plan(shard["points"], shard["normals"])
    pb = model.plan(shard["points"], shard["normals"])
    assert np.array_equal(pa.candidates.to_array(), pb.candidates.to_array())
    assert np.array_equal(pa.s_grasp, pb.s_grasp) and not np.array_equal(pa.f, pb.f)
    assert sum(w.stat().st_size for w in SHIPPED_WEIGHTS.parent.glob("*.pt")) <= 20 * 2**20


@needs_weights
@pytest.mark.slow
def test_learned_policies_run_through_the_runner_and_the_env(tmp_path: Path) -> None:
    import gymnasium as gym

    from ncd_bench.runner import run_benchmark

    out = tmp_path / "bench"
    run_benchmark("smoke", ["ncd", "grasp-only"], out, progress=False, scenes=1)
    report = (out / "report.md").read_text()
    assert "| ncd |" in report and "| grasp-only |" in report

    import ncd_bench.envs  # noqa: F401  (registers NCDGrasp-v0)
    from ncd_bench.fusion import PointCloud
    from ncd_bench.observation import Observation
    from ncd_bench.policies import PlanContext, make_policy

    env = gym.make("NCDGrasp-v0", task="smoke")
    obs, _ = env.reset(seed=0)
    mask = obs["mask"] == 1
    cloud = PointCloud(points=obs["points"][mask], normals=obs["normals"][mask])
    grasps = make_policy("ncd").plan(
        Observation(views=(), intrinsics=None, cloud=cloud),
        PlanContext(rng=np.random.default_rng(0)),
    )
    assert len(grasps) > 0
    obs, reward, terminated, truncated, info = env.step(grasps.to_array()[0].astype(np.float32))
    assert "outcome" in info
    env.close()


@needs_weights
def test_the_plan_is_the_same_whatever_torchs_thread_count() -> None:
    """torch splits its sums by thread, so the same observation planned on 1 and on 2 threads
    used to differ in the last bits; the learned policy plans on PLAN_THREADS whatever its
    caller set, and gives the caller's count back."""
    from ncd_bench.models.policy import LearnedPolicy
    from ncd_bench.policies import PlanContext
    from ncd_bench.scene import generate_scene
    from ncd_bench.wrist_camera import WristCamera

    task = load_task("smoke")
    scene = generate_scene(task, task.protocol.scene_seed(0))
    with WristCamera(scene, rgb=False) as camera:
        obs = camera.capture(np.random.default_rng(0))
    policy = LearnedPolicy(name="ncd")
    previous = torch.get_num_threads()
    # and it draws nothing from the global generators, which no runner seeds (loading the
    # weights does: the network's initialisation, which the weights then overwrite)
    assert policy.model is not None
    torch_rng, numpy_rng = torch.random.get_rng_state(), np.random.get_state()
    plans = {}
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            plans[threads] = policy.plan(obs, PlanContext(rng=np.random.default_rng(1)))
            assert torch.get_num_threads() == threads
    finally:
        torch.set_num_threads(previous)
    assert len(plans[1]) > 0
    np.testing.assert_array_equal(plans[1].to_array(), plans[2].to_array())
    np.testing.assert_array_equal(plans[1].scores, plans[2].scores)
    assert torch.equal(torch.random.get_rng_state(), torch_rng)
    assert repr(np.random.get_state()) == repr(numpy_rng)


@needs_weights
def test_learned_policy_does_not_repeat_a_failed_grasp(shard: dict[str, np.ndarray]) -> None:
    from types import SimpleNamespace

    from ncd_bench.fusion import PointCloud
    from ncd_bench.models.policy import LearnedPolicy
    from ncd_bench.policies import PlanContext

    # the policy reads only the observation's fused cloud
    obs = SimpleNamespace(cloud=PointCloud(shard["points"], shard["normals"]))
    policy = LearnedPolicy(name="ncd")
    first = policy.plan(obs, PlanContext(rng=np.random.default_rng(0)))
    again = policy.plan(obs, PlanContext(rng=np.random.default_rng(0), failed=first[:1]))
    assert len(again) < len(first)
    assert not again.near(first[:1]).any()  # the failed grasp and its neighbours are gone
    # nothing else left: the full ranking rather than no grasp
    blocked = policy.plan(obs, PlanContext(rng=np.random.default_rng(0), failed=first))
    assert len(blocked) == len(first)


@needs_weights
def test_housing_check_drops_grasps_with_points_in_the_palm_housing(
    shard: dict[str, np.ndarray],
) -> None:
    from types import SimpleNamespace

    from ncd_bench.collision import housing_collisions
    from ncd_bench.fusion import PointCloud
    from ncd_bench.models.policy import LearnedPolicy
    from ncd_bench.policies import PlanContext

    def plan(policy: LearnedPolicy, points: np.ndarray, normals: np.ndarray) -> GraspBatch:
        obs = SimpleNamespace(cloud=PointCloud(points, normals))
        return policy.plan(obs, PlanContext(rng=np.random.default_rng(0)))

    ncd = LearnedPolicy(name="ncd")
    best = plan(ncd, shard["points"], shard["normals"])[:1]
    # A neighbour beside the finger plane: a slab of points in the best grasp's housing
    # (4-8 cm behind its palm face, 2-3 cm off the plane), outside the paper's 2 cm GSR.
    grid = np.stack(np.meshgrid(*[np.linspace(0, 1, 6)] * 3, indexing="ij"), -1).reshape(-1, 3)
    local = np.column_stack(
        [
            best.depths[0] - FINGER_LENGTH - 0.04 - 0.04 * grid[:, 0],
            -0.03 + 0.06 * grid[:, 1],
            0.02 + 0.01 * grid[:, 2],
        ]
    )
    wall = local @ best.rotations()[0].T + best.centers[0]
    points = np.concatenate([shard["points"], wall])
    normals = np.concatenate([shard["normals"], np.tile([0.0, 0.0, 1.0], (len(wall), 1))])
    plain = plan(ncd, points, normals)
    kept = plan(LearnedPolicy(name="ncd-housing", housing_check=True), points, normals)
    blocked = housing_collisions(points, plain) > 0
    assert blocked.any() and not blocked.all()  # the scene tests both branches
    assert np.array_equal(kept.to_array(), plain[~blocked].to_array())  # same order, minus those


@needs_weights
def test_learned_policy_proposes_nothing_below_its_score_threshold(
    shard: dict[str, np.ndarray],
) -> None:
    from types import SimpleNamespace

    from ncd_bench.fusion import PointCloud
    from ncd_bench.models.policy import LearnedPolicy
    from ncd_bench.policies import PlanContext

    obs = SimpleNamespace(cloud=PointCloud(shard["points"], shard["normals"]))
    every = LearnedPolicy(name="ncd", min_score=0.0).plan(
        obs, PlanContext(rng=np.random.default_rng(0))
    )
    kept = LearnedPolicy(name="ncd").plan(obs, PlanContext(rng=np.random.default_rng(0)))
    assert len(kept) and (kept.scores >= 0.05).all()
    np.testing.assert_array_equal(kept.to_array(), every[every.scores >= 0.05].to_array())
    top = LearnedPolicy(name="ncd", min_score=1.0).plan(
        obs, PlanContext(rng=np.random.default_rng(0))
    )
    assert len(top) == int((every.scores >= 1.0).sum())
    with pytest.raises(NcdBenchError, match="min_score"):
        LearnedPolicy(name="ncd", min_score=float("nan"))


def test_bf16_decoder_agrees_with_float32_or_says_it_falls_back(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    from ncd_bench.models import ncd as ncd_module

    torch.manual_seed(0)
    model = NCDGraspNet().eval()
    pts = torch.rand(3000, 3) * torch.tensor([0.3, 0.3, 0.1]) - torch.tensor([0.15, 0.15, 0.0])
    nrm = torch.nn.functional.normalize(torch.randn(3000, 3), dim=1)
    g = torch.tensor([[0.0, 0.0, 0.05, 0.0, 0.0, -1.0, 0.3, 0.05, 0.02]]).repeat(256, 1)
    g[:, :3] += torch.randn(256, 3) * 0.03
    with torch.no_grad():
        fields = model.fields(pts, nrm)
        ref = model.ncd(fields, g)
        with ncd_module.decoder_precision(True):
            low = model.ncd(fields, g)
        assert low.dtype == torch.float32
        if ncd_module.bf16_supported():
            assert torch.allclose(torch.sigmoid(low), torch.sigmoid(ref), atol=0.02)
        monkeypatch.setattr(ncd_module, "bf16_supported", lambda: False)
        with caplog.at_level("WARNING"), ncd_module.decoder_precision(True):
            same = model.ncd(fields, g)
    assert torch.equal(same, ref)
    assert "float32" in caplog.text


def test_policy_names_with_weights(tmp_path: Path) -> None:
    from ncd_bench.models.policy import LearnedPolicy
    from ncd_bench.policies import available_policies, make_policy

    assert {"ncd", "grasp-only", "ncd-refine"} <= set(available_policies())
    path = tmp_path / "m.pt"
    save_model(path, NCDGraspNet())
    p = make_policy(f"grasp-only@{path}")
    assert isinstance(p, LearnedPolicy) and not p.use_ncd and p.weights == path
    assert not p.housing_check
    h = make_policy(f"ncd-housing@{path}")
    assert isinstance(h, LearnedPolicy) and h.use_ncd and h.housing_check
    from ncd_bench.models.policy import SHIPPED_BODY_WEIGHTS

    b = make_policy("ncd-body")
    assert isinstance(b, LearnedPolicy) and b.use_ncd and b.weights == SHIPPED_BODY_WEIGHTS
    assert not b.housing_check
    from ncd_bench.models.policy import SHIPPED_EVIDENCE_WEIGHTS

    e = make_policy("ncd-evidence")
    assert isinstance(e, LearnedPolicy) and e.use_ncd and e.weights == SHIPPED_EVIDENCE_WEIGHTS
    r = make_policy(f"ncd-refine@{path}")  # keeps its refinement steps
    assert isinstance(r, LearnedPolicy) and r.inference.refine_steps > 0 and r.weights == path
    with pytest.raises(NcdBenchError, match="no weights file"):
        make_policy(f"ncd@{tmp_path / 'missing.pt'}")


def test_weights_that_do_not_fit_the_network_are_one_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "m.pt"
    save_model(path, NCDGraspNet())
    blob = torch.load(path, weights_only=True)
    key = next(iter(blob["state_dict"]))
    blob["state_dict"][key] = torch.zeros(3)  # another version's layer shape
    torch.save(blob, path)
    with pytest.raises(NcdBenchError, match="do not fit"):
        load_model(path)
    path.write_text("not a torch file")
    with pytest.raises(NcdBenchError, match="not an ncd-bench weight file"):
        load_model(path)


def test_untrained_model_still_plans_and_refine_raises_f(shard: dict[str, np.ndarray]) -> None:
    """Low graspness everywhere (an untrained net) still gives seeds (min_candidates), and the
    refinement steps never lower the NCD's f of the grasps they move."""
    from ncd_bench.models.network import InferenceConfig

    torch.manual_seed(0)
    model = NCDGraspNet().eval()
    # objectness logits of an untrained net sit near 0.5: accept every point as an object
    cfg = InferenceConfig(objectness_threshold=0.0, num_seeds=32)
    r = model.plan(shard["points"], shard["normals"], cfg=cfg)
    assert len(r.candidates) > 0
    r2 = model.plan(
        shard["points"], shard["normals"], cfg=replace(cfg, refine_steps=4, refine_top=8)
    )
    top = np.argsort(-(r.s_grasp * r.f))[:8]
    assert np.all(r2.f[top] >= r.f[top] - 1e-3)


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


def test_body_keypoints_add_points_inside_the_palm_housing() -> None:
    from ncd_bench.collision import housing_collisions
    from ncd_bench.models.ncd import NUM_KEYPOINTS, num_keypoints

    g = torch.tensor([[0.0, 0.0, 0.1, 0.0, 0.0, -1.0, 0.3, 0.04, 0.02]])
    gsr, body = gsr_keypoints(g), gsr_keypoints(g, "body")
    assert gsr.shape[1] == NUM_KEYPOINTS and body.shape[1] == num_keypoints("body") > NUM_KEYPOINTS
    assert torch.equal(body[:, :NUM_KEYPOINTS], gsr)  # the GSR's come first, unchanged
    extra = body[0, NUM_KEYPOINTS:].double().numpy()
    for p in extra:
        assert housing_collisions(p[None], g.double().numpy())[0] == 1


def test_init_from_widens_a_gsr_ncd_into_a_body_one_with_the_same_output() -> None:
    from ncd_bench.models.network import ModelConfig, init_from

    torch.manual_seed(0)
    source = NCDGraspNet().eval()
    body = NCDGraspNet(ModelConfig(ncd_region="body")).eval()
    init_from(body, source)
    pts = torch.rand(500, 3) * torch.tensor([0.3, 0.3, 0.1]) + torch.tensor([-0.15, -0.15, 0.0])
    nrm = torch.nn.functional.normalize(torch.randn(500, 3), dim=1)
    g = torch.tensor([[0.0, 0.0, 0.05, 0.0, 0.0, -1.0, 0.3, 0.04, 0.02]] * 3)
    g[:, 0] = torch.tensor([-0.05, 0.0, 0.05])
    with torch.no_grad():
        want = source.ncd(source.fields(pts, nrm), g)
        got = body.ncd(body.fields(pts, nrm), g)
    assert torch.allclose(got, want, atol=1e-5)
    with pytest.raises(NcdBenchError, match="init weights"):
        init_from(source, body)  # a body NCD cannot start a GSR one
    with pytest.raises(ConfigError, match="ncd_region"):
        ModelConfig(ncd_region="arm")


@pytest.mark.skipif(
    not (
        SHIPPED_WEIGHTS.is_file() and SHIPPED_WEIGHTS.with_name("ncd_procedural_body.pt").is_file()
    ),
    reason="no shipped weights (make train)",
)
def test_body_ncd_flags_a_neighbour_in_the_palm_housing_that_the_gsr_misses() -> None:
    """A 6 cm box grasped from above, a tall neighbour 2.5 cm beside the finger plane: outside
    the paper's 2 cm GSR, inside the 7.5 cm tall housing. The body NCD calls the grasp
    colliding, the paper-GSR NCD free; with the neighbour 7 cm away both call it free."""
    import trimesh

    from ncd_bench.collision import region_collides
    from ncd_bench.models.policy import SHIPPED_BODY_WEIGHTS

    body, _ = load_model(SHIPPED_BODY_WEIGHTS)
    gsr, _ = load_model(SHIPPED_WEIGHTS)
    assert body.cfg.ncd_region == "body" and gsr.cfg.ncd_region == "gsr"
    assert SHIPPED_WEIGHTS.stat().st_size + SHIPPED_BODY_WEIGHTS.stat().st_size <= 20 * 2**20
    grasp = GraspBatch.from_array([[0.0, 0.0, 0.045, 0.0, 0.0, -1.0, 0.0, 0.08, 0.02]])
    normal_axis = grasp.rotations()[0][:, 2]  # the grasp's z: off the finger plane

    def f_of(model: NCDGraspNet, cloud: np.ndarray, normals: np.ndarray) -> float:
        with torch.no_grad():
            fields = model.fields(torch.from_numpy(cloud), torch.from_numpy(normals))
            return float(
                torch.sigmoid(model.ncd(fields, torch.from_numpy(grasp.to_array()).float()))[0]
            )

    for gap, inside in ((0.025, True), (0.07, False)):
        target = trimesh.creation.box((0.06, 0.06, 0.06))
        target.apply_translation((0.0, 0.0, 0.03))
        neighbour = trimesh.creation.box((0.04, 0.04, 0.13))
        centre = normal_axis * (gap + 0.02)
        neighbour.apply_translation((centre[0], centre[1], 0.065))
        parts = [trimesh.sample.sample_surface_even(m, 6000, seed=0) for m in (target, neighbour)]
        meshes = (target, neighbour)
        pts = np.concatenate([p for p, _ in parts])
        nrm = np.concatenate([m.face_normals[i] for m, (_, i) in zip(meshes, parts, strict=True)])
        keep = pts[:, 2] > 1e-4  # the camera does not see the bottom faces
        table = np.stack(np.meshgrid(*[np.linspace(-0.2, 0.2, 60)] * 2), -1).reshape(-1, 2)
        table = np.column_stack([table, np.zeros(len(table))])
        cloud = np.concatenate([pts[keep], table]).astype(np.float32)
        normals = np.concatenate([nrm[keep], np.tile([0.0, 0.0, 1.0], (len(table), 1))])
        normals = normals.astype(np.float32)
        exact = cloud.astype(np.float64)
        assert not grasp_collides(exact, grasp)[0]
        assert region_collides(exact, grasp, "body")[0] == inside
        assert (f_of(body, cloud, normals) < 0.5) == inside, gap
        assert f_of(gsr, cloud, normals) > 0.5, gap


# --- NCD with observed-cloud evidence (ncd-evidence) ----------------------------------------


def _box_cloud(n: int = 4000) -> np.ndarray:
    """Points on the faces of a 4 x 4 x 8 cm box standing at the origin."""
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.02, -0.02, 0.0], [0.02, 0.02, 0.08], size=(n, 3))
    axis = rng.integers(0, 2, size=n)  # onto an x or a y face
    side = rng.choice([-0.02, 0.02], size=n)
    pts[np.arange(n), axis] = side
    return pts


def test_observed_evidence_counts_points_in_the_grown_gsr() -> None:
    from ncd_bench.collision import PointIndex, gsr_counts
    from ncd_bench.gripper import ROBOTIQ_2F85
    from ncd_bench.gsr import grown_gsr
    from ncd_bench.models.ncd import observed_evidence

    cloud = _box_cloud()
    # from above, fingers closing along world y: around the box (w 6 cm), and with w 3 cm,
    # where the fingers (y in 1.5-2.5 cm) cut through its faces at y = +-2 cm
    g = torch.tensor(
        [[0.0, 0.0, 0.08, 0.0, 0.0, -1.0, 0.0, 0.06, 0.03], [0, 0, 0.08, 0, 0, -1.0, 0, 0.03, 0.03]]
    )
    grows = (-0.002, 0.0, 0.002)
    ev = observed_evidence(PointIndex(cloud), g, grows)
    assert ev.shape == (2, 6) and ev.dtype == torch.float32
    batch = GraspBatch.from_array(g.double().numpy())
    for k, grow in enumerate(grows):
        c = gsr_counts(cloud, *grown_gsr(batch, ROBOTIQ_2F85, grow))
        assert np.allclose(ev[:, 2 * k].numpy(), np.log1p(c.collisions), atol=1e-6)
        assert np.allclose(ev[:, 2 * k + 1].numpy(), np.log1p(c.closing), atol=1e-6)
    gsr, closing = ev[:, 0::2], ev[:, 1::2]
    assert gsr[0, 1] == 0 and gsr[1, 1] > 3  # around: nothing in the GSR; through: the faces
    assert (gsr[:, 0] <= gsr[:, 1]).all() and (gsr[:, 1] <= gsr[:, 2]).all()  # nested regions
    assert closing[0, 1] > 3  # the box between the fingers of the grasp around it


def test_evidence_ncd_starts_as_its_paper_ncd_and_needs_the_cloud() -> None:
    from ncd_bench.collision import PointIndex
    from ncd_bench.models.network import ModelConfig, init_from

    torch.manual_seed(0)
    source = NCDGraspNet().eval()
    cfg = ModelConfig(ncd_evidence=(-0.002, 0.0, 0.002))
    model = NCDGraspNet(cfg).eval()
    assert model.ncd.input_dim == source.ncd.input_dim + 6
    init_from(model, source)
    cloud = _box_cloud()
    pts = torch.from_numpy(cloud.astype(np.float32))
    nrm = torch.nn.functional.normalize(torch.randn(len(cloud), 3), dim=1)
    g = torch.tensor([[0.0, 0.0, 0.08, 0.0, 0.0, -1.0, 0.0, 0.02, 0.03]] * 2)
    g[1, 7] = 0.06
    with torch.no_grad():
        want = source.ncd(source.fields(pts, nrm), g)
        got = model.ncd(model.fields(pts, nrm), g, PointIndex(cloud))
        with pytest.raises(ValueError, match="pass cloud"):
            model.ncd(model.fields(pts, nrm), g)
    assert torch.allclose(got, want, atol=1e-5)  # the evidence's weights start at zero
    with pytest.raises(NcdBenchError, match="init weights"):
        init_from(source, model)  # evidence cannot be dropped
    plan = model.plan(cloud, nrm.numpy())  # plan counts the whole cloud itself
    assert len(plan.candidates) == len(plan.f) and np.isfinite(plan.f).all()
    # The option is stored, as every key; bad growths are clear errors.
    assert ModelConfig().to_dict()["ncd_evidence"] == [] and cfg.to_dict()["ncd_evidence"]
    with pytest.raises(ConfigError, match="ncd_evidence"):
        ModelConfig(ncd_evidence=(0.05,))
    with pytest.raises(ConfigError, match="ncd_evidence"):
        ModelConfig(ncd_evidence=(float("nan"),))
    with pytest.raises(ConfigError, match="ncd_evidence"):
        ModelConfig(ncd_evidence=(-0.005,))  # the fingers' boxes would vanish
    # Counts scale with the cloud's density: inference counts at the training shards'.
    assert ModelConfig().ncd_evidence_points == DatagenConfig().max_points
    small = NCDGraspNet(dataclasses.replace(cfg, ncd_evidence_points=1000)).eval()
    small.load_state_dict(model.state_dict())
    dense = np.concatenate([cloud, cloud + 1e-4, cloud - 1e-4])  # 12,000 distinct points
    a = small.plan(dense, np.concatenate([nrm.numpy()] * 3), rng=np.random.default_rng(1))
    b = small.plan(dense, np.concatenate([nrm.numpy()] * 3), rng=np.random.default_rng(1))
    assert np.array_equal(a.f, b.f)
    picked = small.evidence_cloud(dense, np.random.default_rng(2)).points
    assert len(picked) == 1000 and len(np.unique(picked, axis=0)) == len(picked)
    with pytest.raises(ConfigError, match="ncd_region: gsr"):
        ModelConfig(ncd_evidence=(0.0,), ncd_region="body")


def test_train_only_ncd_keeps_the_detector_and_trains_the_evidence(
    dataset: Path, tmp_path: Path
) -> None:
    torch.manual_seed(5)
    first = NCDGraspNet()
    save_model(tmp_path / "stage.pt", first, {"trained_epochs": 1})
    cfg = {
        "data": str(dataset),
        "out": "run",
        "init": "stage.pt",
        "train_only_ncd": True,
        "epochs": 2,
        "lr": 1e-3,
        "val_scenes": 1,
        "model": {"ncd_evidence": [-0.002, 0.0]},
        "loss": {"use_grasp": False, "use_regularizers": False, "ncd_pairs": 512},
    }
    (tmp_path / "ncd_only.yaml").write_text(yaml.safe_dump(cfg))
    train_cfg, base = load_train_config(tmp_path / "ncd_only.yaml")
    model, _ = load_model(train(train_cfg, base, progress=False))
    before, after = first.state_dict(), model.state_dict()
    for k, v in after.items():
        if k.startswith(("backbone.", "heads.")):
            assert torch.equal(v, before[k]), k  # frozen: bit-identical
    w = after["ncd.mlp.0.weight"]
    assert w[:, -4:].abs().sum() > 0  # the evidence's columns learned something
    assert not torch.equal(w[:, :-4], before["ncd.mlp.0.weight"])
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump({**cfg, "loss": {"use_grasp": True}}))
    with pytest.raises(ConfigError, match="train_only_ncd"):
        load_train_config(tmp_path / "bad.yaml")
