"""Does the operation head tell in-plane angles apart? A diagnostic on held-out shards.

For seeds on objects, at each seed's teacher view (the labelled views, as in training), compare
the operation head's best angle (depth 1 cm, among the angles that have labels) with the labels'
best angle there. Prints, over the seeds with at least 6 labelled angles whose label qualities
differ: how often the head's choice is a best label angle, how often always answering angle 0
would be (the labels' most common good angle), and the mean correlation of the head's per-angle
scores with the label qualities.

Usage::

    .venv/bin/python bench/angle_choice.py [WEIGHTS ...] [--data data/train_scenes-test-seen]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ncd_bench.datagen import load_shard
from ncd_bench.models.network import InferenceConfig, load_model
from ncd_bench.models.policy import default_weights
from ncd_bench.models.targets import SceneTargets

MIN_ANGLES = 6  # labelled angles a seed needs to count
DEPTH = 0  # the 1 cm depth bin, the labels' most common


def angle_choice(weights: Path, data: Path, scenes: int, seeds: int) -> dict[str, float]:
    model, _ = load_model(weights)
    heads = model.heads
    hits, zero_hits, corr = [], [], []
    for path in sorted(data.glob("scene_*.npz"))[:scenes]:
        arrays = load_shard(path)
        targets = SceneTargets(arrays, heads.cfg)
        rng = np.random.default_rng(0)
        n = len(arrays["points"])
        keep = np.sort(rng.choice(n, min(n, InferenceConfig.num_points), replace=False))
        pts, nrm = arrays["points"][keep], arrays["normals"][keep]
        on_object = np.nonzero(arrays["objectness"][keep] > 0.5)[0]
        seed_idx = rng.choice(on_object, min(seeds, len(on_object)), replace=False)
        tg = targets.seeds(pts, seed_idx, rng)
        p, nn_ = torch.from_numpy(pts), torch.from_numpy(nrm)
        with torch.no_grad():
            feats = heads.point_features(model.fields(p, nn_), p, nn_)
            approach = -heads.views[torch.from_numpy(tg.teacher_view)]
            score, _, _ = heads.operate(p, nn_, p[seed_idx], approach, feats[seed_idx])
        pred = score.numpy()[:, :, DEPTH]
        label, mask = tg.score[:, :, DEPTH], tg.score_mask[:, :, DEPTH]
        for j in range(len(seed_idx)):
            m = mask[j]
            if m.sum() < MIN_ANGLES or not m[0] or label[j][m].std() <= 0.05:
                continue
            best = label[j][m].max()
            hits.append(label[j][np.argmax(np.where(m, pred[j], -np.inf))] >= best - 1e-6)
            zero_hits.append(label[j][0] >= best - 1e-6)
            corr.append(np.corrcoef(pred[j][m], label[j][m])[0, 1])
    return {
        "seeds": len(hits),
        "head_best_angle_right": float(np.mean(hits)),
        "angle_0_right": float(np.mean(zero_hits)),
        "mean_correlation": float(np.nanmean(corr)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("weights", type=Path, nargs="*")
    parser.add_argument("--data", type=Path, default=Path("data/train_scenes-test-seen"))
    parser.add_argument("--scenes", type=int, default=12)
    parser.add_argument("--seeds", type=int, default=256)
    args = parser.parse_args()
    print(
        "| weights | seeds | head's best angle is a best label angle | angle 0 is | correlation |"
    )
    print("|---|---|---|---|---|")
    for w in args.weights or [default_weights()]:
        r = angle_choice(w, args.data, args.scenes, args.seeds)
        print(
            f"| {w} | {r['seeds']} | {100 * r['head_best_angle_right']:.1f}% | "
            f"{100 * r['angle_0_right']:.1f}% | {r['mean_correlation']:.2f} |"
        )


if __name__ == "__main__":
    main()
