"""Training of :class:`~ncd_bench.models.network.NCDGraspNet` on datagen shards.

``ncd-bench train CONFIG`` (a YAML file of :class:`TrainConfig`, e.g. ``tasks/train/ncd.yaml``;
``base: OTHER.yaml`` starts it from another file's keys, :func:`load_train_config`):

* every shard of ``data`` is loaded once (with its label lookups); the last ``val_scenes``
  shards are held out for validation, the rest are shuffled each epoch (seeded);
* one optimizer step per scene (Adam, cosine learning-rate decay, gradient clipping), with the
  loss of eq. 16 (:func:`~ncd_bench.models.losses.scene_loss`);
* after each epoch: validation losses and the NCD's accuracy on every NCD pair of the held-out
  scenes, one row in ``metrics.csv``, the curves in ``curves.png``, and a checkpoint
  ``last.pt`` (model, optimizer, schedule, random state, the weight format and the complete
  model config), written atomically. ``--resume`` continues from it (a checkpoint of another
  format is refused), so a crash loses at most one epoch; the run ends with ``model.pt``
  (weights + complete config and its hash + how they were made, in the weight format
  :data:`~ncd_bench.models.network.WEIGHTS_FORMAT`, :func:`~ncd_bench.models.network.save_model`).

CPU by default (``device: auto`` takes CUDA when present). Seeds are fixed, so a rerun on the
same machine and data gives the same weights (up to the non-determinism of threaded kernels).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import os
import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import yaml
from tqdm import tqdm

from ncd_bench.config import ConfigError, differing_keys, from_dict, plain_data
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.io_utils import atomic_path
from ncd_bench.models.evaluate import binary_metrics
from ncd_bench.models.losses import LossConfig, ncd_labels, scene_loss
from ncd_bench.models.mining import load_mined
from ncd_bench.models.network import (
    WEIGHTS_FORMAT,
    ModelConfig,
    NCDGraspNet,
    config_hash,
    init_from,
    load_model,
    save_model,
)
from ncd_bench.models.targets import SceneTargets
from ncd_bench.shards import MANIFEST_NAME, load_manifest, load_shard

__all__ = ["TrainConfig", "load_train_config", "train"]

log = logging.getLogger(__name__)

#: Terms logged per epoch (train and validation).
LOGGED_TERMS = (
    "total",
    "grasp",
    "collision",
    "collision_acc",
    "reg",
    "objectness",
    "graspness",
    "view",
    "score",
    "width",
    "offset",
    "ffc",
    "sym",
    "sa",
)


@dataclass(frozen=True)
class TrainConfig:
    """A training run.

    Attributes:
        data: Folder of datagen shards (``ncd-bench datagen``), relative to the config file,
            or a list of folders (a corpus of several tasks, e.g. shape families and the YCB
            seen split): every folder's shards train, and each folder gives its last
            ``val_scenes`` shards to validation.
        out: Run folder (checkpoints, metrics, curves, final weights), relative to the config.
        model: Architecture.
        loss: Loss weights, switches and sample sizes (eq. 16).
        epochs: Passes over the training scenes.
        lr: Peak learning rate (Adam), decayed to ``lr * min_lr_ratio`` by a cosine.
        min_lr_ratio: Final learning rate as a fraction of ``lr``.
        weight_decay: Adam weight decay.
        grad_clip: Gradient-norm clip.
        val_scenes: Shards held out for validation (the last ones).
        max_scenes: Use at most this many shards (None: all).
        seed: Seed of the weights and of every sample drawn.
        device: ``auto`` (CUDA when present), ``cpu`` or ``cuda``.
        threads: CPU threads of torch.
        max_minutes: Stop (with a checkpoint, resumable) after this much wall time of this
            invocation (None: no limit).
        init: Weights to start from (a ``model.pt`` of the same architecture, or a paper-GSR
            one for a ``"body"`` model: :func:`~ncd_bench.models.network.init_from`; relative
            to the config): a later training stage. None: fresh weights from ``seed``.
        candidates: Folder of mined candidates of ``data`` (``ncd-bench mine``, relative to
            the config; a list, one per ``data`` folder, when ``data`` is a list), for ``loss.ncd_candidate_fraction``; it also holds the housing labels
            that a ``"body"`` model (``model.ncd_region``) trains on. None: none.
        train_only_ncd: Train the NCD decoder alone: the backbone and the grasp heads keep the
            ``init`` weights (frozen, in eval mode), so the detector and its ``s_grasp`` stay
            those of ``init``. Needs ``init`` and ``loss.use_grasp`` and
            ``loss.use_regularizers`` off (they train only the frozen parts).
    """

    data: str | tuple[str, ...]
    out: str
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    epochs: int = 20
    lr: float = 1e-3
    min_lr_ratio: float = 0.05
    weight_decay: float = 0.0
    grad_clip: float = 10.0
    val_scenes: int = 8
    max_scenes: int | None = None
    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    threads: int = 2
    max_minutes: float | None = None
    init: str | None = None
    candidates: str | tuple[str, ...] | None = None
    train_only_ncd: bool = False

    @property
    def data_folders(self) -> tuple[str, ...]:
        """``data`` as a tuple of folders."""
        return (self.data,) if isinstance(self.data, str) else tuple(self.data)

    @property
    def candidate_folders(self) -> tuple[str | None, ...]:
        """``candidates`` per ``data`` folder (``None`` where there are none)."""
        if self.candidates is None:
            return (None,) * len(self.data_folders)
        return (self.candidates,) if isinstance(self.candidates, str) else tuple(self.candidates)

    def __post_init__(self) -> None:
        if self.epochs < 1:
            raise ConfigError("epochs: must be >= 1")
        if self.lr <= 0:
            raise ConfigError("lr: must be > 0")
        if self.val_scenes < 0:
            raise ConfigError("val_scenes: must be >= 0")
        if not self.data_folders:
            raise ConfigError("data: needs at least one folder")
        if len(self.candidate_folders) != len(self.data_folders):
            raise ConfigError(
                f"candidates: {len(self.candidate_folders)} folders for "
                f"{len(self.data_folders)} data folders; give one per data folder"
            )
        if self.loss.ncd_candidate_fraction > 0 and self.candidates is None:
            raise ConfigError(
                "loss.ncd_candidate_fraction > 0 needs candidates: a folder of mined candidates "
                "(ncd-bench mine)"
            )
        if self.train_only_ncd and (
            self.init is None
            or self.loss.use_grasp
            or self.loss.use_regularizers
            or not self.loss.use_collision
        ):
            raise ConfigError(
                "train_only_ncd: needs init (the frozen backbone and heads), loss.use_collision "
                "true and loss.use_grasp and loss.use_regularizers false (they train only the "
                "frozen parts)"
            )
        if self.model.ncd_region != "gsr" and self.candidates is None:
            raise ConfigError(
                f"model.ncd_region {self.model.ncd_region!r} needs candidates: a folder of "
                "`ncd-bench mine`, which holds the housing labels"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain data."""
        return plain_data(dataclasses.asdict(self))


