"""Training runs (models/train.py): checkpoints, resume, several data folders, staged training."""

from __future__ import annotations

import csv
import dataclasses
import hashlib
from pathlib import Path

import pytest
import torch
import yaml

from ncd_bench.config import ConfigError
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.models.network import (
    WEIGHTS_FORMAT,
    ModelConfig,
    NCDGraspNet,
    load_model,
    save_model,
)
from ncd_bench.models.train import load_train_config, train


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
