"""Training YAMLs: ``base:`` (a file merged over another), and the shipped files' configs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from ncd_bench.config import ConfigError
from ncd_bench.models.train import load_train_config

TRAIN_CONFIGS = Path(__file__).resolve().parents[1] / "tasks" / "train"


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _plain(cfg: Any) -> dict[str, Any]:
    return json.loads(json.dumps(cfg.to_dict()))


# --- merge semantics -------------------------------------------------------------------------


def test_a_file_is_merged_over_its_base_mappings_key_by_key_lists_replaced(tmp_path: Path) -> None:
    _write(
        tmp_path / "base.yaml",
        "data: [a, b]\nout: run\nepochs: 5\nseed: 3\n"
        "model:\n  light_decoder: true\n  ncd_evidence: [0.0, 0.001]\n"
        "  detector: {local_channels: 64, local_hidden: 32}\n"
        "loss:\n  ncd_label_fraction: 0.5\n  regularizers: {alpha: 0.2, use_sym: false}\n",
    )
    child = _write(
        tmp_path / "child.yaml",
        "base: base.yaml\ndata: c\nepochs: 7\n"
        "model:\n  ncd_evidence: [0.002]\n  detector: {local_hidden: 16}\n"
        "loss:\n  regularizers: {use_sa: false}\n",
    )
    cfg, folder = load_train_config(child)
    assert folder == tmp_path.resolve()
    assert (cfg.data, cfg.out, cfg.epochs, cfg.seed) == ("c", "run", 7, 3)  # scalars replaced
    assert cfg.model.light_decoder and cfg.model.ncd_evidence == (0.002,)  # a list replaced
    assert (cfg.model.detector.local_channels, cfg.model.detector.local_hidden) == (64, 16)
    assert cfg.model.detector.op_hidden == 256  # neither file: the default
    assert cfg.loss.ncd_label_fraction == 0.5
    reg = cfg.loss.regularizers
    assert (reg.alpha, reg.use_sym, reg.use_sa, reg.use_ffc) == (0.2, False, False, True)
    # the same keys written out in one file give the same config
    flat = _write(
        tmp_path / "flat.yaml",
        "data: c\nout: run\nepochs: 7\nseed: 3\n"
        "model:\n  light_decoder: true\n  ncd_evidence: [0.002]\n"
        "  detector: {local_channels: 64, local_hidden: 16}\n"
        "loss:\n  ncd_label_fraction: 0.5\n"
        "  regularizers: {alpha: 0.2, use_sym: false, use_sa: false}\n",
    )
    assert load_train_config(flat)[0] == cfg


def test_bases_chain_and_the_nearest_file_wins(tmp_path: Path) -> None:
    _write(tmp_path / "a.yaml", "data: d\nout: a\nepochs: 2\nlr: 0.01\nseed: 1\n")
    _write(tmp_path / "b.yaml", "base: a.yaml\nout: b\nlr: 0.02\n")
    c = _write(tmp_path / "c.yaml", "base: b.yaml\nout: c\n")
    cfg, _ = load_train_config(c, epochs=9)  # overrides (the CLI's) go over all of them
    assert (cfg.out, cfg.lr, cfg.seed, cfg.epochs) == ("c", 0.02, 1, 9)


def test_paths_of_a_base_in_another_folder_stay_relative_to_the_base(tmp_path: Path) -> None:
    absolute = str(tmp_path / "elsewhere" / "model.pt")
    _write(
        tmp_path / "stages" / "base.yaml",
        "data: [../data/x, ../data/y]\nout: ../runs/base\ninit: ../runs/first/model.pt\n"
        "candidates: [../data/x-mined, ../data/y-mined]\n"
        "loss: {ncd_candidate_fraction: 0.5}\n",
    )
    child = _write(
        tmp_path / "stages" / "pilot" / "child.yaml",
        "base: ../base.yaml\nout: ../../runs/child\n",
    )
    cfg, folder = load_train_config(child)
    assert folder == child.parent.resolve()  # train resolves every path against it

    def where(p: str) -> Path:
        return (folder / p).resolve()

    assert [where(p) for p in cfg.data] == [tmp_path / "data" / "x", tmp_path / "data" / "y"]
    assert where(cfg.init) == tmp_path / "runs" / "first" / "model.pt"
    assert [where(p) for p in cfg.candidates] == [
        tmp_path / "data" / "x-mined",
        tmp_path / "data" / "y-mined",
    ]
    assert where(cfg.out) == tmp_path / "runs" / "child"  # the child's own, as it wrote it
    assert cfg.out == "../../runs/child"
    # an absolute path stays as it is, and a null clears the base's value
    _write(tmp_path / "stages" / "pilot" / "abs.yaml", f"base: ../base.yaml\ninit: {absolute}\n")
    assert load_train_config(tmp_path / "stages" / "pilot" / "abs.yaml")[0].init == absolute
    _write(
        tmp_path / "stages" / "pilot" / "fresh.yaml",
        "base: ../base.yaml\ninit: null\ncandidates: null\nloss: {ncd_candidate_fraction: 0.0}\n",
    )
    fresh, _ = load_train_config(tmp_path / "stages" / "pilot" / "fresh.yaml")
    assert fresh.init is None and fresh.candidates is None


@pytest.mark.parametrize(
    "files, message",
    [
        ({"a.yaml": "base: b.yaml\n", "b.yaml": "base: a.yaml\ndata: d\nout: o\n"},
         r"a\.yaml: a cycle of bases: .*a\.yaml -> .*b\.yaml -> .*a\.yaml"),
        ({"a.yaml": "base: a.yaml\ndata: d\nout: o\n"},
         r"a cycle of bases: .*a\.yaml -> .*a\.yaml"),
        ({"a.yaml": "base: ../sub/./a.yaml\n"}, "a cycle of bases"),  # the same file, spelt otherwise
        ({"a.yaml": "base: b.yaml\n", "b.yaml": "base: gone.yaml\n"},
         r"b\.yaml: base 'gone\.yaml' not found \(no file .*gone\.yaml\)"),
        ({"a.yaml": "base: [b.yaml]\n"}, r"a\.yaml: base: expected a file name"),
        ({"a.yaml": "base: b.yaml\nout: o\n", "b.yaml": "data: d\nlearning_rate: 0.1\n"},
         r"a\.yaml \(over its base .*b\.yaml\): learning_rate: unknown key"),
        ({"a.yaml": "base: b.yaml\n", "b.yaml": "- a list\n"}, r"b\.yaml: a training config is a mapping"),
    ],
    ids=["cycle", "self", "self-spelt-otherwise", "missing", "not-a-name", "unknown-key", "not-a-mapping"],
)  # fmt: skip
def test_bad_bases_are_clear_errors_naming_the_files(
    tmp_path: Path, files: dict[str, str], message: str
) -> None:
    for name, text in files.items():
        _write(tmp_path / "sub" / name, text)
    with pytest.raises(ConfigError, match=message):
        load_train_config(tmp_path / "sub" / "a.yaml")


# --- the shipped training YAMLs --------------------------------------------------------------

#: TrainConfig's defaults when the shipped YAMLs were rewritten over bases (issue 23 part 6).
DEFAULTS: dict[str, Any] = {
    "model": {
        "grid": {"origin": [-0.24, -0.24, -0.02], "voxel": 0.01, "shape": [48, 48, 32]},
        "fine_channels": 16,
        "channels": [32, 64, 96],
        "coarse_channels": 32,
        "light_decoder": False,
        "detector": {
            "num_views": 300,
            "num_angles": 12,
            "depths": [0.01, 0.02, 0.03, 0.04],
            "point_channels": 64,
            "cylinder_radius": 0.05,
            "cylinder_height": [0.02, 0.04],
            "cylinder_samples": 64,
            "cylinder_sampling": "uniform",
            "angle_frames": True,
            "local_channels": 128,
            "local_hidden": 64,
            "op_hidden": 256,
        },
        "ncd_frequencies": 8,
        "ncd_hidden": [360, 512, 512, 256],
        "ncd_region": "gsr",
        "ncd_evidence": [],
        "ncd_evidence_points": 20000,
    },
    "loss": {
        "lambda_grasp": 1.0,
        "lambda_collision": 1.0,
        "use_grasp": True,
        "use_collision": True,
        "use_regularizers": True,
        "regularizers": {
            "c_f": 0.953,
            "d1": 0.02,
            "d2": 0.01,
            "delta1": 1.0,
            "delta2": 1.0,
            "alpha": 0.1,
            "beta": 0.05,
            "use_ffc": True,
            "use_sym": True,
            "use_sa": True,
            "sa_mode": "band",
            "normal_convention": "outward",
            "contacts": "pad",
        },
        "num_points": 8192,
        "num_seeds": 256,
        "graspable_seed_fraction": 0.7,
        "ncd_pairs": 2048,
        "ncd_label_fraction": 0.0,
        "ncd_candidate_fraction": 0.0,
        "reg_seeds": 48,
        "trial_quality": False,
    },
    "epochs": 20,
    "lr": 0.001,
    "min_lr_ratio": 0.05,
    "weight_decay": 0.0,
    "grad_clip": 10.0,
    "val_scenes": 8,
    "max_scenes": None,
    "seed": 0,
    "device": "auto",
    "threads": 2,
    "max_minutes": None,
    "init": None,
    "candidates": None,
    "train_only_ncd": False,
}

#: The small-light sizes of the shipped weights (``model:`` of tasks/train/ncd.yaml).
LIGHT = {
    "detector": {"local_channels": 64, "local_hidden": 32, "op_hidden": 128},
    "light_decoder": True,
}

#: What each shipped YAML loaded to before the rewrite (the configs of the files that stated
#: every key), as its keys that differ from :data:`DEFAULTS`.
BEFORE: dict[str, dict[str, Any]] = {
    "ablation/grasp_only.yaml": {
        "data": "../../../data/train_scenes",
        "epochs": 8,
        "loss": {"use_collision": False, "use_regularizers": False},
        "out": "../../../runs/ablation/grasp_only",
    },
    "ablation/ncd.yaml": {
        "data": "../../../data/train_scenes",
        "epochs": 8,
        "loss": {"use_regularizers": False},
        "out": "../../../runs/ablation/ncd",
    },
    "ablation/ncd_ffc.yaml": {
        "data": "../../../data/train_scenes",
        "epochs": 8,
        "loss": {"regularizers": {"use_sa": False, "use_sym": False}},
        "out": "../../../runs/ablation/ncd_ffc",
    },
    "ablation/ncd_reg.yaml": {
        "data": "../../../data/train_scenes",
        "epochs": 8,
        "out": "../../../runs/ablation/ncd_reg",
    },
    "ablation/ncd_sa.yaml": {
        "data": "../../../data/train_scenes",
        "epochs": 8,
        "loss": {"regularizers": {"use_ffc": False, "use_sym": False}},
        "out": "../../../runs/ablation/ncd_sa",
    },
    "ablation/ncd_sym.yaml": {
        "data": "../../../data/train_scenes",
        "epochs": 8,
        "loss": {"regularizers": {"use_ffc": False, "use_sa": False}},
        "out": "../../../runs/ablation/ncd_sym",
    },
    "families_ycb/finetune.yaml": {
        "candidates": [
            "../../../data/families_ycb/families-mined",
            "../../../data/families_ycb/ycb-mined",
        ],
        "data": ["../../../data/families_ycb/families", "../../../data/families_ycb/ycb"],
        "epochs": 2,
        "init": "../../../ncd_bench/models/weights/ncd_procedural.pt",
        "loss": {"ncd_candidate_fraction": 0.5, "ncd_label_fraction": 0.25},
        "lr": 0.0003,
        "model": LIGHT,
        "out": "../../../runs/families_ycb/finetune",
        "seed": 3,
        "val_scenes": 6,
    },
    "families_ycb/stage1.yaml": {
        "data": ["../../../data/families_ycb/families", "../../../data/families_ycb/ycb"],
        "epochs": 12,
        "loss": {"ncd_label_fraction": 0.5},
        "model": LIGHT,
        "out": "../../../runs/families_ycb/stage1",
        "val_scenes": 6,
    },
    "ncd.yaml": {
        "data": "../../data/train_scenes",
        "epochs": 32,
        "model": LIGHT,
        "out": "../../runs/ncd",
    },
    "ncd_body.yaml": {
        "candidates": "../../data/train_scenes-mined",
        "data": "../../data/train_scenes",
        "epochs": 8,
        "init": "../../runs/ncd_stage2/model.pt",
        "loss": {"ncd_candidate_fraction": 0.5, "ncd_label_fraction": 0.25},
        "lr": 0.0003,
        "model": {**LIGHT, "ncd_region": "body"},
        "out": "../../runs/ncd_body",
        "seed": 3,
    },
    "ncd_evidence.yaml": {
        "candidates": "../../data/train_scenes-mined",
        "data": "../../data/train_scenes",
        "epochs": 12,
        "init": "../../runs/ncd_stage3/model.pt",
        "loss": {
            "ncd_candidate_fraction": 0.5,
            "ncd_label_fraction": 0.25,
            "ncd_pairs": 4096,
            "use_grasp": False,
            "use_regularizers": False,
        },
        "lr": 0.0005,
        "model": {**LIGHT, "ncd_evidence": [-0.004, -0.002, -0.001, 0.0, 0.001, 0.002]},
        "out": "../../runs/ncd_evidence",
        "seed": 4,
        "train_only_ncd": True,
    },
    "ncd_stage2.yaml": {
        "data": "../../data/train_scenes",
        "epochs": 8,
        "init": "../../runs/ncd/model.pt",
        "loss": {"ncd_label_fraction": 0.5},
        "lr": 0.0003,
        "model": LIGHT,
        "out": "../../runs/ncd_stage2",
        "seed": 1,
    },
    "ncd_stage3.yaml": {
        "candidates": "../../data/train_scenes-mined",
        "data": "../../data/train_scenes",
        "epochs": 8,
        "init": "../../runs/ncd_stage2/model.pt",
        "loss": {"ncd_candidate_fraction": 0.5, "ncd_label_fraction": 0.25},
        "lr": 0.0003,
        "model": LIGHT,
        "out": "../../runs/ncd_stage3",
        "seed": 2,
    },
    "pilot/families_finetune.yaml": {
        "data": "../../../data/pilot_families",
        "epochs": 6,
        "init": "../../../ncd_bench/models/weights/ncd_procedural.pt",
        "loss": {"ncd_label_fraction": 0.5},
        "lr": 0.0003,
        "model": LIGHT,
        "out": "../../../runs/pilot_families",
        "seed": 2,
        "val_scenes": 6,
    },
    "pilot/families_finetune_trials.yaml": {
        "data": "../../../data/pilot_families",
        "epochs": 6,
        "init": "../../../ncd_bench/models/weights/ncd_procedural.pt",
        "loss": {"ncd_label_fraction": 0.5, "trial_quality": True},
        "lr": 0.0003,
        "model": LIGHT,
        "out": "../../../runs/pilot_families_trials",
        "seed": 2,
        "val_scenes": 6,
    },
}


def _merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        both = isinstance(value, dict) and isinstance(out.get(key), dict)
        out[key] = _merged(out[key], value) if both else value
    return out


def test_every_shipped_training_yaml_is_pinned() -> None:
    shipped = sorted(str(p.relative_to(TRAIN_CONFIGS)) for p in TRAIN_CONFIGS.glob("**/*.yaml"))
    assert shipped == sorted(BEFORE)


@pytest.mark.parametrize("name", sorted(BEFORE))
def test_a_shipped_training_yaml_loads_to_the_config_it_had_before_its_base(name: str) -> None:
    """Each file, now stating only what differs from its base, gives the very config it gave
    when it wrote every key out; a change of a default of TrainConfig, ModelConfig or
    LossConfig fails here too (it would change what `make train` trains: update DEFAULTS on
    purpose, not by accident)."""
    cfg, _ = load_train_config(TRAIN_CONFIGS / name)
    assert _plain(cfg) == _merged(DEFAULTS, BEFORE[name])


# --- every shipped file loads; unknown keys are refused --------------------------------------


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