#: The keys of a training config that are paths: each is relative to the file that writes it.
PATH_KEYS = ("data", "out", "init", "candidates")


def load_train_config(path: str | Path, **overrides: Any) -> tuple[TrainConfig, Path]:
    """Read a :class:`TrainConfig` YAML; ``data`` and ``out`` resolve against its folder.

    A file may start from another: ``base: ncd.yaml`` (relative to the file) loads that file
    first (with its own base, if it has one) and merges this file's keys over it: mappings
    (``model``, ``loss``, ...) key by key at every depth, lists and scalars replaced. The paths
    a base writes (:data:`PATH_KEYS`) stay relative to the base's folder (they are rewritten
    relative to this file's). Keys are checked on the merged config, strictly as ever.

    Returns the config (with ``overrides`` applied where not None) and the config's folder.

    Raises:
        ConfigError: a missing file or base, a cycle of bases, invalid YAML, unknown keys or
            values.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"training config not found: {path}")
    raw, files = _merged_raw(path, ())
    raw.update({k: v for k, v in overrides.items() if v is not None})
    try:
        cfg = from_dict(TrainConfig, raw)
    except ConfigError as exc:
        where = str(path)
        if len(files) > 1:
            where += f" (over its base {' <- '.join(str(f) for f in files[1:])})"
        raise ConfigError(f"{where}: {exc}") from None
    return cfg, path.resolve().parent


def _read_mapping(path: Path) -> dict[str, Any]:
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(raw, dict):
        raise ConfigError(
            f"{path}: a training config is a mapping of keys, got {type(raw).__name__}"
        )
    return raw


def _merged_raw(path: Path, chain: tuple[Path, ...]) -> tuple[dict[str, Any], tuple[Path, ...]]:
    """The keys of ``path`` over those of its bases (paths relative to ``path``'s folder), and
    the files read, ``path`` first. ``chain``: the files whose bases led here."""
    raw = _read_mapping(path)
    if "base" not in raw:
        return raw, (path,)
    base = raw.pop("base")
    if not isinstance(base, str) or not base:
        raise ConfigError(f"{path}: base: expected a file name relative to it, got {base!r}")
    base_path = path.parent / base
    seen = (*chain, path)
    if any(base_path.resolve() == p.resolve() for p in seen):
        cycle = " -> ".join(str(p) for p in (*seen, base_path))
        raise ConfigError(f"{seen[0]}: a cycle of bases: {cycle}")
    if not base_path.is_file():
        raise ConfigError(f"{path}: base {base!r} not found (no file {base_path})")
    inherited, files = _merged_raw(base_path, seen)
    here, there = path.resolve().parent, base_path.resolve().parent
    for key in PATH_KEYS:
        if key in inherited:
            inherited[key] = _rebased(inherited[key], there, here)
    return _deep_merge(inherited, raw), (path, *files)


def _rebased(value: Any, src: Path, dst: Path) -> Any:
    """A path value (or a list of them) relative to ``src``, made relative to ``dst``; absolute
    paths, None and what is no path (refused later by the type check) as they are."""
    if isinstance(value, list):
        return [_rebased(v, src, dst) for v in value]
    if not isinstance(value, str) or src == dst or Path(value).is_absolute():
        return value
    return os.path.relpath(os.path.normpath(src / value), dst)


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over``'s keys over ``base``'s: mappings merged key by key, everything else replaced."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise NcdBenchError("device: cuda asked for, but torch sees no CUDA device")
    return torch.device(name)


Scenes = list[tuple[str, dict[str, np.ndarray], SceneTargets]]


def _load_corpus(
    folders: Sequence[Path], cfg: TrainConfig, candidates: Sequence[Path | None]
) -> tuple[Scenes, Scenes, dict[str, Any]]:
    """Training and validation scenes of every data folder, and the data's manifest.

    One folder gives its own manifest (what single-folder runs always recorded); several give
    a combined one whose ``fingerprint`` lists theirs, in order.
    """
    train_scenes: Scenes = []
    val: Scenes = []
    manifests = []
    for folder, mined in zip(folders, candidates, strict=True):
        scenes, manifest = _load_scenes(folder, cfg, mined)
        cut = len(scenes) - cfg.val_scenes
        train_scenes += scenes[:cut]
        val += scenes[cut:]
        manifests.append(manifest)
    if len(manifests) == 1:
        return train_scenes, val, manifests[0]
    combined = {
        "task": [m.get("task") for m in manifests],
        "fingerprint": [m.get("fingerprint") for m in manifests],
        "novel_objects": [m.get("novel_objects") for m in manifests],
        "totals": [m.get("totals") for m in manifests],
    }
    return train_scenes, val, combined


def _load_scenes(
    data: Path, cfg: TrainConfig, candidates: Path | None = None
) -> tuple[Scenes, dict[str, Any]]:
    manifest_path = data / MANIFEST_NAME
    if not manifest_path.is_file():
        raise NcdBenchError(
            f"no training data at {data} ({MANIFEST_NAME} missing); make it with "
            "`ncd-bench datagen TASK --scenes N --out DIR`"
        )
    manifest = load_manifest(data)  # data of another format version: refused
    names = sorted(p.name for p in data.glob("scene_*.npz"))
    if cfg.max_scenes is not None:
        names = names[: cfg.max_scenes]
    if len(names) <= cfg.val_scenes:
        raise NcdBenchError(
            f"{data}: {len(names)} shards, need more than val_scenes = {cfg.val_scenes}"
        )
    mined = load_mined(candidates, manifest["fingerprint"]) if candidates is not None else {}
    scenes = []
    for name in tqdm(names, desc="loading shards", unit="scene", leave=False):
        arrays = load_shard(data / name)
        if candidates is not None:
            stem = Path(name).stem
            if stem not in mined:
                raise NcdBenchError(f"{candidates}: no mined candidates of {name}; mine again")
            arrays.update(mined[stem])
        try:
            targets = SceneTargets(arrays, cfg.model.detector, trial_quality=cfg.loss.trial_quality)
        except ValueError as exc:
            raise NcdBenchError(f"{data / name}: {exc}") from None
        scenes.append((f"{data.name}/{name}", arrays, targets))
    return scenes, manifest


def _lr_at(cfg: TrainConfig, step: int, total: int) -> float:
    frac = min(step / max(total, 1), 1.0)
    lo = cfg.lr * cfg.min_lr_ratio
    return lo + 0.5 * (cfg.lr - lo) * (1 + math.cos(math.pi * frac))


@torch.no_grad()
def _validate(
    model: NCDGraspNet,
    scenes: list[tuple[str, dict[str, np.ndarray], SceneTargets]],
    cfg: TrainConfig,
    device: torch.device,
) -> dict[str, float]:
    """Mean loss terms on the held-out scenes (fixed draws) and the NCD's accuracy on all
    their pairs (and on their mined candidates, where there are some)."""
    model.eval()
    sums: dict[str, float] = {}
    # (truth, prediction) of "free" on the shards' NCD pairs and on the mined candidates
    decisions: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {"ncd": [], "cand": []}
    for i, (_, arrays, targets) in enumerate(scenes):
        rng = np.random.default_rng([cfg.seed, 1, i])
        out = scene_loss(model, arrays, targets, cfg.loss, rng, device)
        for k in LOGGED_TERMS:
            if k in out:
                sums[k] = sums.get(k, 0.0) + float(out[k])
        pts = torch.from_numpy(arrays["points"].astype(np.float32)).to(device)
        nrm = torch.from_numpy(arrays["normals"].astype(np.float32)).to(device)
        fields = model.fields(pts, nrm)
        cloud = model.evidence_cloud(arrays["points"]) if cfg.model.ncd_evidence else None
        for prefix, pairs in decisions.items():
            if f"{prefix}_grasps" not in arrays:
                continue
            g = torch.from_numpy(arrays[f"{prefix}_grasps"].astype(np.float32)).to(device)
            pred_free = (model.ncd(fields, g, cloud) > 0).cpu().numpy()
            pairs.append((ncd_labels(arrays, prefix, model.cfg.ncd_region) == 0, pred_free))
    _train_mode(model, cfg)
    res = {f"val_{k}": v / max(len(scenes), 1) for k, v in sums.items()}
    for prefix, key in (("ncd", "val_ncd"), ("cand", "val_ncd_candidate")):
        if decisions[prefix]:
            truth, pred = (np.concatenate(x) for x in zip(*decisions[prefix], strict=True))
            m = binary_metrics(truth, pred.astype(np.float64))
            if prefix == "ncd":
                res["val_ncd_accuracy"] = m["accuracy"]
            res[f"{key}_balanced_accuracy"] = m["balanced_accuracy"]
    return res


def _train_mode(model: NCDGraspNet, cfg: TrainConfig) -> None:
    """Training mode, with the frozen parts of ``train_only_ncd`` kept in eval mode."""
    model.train()
    if cfg.train_only_ncd:
        model.backbone.eval()
        model.heads.eval()


def _plot(csv_path: Path, png_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with csv_path.open() as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return
    epoch = [int(r["epoch"]) for r in rows]
    panels = [
        ("total loss (eq. 16)", ["train_total", "val_total"]),
        ("L_grasp", ["train_grasp", "val_grasp"]),
        ("L_collision", ["train_collision", "val_collision"]),
        (
            "NCD accuracy",
            [
                "train_collision_acc",
                "val_ncd_accuracy",
                "val_ncd_balanced_accuracy",
                "val_ncd_candidate_balanced_accuracy",
            ],
        ),
        ("L_reg (weighted)", ["train_reg", "val_reg"]),
        ("learning rate", ["lr"]),
    ]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7))
    for ax, (title, keys) in zip(axes.flat, panels):
        for k in keys:
            vals = [float(r[k]) if r.get(k) not in (None, "") else math.nan for r in rows]
            ax.plot(epoch, vals, marker="o", ms=3, label=k)
        ax.set_title(title)
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    try:
        with atomic_path(png_path) as tmp:
            fig.savefig(tmp, dpi=100)
    finally:
        plt.close(fig)


def _save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def _run_identity(cfg: TrainConfig, manifest: dict[str, Any]) -> dict[str, Any]:
    """What a checkpoint's training depends on: the config without its paths (they may be
    spelt differently), epochs and max_minutes (a resume may extend or budget a run), and the
    data's fingerprint."""
    data = cfg.to_dict()
    for key in ("data", "out", "init", "candidates", "epochs", "max_minutes", "threads", "device"):
        data.pop(key, None)
    data["data_fingerprint"] = manifest.get("fingerprint")
    data["init"] = cfg.init is not None
    data["candidates"] = cfg.candidates is not None
    return json.loads(json.dumps(data))


