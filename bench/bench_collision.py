"""Throughput of the exact GSR collision function (``ncd_bench.collision``).

Builds a seeded synthetic clutter cloud (a table plane with boxes and cylinders on it, surface
points uniform by area), samples grasps around object surface points, and prints grasps/s of
the NumPy and torch paths (median of the repeats; the machine may be shared) as a Markdown
table. The NumPy path is timed twice: called with the raw points, so that every call redoes
the per-cloud work (sorting the points, building the patches), and called with a
``PointIndex`` built once per scene (its build time is printed above the table, and is not in
that column). Every run also checks that all paths return the same counts, and that the
culled NumPy path equals the dense one (every grasp-point pair) on the first grasps.

Usage::

    .venv/bin/python bench/bench_collision.py [--points 20000] [--sizes 1000 10000 100000]
        [--repeats 5] [--torch-threads N] [--no-torch]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable

import numpy as np
import torch

from ncd_bench.collision import (
    DEFAULT_EMPTY_MIN_POINTS,
    PointIndex,
    gsr_counts,
    gsr_counts_torch,
)
from ncd_bench.grasp import GraspBatch
from ncd_bench.gripper import DEPTH_RANGE, MAX_WIDTH

# Scene layout [m]: a square table and objects scattered on its central part.
_TABLE_HALF = 0.3
_OBJECT_AREA_HALF = 0.2
_MIN_OBJECT_GAP = 0.09


def clutter_cloud(
    n_points: int, n_objects: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surface points of a table with boxes and cylinders, uniform by area.

    Returns:
        ``(points, normals, object_ids)``; id 0 is the table.
    """
    # Each patch: (area, sampler(k) -> (points, normals)).
    patches: list[tuple[float, Callable[[int], tuple[np.ndarray, np.ndarray]]]] = []

    def table(k: int) -> tuple[np.ndarray, np.ndarray]:
        p = np.column_stack([rng.uniform(-_TABLE_HALF, _TABLE_HALF, (k, 2)), np.zeros(k)])
        return p, np.tile([0.0, 0.0, 1.0], (k, 1))

    patches.append(((2 * _TABLE_HALF) ** 2, table))
    owners = [0]
    centers: list[np.ndarray] = []
    while len(centers) < n_objects:
        c = rng.uniform(-_OBJECT_AREA_HALF, _OBJECT_AREA_HALF, 2)
        if all(np.linalg.norm(c - o) > _MIN_OBJECT_GAP for o in centers):
            centers.append(c)
    for i, c in enumerate(centers, start=1):
        if i % 2:
            patches += _box_patches(c, rng)
            owners += [i] * 5
        else:
            patches += _cylinder_patches(c, rng)
            owners += [i] * 2
    areas = np.array([a for a, _ in patches])
    counts = rng.multinomial(n_points, areas / areas.sum())
    pts, nrm, ids = [], [], []
    for (_, sample), k, owner in zip(patches, counts, owners, strict=True):
        p, n = sample(int(k))
        pts.append(p)
        nrm.append(n)
        ids.append(np.full(int(k), owner))
    return np.concatenate(pts), np.concatenate(nrm), np.concatenate(ids)


def _box_patches(
    c: np.ndarray, rng: np.random.Generator
) -> list[tuple[float, Callable[[int], tuple[np.ndarray, np.ndarray]]]]:
    """The five visible faces of a box standing on the table, yawed at random."""
    half = rng.uniform([0.02, 0.02, 0.03], [0.04, 0.04, 0.08])
    yaw = rng.uniform(0, np.pi)
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    out = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            if axis == 2 and sign < 0:
                continue  # the bottom face rests on the table
            other = [a for a in range(3) if a != axis]

            def face(k: int, axis: int = axis, sign: float = sign, other: list[int] = other):
                local = np.zeros((k, 3))
                local[:, axis] = sign * half[axis]
                local[:, other] = rng.uniform(-1, 1, (k, 2)) * half[other]
                local[:, 2] += half[2]
                normal = np.zeros((k, 3))
                normal[:, axis] = sign
                return local @ rot.T + [c[0], c[1], 0.0], normal @ rot.T

            out.append((4 * half[other[0]] * half[other[1]], face))
    return out


def _cylinder_patches(
    c: np.ndarray, rng: np.random.Generator
) -> list[tuple[float, Callable[[int], tuple[np.ndarray, np.ndarray]]]]:
    """Side and top of an upright cylinder."""
    r, h = rng.uniform(0.02, 0.04), rng.uniform(0.05, 0.15)

    def side(k: int) -> tuple[np.ndarray, np.ndarray]:
        t = rng.uniform(0, 2 * np.pi, k)
        n = np.column_stack([np.cos(t), np.sin(t), np.zeros(k)])
        return np.column_stack([c[0] + r * n[:, 0], c[1] + r * n[:, 1], rng.uniform(0, h, k)]), n

    def top(k: int) -> tuple[np.ndarray, np.ndarray]:
        t, rr = rng.uniform(0, 2 * np.pi, k), r * np.sqrt(rng.uniform(0, 1, k))
        p = np.column_stack([c[0] + rr * np.cos(t), c[1] + rr * np.sin(t), np.full(k, h)])
        return p, np.tile([0.0, 0.0, 1.0], (k, 1))

    return [(2 * np.pi * r * h, side), (np.pi * r * r, top)]


