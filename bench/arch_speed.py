"""Planning time of network size variants, before training any of them.

Time does not depend on the weights' values, so each variant is built with seeded random weights
and planned on the clouds of held-out shards through the same ``NCDGraspNet.plan`` as the
policies. Random weights would pick few seeds, so every point counts as a candidate here
(objectness and graspness thresholds off): each plan runs the full 256 seeds x 1 view and the
NCD on 1,024 candidates, like the shipped weights on a cluttered scene. Variants run in turn,
scene by scene, so a change of the host's speed hits them all alike; medians per stage.

With ``--train`` it times one training step instead (eq. 16's loss on a shard, its backward
pass and an Adam step, the work of one scene in ``ncd-bench train``), the cost that sets the
training time.

Usage::

    .venv/bin/python bench/arch_speed.py [--data data/train_scenes-test-seen] [--scenes 8]
        [--repeats 3] [--threads 2] [--variants shipped small ...] [--train]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from ncd_bench.datagen import load_shard
from ncd_bench.models.detector import DetectorConfig
from ncd_bench.models.losses import LossConfig, scene_loss
from ncd_bench.models.network import InferenceConfig, ModelConfig, NCDGraspNet
from ncd_bench.models.targets import SceneTargets

#: The sizes of the weights shipped so far (spelt out: the defaults may move on).
_SHIPPED = ModelConfig(
    detector=DetectorConfig(local_hidden=64, local_channels=128, op_hidden=256),
    light_decoder=False,
)
_SMALL_HEADS = dataclasses.replace(
    _SHIPPED.detector, local_hidden=32, local_channels=64, op_hidden=128
)

#: name -> (what it changes, the config)
VARIANTS: dict[str, tuple[str, ModelConfig]] = {
    "shipped": ("the shipped weights' sizes", _SHIPPED),
    "op128": (
        "operation head hidden 256 -> 128",
        dataclasses.replace(
            _SHIPPED, detector=dataclasses.replace(_SHIPPED.detector, op_hidden=128)
        ),
    ),
    "small-heads": (
        "cylinder PointNet 6-64-128 -> 6-32-64, operation head hidden 128",
        dataclasses.replace(_SHIPPED, detector=_SMALL_HEADS),
    ),
    "light-decoder": (
        "the U-Net's light decoder",
        dataclasses.replace(_SHIPPED, light_decoder=True),
    ),
    "small-light": (
        "small-heads + light-decoder",
        dataclasses.replace(_SHIPPED, detector=_SMALL_HEADS, light_decoder=True),
    ),
    "small-light-k32": (
        "small-light, 32 grouped points per cylinder",
        dataclasses.replace(
            _SHIPPED,
            detector=dataclasses.replace(_SMALL_HEADS, cylinder_samples=32),
            light_decoder=True,
        ),
    ),
}

#: Every point a candidate: random weights plan as many seeds as trained ones on clutter.
ALL_CANDIDATES = InferenceConfig(objectness_threshold=-1.0, graspness_threshold=-float("inf"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=Path("data/train_scenes-test-seen"))
    parser.add_argument("--scenes", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--train", action="store_true", help="time training steps instead")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    shards = sorted(args.data.glob("scene_*.npz"))[: args.scenes]
    if not shards:
        raise SystemExit(f"no shards in {args.data} (ncd-bench datagen ... --split test-seen)")
    models = {}
    for name in args.variants:
        torch.manual_seed(0)
        models[name] = NCDGraspNet(VARIANTS[name][1]).eval()
    if args.train:
        _time_training(models, shards, args.repeats, args.threads)
        return
    times: dict[str, dict[str, list[float]]] = {n: {} for n in models}
    for path in shards:
        arrays = load_shard(path)
        for _ in range(args.repeats):
            for name, model in models.items():
                plan = model.plan(arrays["points"], arrays["normals"], cfg=ALL_CANDIDATES)
                for stage, t in plan.timings.items():
                    times[name].setdefault(stage, []).append(t * 1e3)
    stages = list(next(iter(times.values())))
    params = {n: sum(p.numel() for p in m.parameters()) for n, m in models.items()}
    print(f"torch threads {args.threads}; {len(shards)} scenes x {args.repeats}; median ms\n")
    print("| variant | what changes | parameters | " + " | ".join(stages) + " |")
    print("|---|---|---|" + "---|" * len(stages))
    for name in models:
        cells = [f"{statistics.median(times[name][s]):.1f}" for s in stages]
        print(f"| {name} | {VARIANTS[name][0]} | {params[name]:,} | " + " | ".join(cells) + " |")


def _time_training(
    models: dict[str, NCDGraspNet], shards: list[Path], repeats: int, threads: int
) -> None:
    """Median seconds of one training step per variant (variants in turn, scene by scene)."""
    loss_cfg = LossConfig()
    optims = {n: torch.optim.Adam(m.parameters(), lr=1e-4) for n, m in models.items()}
    times: dict[str, list[float]] = {n: [] for n in models}
    for path in shards:
        arrays = load_shard(path)
        for name, model in models.items():
            targets = SceneTargets(arrays, model.cfg.detector)
            model.train()
            for r in range(repeats):
                t0 = time.perf_counter()
                loss = scene_loss(model, arrays, targets, loss_cfg, np.random.default_rng(r))
                optims[name].zero_grad()
                loss["total"].backward()
                optims[name].step()
                times[name].append(time.perf_counter() - t0)
    print(f"torch threads {threads}; {len(shards)} scenes x {repeats}; seconds per training step\n")
    print("| variant | what changes | median s / step | vs first |")
    print("|---|---|---|---|")
    first = statistics.median(next(iter(times.values())))
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"| {name} | {VARIANTS[name][0]} | {med:.2f} | {med / first:.2f} |")


if __name__ == "__main__":
    main()
