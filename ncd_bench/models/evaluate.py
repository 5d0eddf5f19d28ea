"""Evaluations of the learned NCD (issue 5, evaluations 1 and 2).

:func:`evaluate_ncd`: the NCD ``f(z, G) > 0.5`` against the exact collision label ``C(P, G) > 0``
on held-out datagen shards (``ncd-bench datagen TASK --split test-seen`` / ``test-novel``): the
labels come from the complete scene geometry, the NCD sees only the observed (fused, noisy)
cloud. Positive class = *collides*. Metrics per split and per pair kind: accuracy, balanced accuracy,
precision, recall, AUROC. Kinds:

* ``surface``: the shards' grasps sampled around the observed surface (half of them collide);
* ``near_miss``: the shards' near-miss pairs, a free and a colliding grasp at most 0.5 mm /
  0.5 deg apart across the label's flip: below the cloud's resolution (3 mm voxels, mm noise),
  so no detector on the observed cloud can tell them apart (they are there to teach the
  boundary);
* ``all``: both together, as training sees them;
* ``candidates``: the grasps NCD judges in use, i.e. every candidate the detector proposes on
  the shard's cloud (before NMS), labelled by the exact check on the complete geometry of the
  scene, rebuilt from the shard's seed (:func:`~ncd_bench.shard_scenes.shard_collision_points`);
* ``candidates_clear_1mm`` / ``_2mm``: those candidates whose label is not decided within 1 / 2
  mm of the gripper's surface, i.e. that keep it with the GSR shrunk (colliding ones) or grown
  (free ones) by that much on every face (:func:`~ncd_bench.gsr.grown_gsr`). The cloud's
  depth noise is about 1 mm (sigma) at the cameras' range and its voxels are 3 mm, so a
  collision of a millimetre or a clearance of one is below what the observation can show;
  these rows say how much of the candidates' error lies there.

For reference the same metrics are given for the exact check run on the *observed* cloud
(``exact_on_observed_cloud``: what a policy without ground truth can compute, which misses what
the cameras did not see) and, on the candidates' rows, on the same views captured again
without depth noise (``exact_on_noise_free_cloud``, :func:`~ncd_bench.shard_scenes.shard_reference`):
what the cameras' viewpoints and the fusion alone leave out, a bound that noise-free sensing
with this camera set-up would still have (a learned NCD can beat it only by guessing the unseen).

Speed (NCD against the exact check, full planning) is measured by ``bench/bench_ncd.py``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.stats import rankdata
from tqdm import tqdm

from ncd_bench.collision import PointIndex, region_collides
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.grasp import GraspBatch
from ncd_bench.models.network import NCDGraspNet
from ncd_bench.shards import load_shard

__all__ = ["CLEAR_MARGINS", "binary_metrics", "evaluate_ncd", "ncd_probabilities"]

#: Margins [m] of the ``candidates_clear_*`` rows (module docstring).
CLEAR_MARGINS = (0.001, 0.002)


def binary_metrics(
    truth: np.ndarray, score: np.ndarray, threshold: float = 0.5
) -> dict[str, float]:
    """Metrics of ``score > threshold`` predicting the boolean ``truth`` (positive = True).

    AUROC is the Mann-Whitney statistic of ``score`` (ties count half); NaN with one class.
    """
    truth = np.asarray(truth, dtype=bool)
    score = np.asarray(score, dtype=np.float64)
    pred = score > threshold
    tp = int((pred & truth).sum())
    tn = int((~pred & ~truth).sum())
    fp = int((pred & ~truth).sum())
    fn = int((~pred & truth).sum())
    n_pos, n_neg = tp + fn, tn + fp
    recall = tp / n_pos if n_pos else float("nan")
    specificity = tn / n_neg if n_neg else float("nan")
    if n_pos and n_neg:
        ranks = rankdata(score)
        auroc = (ranks[truth].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg)
    else:
        auroc = float("nan")
    return {
        "n": int(len(truth)),
        "positives": n_pos,
        "accuracy": (tp + tn) / max(len(truth), 1),
        "balanced_accuracy": 0.5 * (recall + specificity),
        "precision": tp / (tp + fp) if tp + fp else float("nan"),
        "recall": recall,
        "specificity": specificity,
        "auroc": float(auroc),
    }


@torch.no_grad()
def ncd_probabilities(
    model: NCDGraspNet, points: np.ndarray, normals: np.ndarray, grasps: np.ndarray
) -> np.ndarray:
    """Collision-free probabilities ``f`` of ``(M, 9)`` grasps in the scene of a cloud."""
    p = torch.from_numpy(np.asarray(points, dtype=np.float32))
    n = torch.from_numpy(np.asarray(normals, dtype=np.float32))
    fields = model.fields(p, n)
    cloud = model.evidence_cloud(points) if model.cfg.ncd_evidence else None
    g = torch.from_numpy(np.asarray(grasps, dtype=np.float32))
    out = [torch.sigmoid(model.ncd(fields, g[i : i + 8192], cloud)) for i in range(0, len(g), 8192)]
    return torch.cat(out).numpy() if out else np.zeros(0)


def evaluate_ncd(
    model: NCDGraspNet,
    splits: Mapping[str, Path],
    out: Path | None = None,
    max_scenes: int | None = None,
    progress: bool = True,
    candidates: bool = True,
) -> dict[str, Any]:
    """NCD vs the exact labels on held-out shards (module docstring).

    Args:
        model: the trained network (eval mode).
        splits: split name -> folder of datagen shards.
        out: write ``ncd_eval.json`` and ``ncd_eval.md`` here.
        max_scenes: at most this many shards per split.
        candidates: also evaluate on the detector's candidates (rebuilds each scene, a few
            seconds per shard).
    """
    # the scenes are rebuilt in the simulator: imported here, not with this module (training
    # reads binary_metrics from it without MuJoCo)
    from ncd_bench.shard_scenes import shard_collision_points, shard_reference

    results: dict[str, Any] = {}
    for split, folder in splits.items():
        files = sorted(Path(folder).glob("scene_*.npz"))[:max_scenes]
        if not files:
            raise NcdBenchError(
                f"no shards in {folder} for split {split} (make them with ncd-bench datagen "
                "TASK --split test-seen/test-novel)"
            )
        truth, f_all, exact_obs, near = [], [], [], []
        cand: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        region = model.cfg.ncd_region
        for path in tqdm(files, desc=f"NCD eval {split}", disable=not progress, leave=False):
            a = load_shard(path)
            index = int(path.stem.split("_")[1])
            complete, noise_free = None, None
            if candidates:
                ref = shard_reference(folder, index)
                complete, noise_free = PointIndex(ref.collision_points), ref.noise_free_cloud
                cand.append(_candidate_pairs(model, a, complete, noise_free))
            elif region != "gsr":
                complete = PointIndex(shard_collision_points(folder, index))
            f = ncd_probabilities(model, a["points"], a["normals"], a["ncd_grasps"])
            if region == "gsr":
                truth.append(a["ncd_collision"] == 1)
            else:  # the shard's labels are the GSR's: add the housing's
                pairs = GraspBatch.from_array(a["ncd_grasps"])
                truth.append(region_collides(complete, pairs, region))
            f_all.append(f)
            exact_obs.append(
                region_collides(
                    a["points"].astype(np.float64), GraspBatch.from_array(a["ncd_grasps"]), region
                )
            )
            near.append(a["ncd_near_miss"] == 1)
        t, f, e, nm = (np.concatenate(x) for x in (truth, f_all, exact_obs, near))
        entry: dict[str, Any] = {"scenes": len(files), "region": region}
        for kind, sel in (("all", np.ones_like(t)), ("surface", ~nm), ("near_miss", nm)):
            entry[kind] = {
                "ncd": binary_metrics(t[sel], 1.0 - f[sel]),
                "exact_on_observed_cloud": binary_metrics(t[sel], e[sel].astype(np.float64)),
            }
        if cand:
            ct, cf, ce, cn, *clear = (np.concatenate(x) for x in zip(*cand))
            for kind, sel in [("candidates", np.ones_like(ct))] + [
                (f"candidates_clear_{round(1000 * m)}mm", c)
                for m, c in zip(CLEAR_MARGINS, clear, strict=True)
            ]:
                entry[kind] = {
                    "ncd": binary_metrics(ct[sel], 1.0 - cf[sel]),
                    "exact_on_observed_cloud": binary_metrics(ct[sel], ce[sel].astype(np.float64)),
                    "exact_on_noise_free_cloud": binary_metrics(
                        ct[sel], cn[sel].astype(np.float64)
                    ),
                }
        results[split] = entry
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "ncd_eval.json").write_text(json.dumps(results, indent=2))
        (out / "ncd_eval.md").write_text(ncd_eval_markdown(results))
    return results


def _candidate_pairs(
    model: NCDGraspNet,
    arrays: dict[str, np.ndarray],
    complete: PointIndex,
    noise_free: np.ndarray,
) -> tuple[np.ndarray, ...]:
    """(truth on the complete geometry, NCD f, exact check on the observed cloud, exact check
    on the noise-free cloud of the same views, then one "label clear of the boundary" mask per
    :data:`CLEAR_MARGINS`) of every candidate the detector proposes on a shard's cloud, all in
    the model's collision region."""
    plan = model.plan(arrays["points"], arrays["normals"], use_ncd=True)
    grasps = plan.candidates
    if len(grasps) == 0:
        return (np.zeros(0, bool), np.zeros(0), np.zeros(0, bool), np.zeros(0, bool)) + tuple(
            np.zeros(0, bool) for _ in CLEAR_MARGINS
        )
    region = model.cfg.ncd_region
    truth = region_collides(complete, grasps, region)
    observed = region_collides(arrays["points"].astype(np.float64), grasps, region)
    without_noise = region_collides(noise_free, grasps, region)
    clear = []
    for margin in CLEAR_MARGINS:
        shrunk = region_collides(complete, grasps, region, grow=-margin)
        grown = region_collides(complete, grasps, region, grow=margin)
        clear.append(np.where(truth, shrunk, ~grown))
    return (truth, np.asarray(plan.f, dtype=np.float64), observed, without_noise, *clear)