def sample_grasps(
    points: np.ndarray, normals: np.ndarray, ids: np.ndarray, m: int, rng: np.random.Generator
) -> GraspBatch:
    """Grasps around object surface points, approaching against the surface normal +- noise."""
    i = rng.choice(np.flatnonzero(ids > 0), m)
    v = -normals[i] + rng.normal(0, 0.3, (m, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    centers = points[i] + v * rng.uniform(0.0, 0.03, (m, 1))
    a = np.column_stack(
        [
            centers,
            v,
            rng.uniform(-np.pi, np.pi, m),
            rng.uniform(0.02, MAX_WIDTH, m),
            rng.uniform(*DEPTH_RANGE, m),
        ]
    )
    return GraspBatch.from_array(a, object_ids=ids[i])


def time_runs(fn: Callable[[], object], repeats: int) -> tuple[float, float, object]:
    """Median and best wall time of ``repeats`` calls, and the last result."""
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), min(times), out


#: Grasps of each size checked against the dense path (every pair; cost grows with this).
_DENSE_CHECK = 200


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=20_000)
    parser.add_argument("--objects", type=int, default=10)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 100_000])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--torch-threads", type=int, default=None, help="torch CPU threads (default: torch's)"
    )
    parser.add_argument("--no-torch", action="store_true", help="time the NumPy path only")
    args = parser.parse_args()
    if args.torch_threads is not None:
        torch.set_num_threads(args.torch_threads)  # this script's process only

    rng = np.random.default_rng(args.seed)
    points, normals, ids = clutter_cloud(args.points, args.objects, rng)
    points_t = torch.from_numpy(points)
    print(
        f"{len(points)} points ({(ids == 0).mean():.0%} table, {args.objects} objects), "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"torch {torch.__version__} with {torch.get_num_threads()} threads; "
        f"median (best) of {args.repeats}\n"
    )
    gsr_counts(points, sample_grasps(points, normals, ids, 64, rng))  # warm-up (imports, caches)
    t_index, best_index, index = time_runs(lambda: PointIndex(points), max(args.repeats, 11))
    print(
        f"PointIndex build (once per scene, not in the index column): {t_index * 1e3:.1f} ms "
        f"({best_index * 1e3:.1f} ms)\n"
    )
    print(
        "| M | NumPy grasps/s, raw points (per-cloud work in every call) "
        "| NumPy grasps/s, PointIndex built once per scene | torch grasps/s "
        "| NumPy raw [s] | NumPy index [s] | torch [s] | collide | empty |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for m in args.sizes:
        grasps = sample_grasps(points, normals, ids, m, rng)
        grasps_t = torch.from_numpy(grasps.to_array())
        t_np, best_np, counts = time_runs(lambda g=grasps: gsr_counts(points, g), args.repeats)
        t_ix, best_ix, counts_ix = time_runs(lambda g=grasps: gsr_counts(index, g), args.repeats)
        for a, b in zip(counts, counts_ix, strict=True):  # type: ignore[call-overload]
            if not np.array_equal(a, b):
                raise RuntimeError(f"raw-points and PointIndex counts differ at M={m}")
        head = grasps[: min(m, _DENSE_CHECK)]
        dense = gsr_counts(points, head, method="dense")
        if not np.array_equal(counts.collisions[: len(head)], dense.collisions):  # type: ignore[union-attr]
            raise RuntimeError(f"culled and dense counts differ at M={m}")
        torch_rate, torch_time = "-", "-"
        if not args.no_torch:
            t_torch, best_torch, counts_t = time_runs(
                lambda g=grasps_t: gsr_counts_torch(points_t, g), args.repeats
            )
            if not np.array_equal(counts.collisions, counts_t[0].numpy()):  # type: ignore[union-attr,index]
                raise RuntimeError(f"NumPy and torch counts differ at M={m}")
            torch_rate = f"{m / t_torch:,.0f} ({m / best_torch:,.0f})"
            torch_time = f"{t_torch:.3f}"
        collide = (counts.collisions > 0).mean()  # type: ignore[union-attr]
        empty = (counts.closing < DEFAULT_EMPTY_MIN_POINTS).mean()  # type: ignore[union-attr]
        print(
            f"| {m:,} | {m / t_np:,.0f} ({m / best_np:,.0f}) | {m / t_ix:,.0f} ({m / best_ix:,.0f}) "
            f"| {torch_rate} | {t_np:.3f} | {t_ix:.3f} | {torch_time} | {collide:.0%} "
            f"| {empty:.0%} |"
        )


if __name__ == "__main__":
    main()
