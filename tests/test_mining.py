"""Tests for ncd_bench.models.mining: mined candidates, their labels, and training on them."""

from __future__ import annotations

import csv
import dataclasses
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from ncd_bench.collision import grasp_collides, housing_collisions
from ncd_bench.config import ConfigError
from ncd_bench.datagen import load_shard, shard_collision_points
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.grasp import GraspBatch
from ncd_bench.models.evaluate import CLEAR_MARGINS, binary_metrics, evaluate_ncd
from ncd_bench.models.losses import LossConfig, _ncd_pairs, ncd_labels
from ncd_bench.models.mining import MiningConfig, load_mined, mine_candidates
from ncd_bench.models.network import ModelConfig, NCDGraspNet, load_model, save_model
from ncd_bench.models.policy import SHIPPED_WEIGHTS
from ncd_bench.models.train import TrainConfig, load_train_config, train

MINING = MiningConfig(draws=1, views_per_seed=1, bins_per_view=2, housing=True)
BODY_STAGE_CONFIG = Path(__file__).parents[1] / "tasks" / "train" / "ncd_body.yaml"


@pytest.fixture(scope="module")
def weights() -> Path:
    # Trained weights: an untrained detector's candidates all collide.
    if not SHIPPED_WEIGHTS.is_file():
        pytest.skip(f"no shipped weights at {SHIPPED_WEIGHTS} (make train)")
    return SHIPPED_WEIGHTS