def _truncate_metrics(csv_path: Path, epochs: int) -> None:
    """Keep the header and the rows of the first ``epochs`` epochs."""
    if not csv_path.exists():
        return
    with csv_path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    kept = rows[:1] + [r for r in rows[1:] if r and int(r[0]) <= epochs]
    if len(kept) != len(rows):
        with csv_path.open("w", newline="") as fh:
            csv.writer(fh).writerows(kept)


def train(
    cfg: TrainConfig, base: Path | None = None, resume: bool = False, progress: bool = True
) -> Path:
    """Run (or resume) a training run; returns the path of the final ``model.pt``.

    With ``resume``, a run folder's checkpoint continues (refused when the training config or
    the data differ, see :func:`_run_identity`); a finished run returns its ``model.pt``
    unchanged. Without it, an earlier run's files in ``out`` are removed first.

    Raises:
        NcdBenchError: missing data, a checkpoint of another config on resume.
    """
    base = base or Path.cwd()
    out = base / cfg.out
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    device = _device(cfg.device)
    train_scenes, val, manifest = _load_corpus(
        [base / d for d in cfg.data_folders],
        cfg,
        [None if c is None else base / c for c in cfg.candidate_folders],
    )
    torch.manual_seed(cfg.seed)
    model = NCDGraspNet(cfg.model).to(device)
    init_meta = None
    if cfg.init is not None:
        init_model, init_meta = load_model(base / cfg.init)
        init_from(model, init_model.to(device))
    if cfg.train_only_ncd:
        for part in (model.backbone, model.heads):
            part.requires_grad_(False)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    total_steps = cfg.epochs * len(train_scenes)
    start_epoch, elapsed = 0, 0.0
    ckpt = out / "last.pt"
    csv_path = out / "metrics.csv"
    final = out / "model.pt"
    run_id = _run_identity(cfg, manifest)
    if resume and ckpt.is_file():
        state = torch.load(ckpt, map_location=device, weights_only=False)
        if state.get("format") != WEIGHTS_FORMAT:
            raise NcdBenchError(
                f"{ckpt}: checkpoint format {state.get('format')}, but this version of "
                f"ncd-bench resumes format {WEIGHTS_FORMAT} only; train again without --resume "
                "(or finish the run with the ncd-bench version that started it)"
            )
        if state["config_hash"] != config_hash(cfg.model):
            raise NcdBenchError(f"{ckpt} is a checkpoint of another model config; use a new out")
        stored = state["run"]
        if stored != run_id:
            differ = differing_keys(stored, run_id)
            raise NcdBenchError(
                f"{ckpt} is a checkpoint of another training config ({', '.join(differ)} "
                "differ; only epochs and max_minutes may change on resume); use a new out"
            )
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        start_epoch, elapsed = state["epoch"], state["elapsed"]
        if start_epoch >= cfg.epochs and final.is_file():
            # Finished: the same bytes again (mining and benchmark folders key on its hash).
            log.info("%s is complete (%d epochs); nothing to train", out, start_epoch)
            return final
        _truncate_metrics(csv_path, start_epoch)  # rows written after the checkpoint (a crash)
        log.info("resumed %s at epoch %d", ckpt, start_epoch)
    else:  # a fresh run: nothing of an earlier run in this folder may be resumed or kept
        for stale in (ckpt, final, csv_path, out / "curves.png"):
            stale.unlink(missing_ok=True)
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    fieldnames = ["epoch", "lr", "seconds"] + [f"train_{k}" for k in LOGGED_TERMS]
    fieldnames += [f"val_{k}" for k in LOGGED_TERMS] + [
        "val_ncd_accuracy",
        "val_ncd_balanced_accuracy",
        "val_ncd_candidate_balanced_accuracy",
    ]
    if csv_path.exists():  # a resumed run keeps the columns it started with
        with csv_path.open() as fh:
            fieldnames = next(csv.reader(fh), fieldnames)
    _train_mode(model, cfg)
    t_start = time.time() - elapsed  # the run's clock, over every invocation
    t_invocation = time.time()  # max_minutes: this invocation's budget
    stopped_early = False
    for epoch in range(start_epoch, cfg.epochs):
        rng = np.random.default_rng([cfg.seed, 0, epoch])
        order = rng.permutation(len(train_scenes))
        sums: dict[str, float] = {}
        bar = tqdm(
            order, desc=f"epoch {epoch + 1}/{cfg.epochs}", unit="scene", disable=not progress
        )
        for j, i in enumerate(bar):
            step = epoch * len(train_scenes) + j
            for group in opt.param_groups:
                group["lr"] = _lr_at(cfg, step, total_steps)
            _, arrays, targets = train_scenes[i]
            out_terms = scene_loss(model, arrays, targets, cfg.loss, rng, device)
            loss = out_terms["total"]
            if not torch.isfinite(loss):
                raise NcdBenchError(f"non-finite loss at epoch {epoch + 1}, scene {i}: {out_terms}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
            opt.step()
            for k in LOGGED_TERMS:
                if k in out_terms:
                    sums[k] = sums.get(k, 0.0) + float(out_terms[k].detach())
            bar.set_postfix(
                loss=f"{float(loss.detach()):.3f}",
                ncd=f"{float(out_terms.get('collision_acc', 0)):.3f}",
            )
        row: dict[str, Any] = {
            "epoch": epoch + 1,
            "lr": opt.param_groups[0]["lr"],
            "seconds": round(time.time() - t_start, 1),
        }
        row.update({f"train_{k}": v / len(train_scenes) for k, v in sums.items()})
        if val:
            row.update(_validate(model, val, cfg, device))
        new = not csv_path.exists()
        with csv_path.open("a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=fieldnames, extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow(row)
        _plot(csv_path, out / "curves.png")
        _save_checkpoint(
            ckpt,
            {
                "model": model.state_dict(),
                "optimizer": opt.state_dict(),
                "epoch": epoch + 1,
                "elapsed": time.time() - t_start,
                "format": WEIGHTS_FORMAT,
                "config": cfg.model.to_dict(),
                "config_hash": config_hash(cfg.model),
                "run": run_id,
            },
        )
        log.info(
            "epoch %d: %s",
            epoch + 1,
            {k: round(v, 4) for k, v in row.items() if isinstance(v, float)},
        )
        if cfg.max_minutes is not None and (time.time() - t_invocation) / 60 > cfg.max_minutes:
            stopped_early = epoch + 1 < cfg.epochs
            break
    with csv_path.open() as fh:
        last = list(csv.DictReader(fh))[-1]
    meta = {
        "trained_epochs": int(last["epoch"]),
        "planned_epochs": cfg.epochs,
        "stopped_early": stopped_early,
        "wall_seconds": round(time.time() - t_start, 1),
        "machine": f"{platform.machine()}, {torch.get_num_threads()} threads, {device}",
        "torch": str(torch.__version__),
        "train_scenes": len(train_scenes),
        "val_scenes": len(val),
        "data": {k: manifest.get(k) for k in ("task", "fingerprint", "novel_objects", "totals")},
        "init": None
        if init_meta is None
        else {
            "path": cfg.init,
            **{k: init_meta.get(k) for k in ("trained_epochs", "train_config")},
        },
        "train_config": cfg.to_dict(),
        "final_metrics": {k: float(v) for k, v in last.items() if v not in ("", None)},
    }
    save_model(final, model, meta)
    return final
