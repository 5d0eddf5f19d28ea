"""Speed and statistics of the analytic grasp labels (``ncd_bench.labels``) on real scenes.

Generates clutter scenes of a task (default ``real_robot_table``: 5 objects), labels each with
:func:`ncd_bench.labels.label_scene` and prints, as Markdown: the candidates and seconds per
scene (split into candidate generation, collision and emptiness), then the share of force-closure,
colliding and good (force closure, collision-free, not empty) grasps at every friction level.
With ``--check`` it also verifies, on a random subset, that the early-exit collision test equals
``grasp_collides`` on all points and that :func:`evaluate_grasps` reproduces the labels.

Usage::

    MUJOCO_GL=egl .venv/bin/python bench/bench_labels.py [--scenes 1] [--seed 0] [--check]
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from ncd_bench import labels as lab  # noqa: E402
from ncd_bench.collision import grasp_collides  # noqa: E402
from ncd_bench.config import load_task  # noqa: E402
from ncd_bench.label_candidates import scene_candidates  # noqa: E402
from ncd_bench.scene import generate_scene, resolve_object_set  # noqa: E402
from ncd_bench.scene_collision import SceneCollider, empty_on_objects  # noqa: E402


def label_timed(
    geometry: lab.SceneGeometry, cfg: lab.LabelConfig, rng: np.random.Generator
) -> tuple[lab.GraspLabels, dict[str, float]]:
    """:func:`label_scene`, step by step, with the seconds of each step.

    Same calls in the same order as ``label_scene``, so the labels are identical to it.
    """
    t0 = time.perf_counter()
    grasps, mu = scene_candidates(geometry, cfg, rng)
    t1 = time.perf_counter()
    parts = geometry._collision_parts(cfg.collision_spacing, cfg.table_margin, cfg.collision_seed)
    collision = SceneCollider(parts, geometry.table_z, cfg.spec)(grasps)
    t2 = time.perf_counter()
    hint = lab._mesh_index(geometry, grasps)
    empty = empty_on_objects(parts, grasps, cfg.spec, cfg.empty_min_points, hint)
    t3 = time.perf_counter()
    times = dict(candidates=t1 - t0, collision=t2 - t1, empty=t3 - t2, total=t3 - t0)
    times["points"] = float(sum(len(p) for p in parts.objects) + len(parts.table))
    return lab.GraspLabels(grasps, mu, collision, empty, cfg.mu_levels), times


def check(geometry: lab.SceneGeometry, labels: lab.GraspLabels, cfg: lab.LabelConfig) -> str:
    """Exactness checks on a random subset; returns a one-line summary."""
    rng = np.random.default_rng(0)
    sub = rng.choice(len(labels), min(3000, len(labels)), replace=False)
    grasps = labels.grasps[sub]
    points = geometry.collision_points(
        cfg.collision_spacing, table_margin=cfg.table_margin, seed=cfg.collision_seed
    )
    exact = grasp_collides(points, grasps, cfg.spec)
    ev = lab.evaluate_grasps(grasps, geometry, cfg)
    same_obj = ev.object_ids == labels.object_ids[sub]
    fast_ok = np.array_equal(exact, labels.collision[sub])
    return (
        f"collision == grasp_collides on all points: {fast_ok}; "
        f"evaluate_grasps: collision equal {np.array_equal(ev.collision, labels.collision[sub])}, "
        f"mu equal on {np.mean(ev.mu[same_obj] == labels.mu[sub][same_obj]):.4f} of the "
        f"{same_obj.mean():.4f} with the same object"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="real_robot_table")
    parser.add_argument("--scenes", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0, help="first scene seed")
    parser.add_argument("--point-spacing", type=float, default=None)
    parser.add_argument("--views-per-point", type=int, default=None)
    parser.add_argument("--check", action="store_true", help="verify exactness on a subset")
    args = parser.parse_args()

    cfg = lab.LabelConfig()
    if args.point_spacing is not None:
        cfg = replace(cfg, point_spacing=args.point_spacing)
    if args.views_per_point is not None:
        cfg = replace(cfg, views_per_point=args.views_per_point)
    task = load_task(args.task)
    print(
        f"Labels: task `{task.name}` ({resolve_object_set(task)} objects), "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"point spacing {cfg.point_spacing} m, {cfg.views_per_point} of {cfg.num_views} views "
        f"per point (<= {np.degrees(cfg.max_view_angle):.0f} deg), {cfg.num_angles} angles, "
        f"depths {cfg.depths}, collision spacing {cfg.collision_spacing} m\n"
    )
    print(
        "| seed | objects | candidates | points | candidates [s] | collision [s] "
        "| empty [s] | total [s] | candidates/s |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    all_labels = []
    notes = []
    for seed in range(args.seed, args.seed + args.scenes):
        scene = generate_scene(task, seed)
        geometry = scene.geometry()
        labels, t = label_timed(geometry, cfg, np.random.default_rng(seed))
        all_labels.append(labels)
        print(
            f"| {seed} | {len(geometry.meshes)} | {len(labels)} | {int(t['points'])} "
            f"| {t['candidates']:.2f} | {t['collision']:.2f} | {t['empty']:.2f} "
            f"| {t['total']:.2f} | {len(labels) / t['total']:.0f} |"
        )
        if args.check:
            notes.append(f"seed {seed}: {check(geometry, labels, cfg)}")

    mu = np.concatenate([x.mu for x in all_labels])
    collision = np.concatenate([x.collision for x in all_labels])
    empty = np.concatenate([x.empty for x in all_labels])
    n = len(mu)
    print(
        f"\nAll scenes: {n} candidates, {collision.mean():.1%} colliding, "
        f"{empty.mean():.1%} empty, {(~collision & ~empty).sum()} collision-free.\n"
    )
    print("| mu | force closure | good (fc, free, not empty) | good count |")
    print("|---:|---:|---:|---:|")
    for level in cfg.mu_levels:
        fc = (mu > 0) & (mu <= level + 1e-6)
        good = fc & ~collision & ~empty
        print(f"| {level:.1f} | {fc.mean():.1%} | {good.mean():.2%} | {good.sum()} |")
    for line in notes:
        print(f"\n{line}")


if __name__ == "__main__":
    main()