@pytest.fixture(scope="module")
def mined(dataset: Path, weights: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("mined")
    mine_candidates(weights, dataset, out, MINING, progress=False)
    return out


def test_mined_candidates_carry_the_exact_labels_of_the_complete_scene(
    dataset: Path, mined: Path
) -> None:
    manifest = json.loads((mined / "mined.json").read_text())
    assert sorted(manifest["scenes"]) == ["scene_00000", "scene_00001"]
    fp = json.loads((dataset / "manifest.json").read_text())["fingerprint"]
    cand = load_mined(mined, fp)["scene_00000"]
    g, c = cand["cand_grasps"], cand["cand_collision"]
    assert g.shape == (manifest["scenes"]["scene_00000"]["candidates"], 9) and len(g) > 0
    truth = grasp_collides(shard_collision_points(dataset, 0), GraspBatch.from_array(g))
    assert np.array_equal(truth, c == 1)
    assert 0 < c.sum() < len(c)  # both classes: the mix below can balance them


def test_mining_resumes_and_refuses_other_weights_or_data(
    dataset: Path, weights: Path, mined: Path, tmp_path: Path
) -> None:
    before = (mined / "scene_00000.npz").stat().st_mtime_ns
    mine_candidates(weights, dataset, mined, MINING, progress=False)
    assert (mined / "scene_00000.npz").stat().st_mtime_ns == before  # kept, not redone
    other = tmp_path / "other.pt"
    torch.manual_seed(1)
    save_model(other, NCDGraspNet())
    with pytest.raises(NcdBenchError, match="weights_sha256"):
        mine_candidates(other, dataset, mined, MINING, progress=False)
    with pytest.raises(NcdBenchError, match="mine again"):
        load_mined(mined, "0000000000000000")
    with pytest.raises(NcdBenchError, match="mined.json"):
        load_mined(tmp_path, "0000000000000000")
    with pytest.raises(NcdBenchError, match="draws"):
        MiningConfig(draws=0)


def test_ncd_pairs_mix_mined_candidates_balanced(dataset: Path, mined: Path) -> None:
    shard = load_shard(dataset / "scene_00000.npz")
    fp = json.loads((dataset / "manifest.json").read_text())["fingerprint"]
    cand = load_mined(mined, fp)["scene_00000"]
    cfg = LossConfig(ncd_pairs=256, ncd_label_fraction=0.25, ncd_candidate_fraction=0.5)
    with pytest.raises(ConfigError, match="cand_grasps"):
        _ncd_pairs(shard, cfg, np.random.default_rng(0))
    grasps, collide = _ncd_pairs({**shard, **cand}, cfg, np.random.default_rng(0))
    assert grasps.shape == (256, 9)
    mined_set = {tuple(g) for g in cand["cand_grasps"]}
    part = slice(64, 64 + 128)  # after the label part: the candidate part
    assert all(tuple(g) in mined_set for g in grasps[part])
    n_free = min(int((cand["cand_collision"] == 0).sum()), 64)
    assert (collide[part][:n_free] == 0).all() and (collide[part][n_free:] == 1).all()
    with pytest.raises(ConfigError, match="<= 1"):
        LossConfig(ncd_label_fraction=0.6, ncd_candidate_fraction=0.6)
    with pytest.raises(ConfigError, match="mined candidates"):
        TrainConfig(data="d", out="o", loss=LossConfig(ncd_candidate_fraction=0.5))


def _train_tiny_stage(tmp_path: Path, dataset: Path, mined: Path, **extra: object) -> Path:
    """One epoch of a stage on mined candidates with small samples; returns its run folder."""
    cfg_path = tmp_path / "stage.yaml"
    loss = {"num_points": 4096, "num_seeds": 64, "ncd_pairs": 512, "reg_seeds": 16}
    cfg = {
        "data": str(dataset),
        "out": "run",
        "candidates": str(mined),
        "epochs": 1,
        "val_scenes": 1,
        "loss": {**loss, "ncd_candidate_fraction": 0.5},
        **extra,
    }
    cfg_path.write_text(yaml.safe_dump(cfg))
    train(*load_train_config(cfg_path), progress=False)
    return tmp_path / "run"


#: The shipped NCD's balanced accuracy on the mined candidates of the held-out shard
#: (scene_00001) was 0.89 when this floor was set (0.74 on scene_00000), with 256 candidates of
#: which 27 free: one call of the free class moves it by 0.02. Labels that do not belong to the
#: candidates (shuffled, inverted, another scene's) give about 0.5 or less.
CANDIDATE_ACCURACY_FLOOR = 0.65


def test_a_stage_trains_on_mined_candidates_and_validates_on_them(
    dataset: Path, mined: Path, weights: Path, tmp_path: Path
) -> None:
    # From the shipped weights at a learning rate too small to move them: the validation on the
    # held-out shard's mined candidates then scores the shipped NCD, which made them.
    model, _ = load_model(weights)
    sizes = json.loads(json.dumps(dataclasses.asdict(model.cfg)))
    _train_tiny_stage(tmp_path, dataset, mined, init=str(weights), model=sizes, lr=1e-9)
    with (tmp_path / "run" / "metrics.csv").open() as fh:
        reported = float(list(csv.DictReader(fh))[-1]["val_ncd_candidate_balanced_accuracy"])
    # The same, computed here: the NCD's calls on the candidates against the mined labels.
    shard = load_shard(dataset / "scene_00001.npz")
    fp = json.loads((dataset / "manifest.json").read_text())["fingerprint"]
    cand = load_mined(mined, fp)["scene_00001"]
    with torch.no_grad():
        fields = model.fields(
            torch.from_numpy(shard["points"].astype(np.float32)),
            torch.from_numpy(shard["normals"].astype(np.float32)),
        )
        f = model.ncd(fields, torch.from_numpy(cand["cand_grasps"].astype(np.float32)))
    called_free = (f > 0).numpy().astype(np.float64)
    labelled_free = cand["cand_collision"] == 0
    recomputed = binary_metrics(labelled_free, called_free)["balanced_accuracy"]
    assert reported == pytest.approx(recomputed, abs=0.02)
    # The mined labels agree with the network that mined the candidates, far above chance...
    assert reported >= CANDIDATE_ACCURACY_FLOOR, reported
    # ... where the same calls against the labels shuffled stay (so the floor tests the labels).
    rng = np.random.default_rng(0)
    shuffled = [
        binary_metrics(rng.permutation(labelled_free), called_free)["balanced_accuracy"]
        for _ in range(8)
    ]
    assert abs(np.mean(shuffled) - 0.5) < 0.08, shuffled


def test_candidate_rows_clear_of_the_boundary_are_nested(dataset: Path, weights: Path) -> None:
    model, _ = load_model(weights)
    entry = evaluate_ncd(model, {"seen": dataset}, max_scenes=1, progress=False)["seen"]
    sizes = [entry["candidates"]["ncd"]["n"]] + [
        entry[f"candidates_clear_{round(1000 * m)}mm"]["ncd"]["n"] for m in CLEAR_MARGINS
    ]
    assert sizes == sorted(sizes, reverse=True) and sizes[-1] < sizes[0]


def test_mining_in_worker_processes_gives_the_same_candidates(
    dataset: Path, weights: Path, mined: Path, tmp_path: Path
) -> None:
    # Workers run one torch thread each: the network's float32 sums round differently than
    # with two threads, so candidates agree to round-off and labels all but at a face.
    # Without housing labels (the third stage's mining): no *_housing arrays.
    mine_candidates(
        weights, dataset, tmp_path, replace(MINING, housing=False), workers=2, progress=False
    )
    for name in ("scene_00000", "scene_00001"):
        with np.load(mined / f"{name}.npz") as a, np.load(tmp_path / f"{name}.npz") as b:
            assert np.allclose(a["grasps"], b["grasps"], atol=1e-5), name
            assert (a["collision"] == b["collision"]).mean() >= 0.99, name
            assert "housing" in a.files and "housing" not in b.files


def test_mining_labels_the_housing_of_candidates_and_of_the_shard_pairs(
    dataset: Path, mined: Path
) -> None:
    fp = json.loads((dataset / "manifest.json").read_text())["fingerprint"]
    got = load_mined(mined, fp)["scene_00001"]
    shard = load_shard(dataset / "scene_00001.npz")
    complete = shard_collision_points(dataset, 1)
    for prefix, grasps in (
        ("cand", got["cand_grasps"]),
        ("ncd", shard["ncd_grasps"]),
        ("label", shard["label_grasps"]),
    ):
        truth = housing_collisions(complete, GraspBatch.from_array(grasps)) > 0
        assert np.array_equal(got[f"{prefix}_housing"] == 1, truth), prefix
    # the housing adds collisions the GSR misses, and the body labels are their union
    union = ncd_labels({**shard, **got}, "cand", "body")
    assert np.array_equal(union, got["cand_collision"] | got["cand_housing"])
    assert union.sum() >= got["cand_collision"].sum()
    with pytest.raises(ConfigError, match="ncd_housing.*--housing"):
        ncd_labels(shard, "ncd", "body")


def test_a_body_stage_starts_from_a_gsr_model_and_trains_on_housing_labels(
    dataset: Path, mined: Path, weights: Path, tmp_path: Path
) -> None:
    # The model section of make train's body stage (over its bases): the shipped weights'
    # sizes, the body region.
    model_cfg = load_train_config(BODY_STAGE_CONFIG)[0].to_dict()["model"]
    assert model_cfg["ncd_region"] == "body" and model_cfg["light_decoder"]
    run = _train_tiny_stage(tmp_path, dataset, mined, init=str(weights), model=model_cfg)
    model, _ = load_model(run / "model.pt")
    assert model.cfg.ncd_region == "body"
    entry = evaluate_ncd(model, {"seen": dataset}, max_scenes=1, progress=False)["seen"]
    assert entry["region"] == "body" and entry["candidates"]["ncd"]["n"] > 0
    with pytest.raises(ConfigError, match="ncd_region"):
        TrainConfig(data="d", out="o", model=ModelConfig(ncd_region="body"))