def ncd_eval_markdown(results: Mapping[str, Any]) -> str:
    """The results of :func:`evaluate_ncd` as a Markdown table."""
    lines = [
        "| split | pairs | detector | balanced acc. | accuracy | precision | recall | AUROC |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for split, entry in results.items():
        for kind in ("all", "surface", "near_miss", "candidates") + tuple(
            f"candidates_clear_{round(1000 * m)}mm" for m in CLEAR_MARGINS
        ):
            if kind not in entry:
                continue
            for det, label in (
                ("ncd", "NCD f(z, G)"),
                ("exact_on_observed_cloud", "exact C(P_obs, G)"),
                ("exact_on_noise_free_cloud", "exact C(P_obs without noise, G)"),
            ):
                if det not in entry[kind]:
                    continue
                m = entry[kind][det]
                auroc = "" if det != "ncd" else f"{m['auroc']:.3f}"
                lines.append(
                    f"| {split} ({entry['scenes']} scenes) | {kind} ({m['n']}) | {label} | "
                    f"{100 * m['balanced_accuracy']:.1f}% | {100 * m['accuracy']:.1f}% | "
                    f"{100 * m['precision']:.1f}% | {100 * m['recall']:.1f}% | {auroc} |"
                )
    lines.append("")
    lines.append(
        "Positive class: the grasp collides (exact C(P, G) > 0 on the complete scene geometry; "
        "for an NCD of the `body` region, a point in the GSR or the palm housing). NCD and the "
        "exact check on the observed cloud both see only the fused camera cloud; the exact "
        "check without noise sees the same views captured again without depth noise (the "
        "candidates' rows): what occlusion and fusion alone leave out."
    )
    return "\n".join(lines) + "\n"
