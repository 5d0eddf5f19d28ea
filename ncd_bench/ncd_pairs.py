"""The training pairs of Neural Collision Detection (NCD): grasps with their exact collision label.

What a datagen shard (:mod:`ncd_bench.datagen`, step 4) stores as ``ncd_grasps`` /
``ncd_collision`` / ``ncd_near_miss``: pairs ``(G, C(P, G) > 0)``, labelled with the exact
collision function (:func:`~ncd_bench.collision.grasp_collisions`, threshold 0, through a
:class:`~ncd_bench.scene_collision.SceneCollider`) on the **complete** scene geometry
:meth:`~ncd_bench.scene_geometry.SceneGeometry.collision_points` (full object meshes and the
table top, ``ncd_table_margin`` around the objects), never on the partial observed cloud:

* *surface grasps* around the observed cloud: a seed point ``p`` with outward normal ``n``
  (an object point, ``objectness``, with probability ``object_seed_fraction``, else any point),
  the approach ``v`` uniform in a cone around the inward normal ``-n`` (half-angle
  ``normal_cone`` or, with probability ``cone_fraction``, ``approach_cone``; an approach from
  below the table, ``v_z > max_approach_z``, is mirrored to ``v_z -> -v_z``), ``phi`` uniform
  in ``[0, pi)``, ``w`` uniform in ``width_range``, ``d`` uniform in ``depth_range``, and the
  centre ``x = p - s n`` with ``s`` uniform in ``center_offset_range`` (jittered along the
  normal). Nearly all such grasps collide in clutter (about 98%), so candidates are drawn in
  rounds of ``ncd_round`` until half the surface pairs are free (or ``ncd_max_candidates``
  were drawn), and the colliding ones are subsampled to balance the classes. Both classes
  come from the same proposal, so the balance only changes the class prior.
* *hard near-misses*: the analytic labels' collision-free grasps (topped up with free surface
  grasps when there are fewer than ``near_miss_min_seeds``), each moved along a random
  direction of (position, rotation about the centre, width, depth) with units
  ``near_miss_step`` m / ``near_miss_step_rad`` rad per unit: at ``0.5, 1, 2, ... ,
  near_miss_max_units`` units until the label flips, then bisected to within
  ``near_miss_resolution`` units. The pair on both sides of the flip (the last free and the
  first colliding grasp, a fraction of a mm / degree apart, a few mm / degrees from the seed)
  is kept; walks that never flip are dropped. Near-misses are exactly balanced.

A grasp is kept only if its label also holds with the GSR grown (free) or shrunk
(colliding) by ``label_margin`` (1 um) on every face: no scene point within round-off of a
face, so any exact kernel (float32 ones included) agrees. Together ``ncd_pairs`` grasps,
about 50/50 (``near_miss_fraction`` of them near-misses), shuffled. Every grasp is rounded
to float32 *before* it is labelled, so the stored labels are exact for the stored grasps.
Angles of near-misses are reduced to ``[0, pi)`` (``phi + pi`` swaps the fingers: same GSR).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from ncd_bench.grasp import GRASP_ARRAY_LEN, GraspBatch
from ncd_bench.labels import GraspLabels
from ncd_bench.scene_collision import SceneCollider
from ncd_bench.scene_geometry import SceneGeometry
from ncd_bench.shards import STREAM_TAG, DatagenConfig

__all__ = ["NcdPairs", "sample_surface_grasps", "scene_ncd_pairs"]

FloatArray = npt.NDArray[np.float64]
F32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]

# Near-miss walks are drawn with this much slack for walks that never flip.
_WALK_SLACK = 1.5
_MAX_WALK_ROUNDS = 8


def _cone(axis: FloatArray, half_angle: FloatArray, rng: np.random.Generator) -> FloatArray:
    """Unit vectors uniform on the spherical cap of ``half_angle`` around each unit ``axis``."""
    m = len(axis)
    cos_t = 1.0 - rng.random(m) * (1.0 - np.cos(half_angle))
    sin_t = np.sqrt(np.clip(1.0 - cos_t**2, 0.0, None))
    psi = rng.random(m) * (2 * np.pi)
    helper = np.where(
        np.abs(axis[:, [0]]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]])
    )
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(axis, u)
    side = np.cos(psi)[:, None] * u + np.sin(psi)[:, None] * w
    return cos_t[:, None] * axis + sin_t[:, None] * side


def sample_surface_grasps(
    points: npt.ArrayLike,
    normals: npt.ArrayLike,
    object_mask: npt.ArrayLike,
    n: int,
    cfg: DatagenConfig,
    rng: np.random.Generator,
) -> F32Array:
    """Grasps around an observed cloud (module docstring, surface grasps).

    Args:
        points: ``(N, 3)`` observed points.
        normals: ``(N, 3)`` their outward unit normals.
        object_mask: ``(N,)`` which points are object points (seed preference).
        n: Grasps to draw.
        cfg: The sampling ranges.
        rng: Randomness.

    Returns:
        ``(n, 9)`` float32 grasp arrays ``(x, v, phi, w, d)``.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        raise ValueError("cannot sample grasps around an empty cloud")
    # Seeds need a normal: fused clouds can hold a few points whose normal is degenerate
    # (zero TSDF gradient), which would give NaN approach vectors. When every normal is fine,
    # ``usable`` is the identity and the draws are the same as without this filter.
    length = np.linalg.norm(nrm, axis=1)
    usable = np.flatnonzero(length > 0.5)
    if len(usable) == 0:
        raise ValueError("cannot sample grasps: no point of the cloud has a normal")
    on_object = np.flatnonzero(np.asarray(object_mask, dtype=bool) & (length > 0.5))
    from_objects = rng.random(n) < cfg.object_seed_fraction if len(on_object) else np.zeros(n, bool)
    seeds = usable[rng.integers(len(usable), size=n)]
    seeds[from_objects] = on_object[rng.integers(len(on_object), size=int(from_objects.sum()))]
    p, nrm = p[seeds], nrm[seeds]
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    half = np.where(rng.random(n) < cfg.cone_fraction, cfg.approach_cone, cfg.normal_cone)
    v = _cone(-nrm, half, rng)
    # Approaches from below the table top are mirrored: they would only ever hit the table.
    v[:, 2] = np.where(v[:, 2] > cfg.max_approach_z, -v[:, 2], v[:, 2])
    s = rng.uniform(*cfg.center_offset_range, size=n)
    centers = p - s[:, None] * nrm
    arr = np.column_stack(
        [
            centers,
            v,
            rng.uniform(0.0, np.pi, size=n),
            rng.uniform(*cfg.width_range, size=n),
            rng.uniform(*cfg.depth_range, size=n),
        ]
    )
    return arr.astype(np.float32)


@dataclass
class _SurfacePool:
    free: F32Array
    colliding: F32Array
    drawn: int
    free_drawn: int


def _surface_pool(
    points: F32Array,
    normals: F32Array,
    object_mask: BoolArray,
    n_free: int,
    n_colliding: int,
    collide: SceneCollider,
    cfg: DatagenConfig,
    rng: np.random.Generator,
) -> _SurfacePool:
    """Labelled surface grasps: up to ``n_free`` free and ``n_colliding`` colliding ones.

    Rounds stop once both are reached or ``cfg.ncd_max_candidates`` were drawn. Candidates are
    i.i.d., so keeping the first ones of each class is an unbiased sample of that class. Kept
    grasps must be unambiguous (``cfg.label_margin``); only the kept ones are checked for it.
    """
    free: list[F32Array] = []
    col: list[F32Array] = []
    n_f = n_c = drawn = free_drawn = 0
    while drawn < cfg.ncd_max_candidates and (n_f < n_free or n_c < n_colliding):
        b = min(cfg.ncd_round, cfg.ncd_max_candidates - drawn)
        arr = sample_surface_grasps(points, normals, object_mask, b, cfg, rng)
        hit = collide(arr)
        drawn += b
        free_drawn += int((~hit).sum())
        take_f = arr[~hit][: max(n_free - n_f, 0)]
        take_c = arr[hit][: max(n_colliding - n_c, 0)]
        take_f = take_f[collide.unambiguous(take_f, False, cfg.label_margin)]
        take_c = take_c[collide.unambiguous(take_c, True, cfg.label_margin)]
        free.append(take_f)
        col.append(take_c)
        n_f += len(take_f)
        n_c += len(take_c)
    empty = np.zeros((0, GRASP_ARRAY_LEN), dtype=np.float32)
    return _SurfacePool(
        np.concatenate([empty, *free]), np.concatenate([empty, *col]), drawn, free_drawn
    )


def _walk_grasps(
    seeds: FloatArray,
    rot: FloatArray,
    direction: FloatArray,
    t: FloatArray,
    cfg: DatagenConfig,
) -> F32Array:
    """Seeds moved ``t`` units along ``direction`` (3 position, 3 rotation, width, depth)."""
    step = cfg.near_miss_step
    centers = seeds[:, 0:3] + (t * step)[:, None] * direction[:, 0:3]
    turn = Rotation.from_rotvec((t * cfg.near_miss_step_rad)[:, None] * direction[:, 3:6])
    r = turn.as_matrix() @ rot
    widths = np.clip(seeds[:, 7] + t * step * direction[:, 6], *cfg.width_range)
    depths = np.clip(seeds[:, 8] + t * step * direction[:, 7], *cfg.depth_range)
    arr = GraspBatch.from_rotations(centers, r, widths, depths).to_array()
    # phi + pi swaps the fingers (same GSR): keep the labels' range [0, pi).
    arr[:, 6] = np.mod(arr[:, 6], np.pi)
    return arr.astype(np.float32)


def _near_miss_pairs(
    seeds: F32Array,
    n_pairs: int,
    collide: SceneCollider,
    cfg: DatagenConfig,
    rng: np.random.Generator,
) -> tuple[F32Array, F32Array, int]:
    """Near-miss pairs (module docstring): ``(free (n, 9), colliding (n, 9), walks)``."""
    empty = np.zeros((0, GRASP_ARRAY_LEN), dtype=np.float32)
    if n_pairs <= 0 or len(seeds) == 0:
        return empty, empty, 0
    base = GraspBatch.from_array(np.asarray(seeds, dtype=np.float64))
    base_arr, base_rot = base.to_array(), base.rotations()
    free_out: list[F32Array] = []
    col_out: list[F32Array] = []
    have = walks = 0
    for _ in range(_MAX_WALK_ROUNDS):
        if have >= n_pairs:
            break
        b = math.ceil((n_pairs - have) * _WALK_SLACK) + 16
        walks += b
        pick = rng.integers(len(seeds), size=b)
        d = rng.normal(size=(b, 8))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        s_arr, s_rot = base_arr[pick], base_rot[pick]

        def at(idx: npt.NDArray[np.int64], t: FloatArray) -> F32Array:
            return _walk_grasps(s_arr[idx], s_rot[idx], d[idx], t, cfg)  # noqa: B023

        lo = np.zeros(b)
        hi = np.full(b, np.nan)
        t = cfg.near_miss_resolution
        while t <= cfg.near_miss_max_units + 1e-9:
            idx = np.flatnonzero(np.isnan(hi))
            if len(idx) == 0:
                break
            hit = collide(at(idx, np.full(len(idx), t)))
            hi[idx[hit]] = t
            lo[idx[~hit]] = t
            t *= 2
        ok = np.flatnonzero(~np.isnan(hi))
        lo, hi = lo[ok], hi[ok]
        while True:
            open_ = np.flatnonzero(hi - lo > cfg.near_miss_resolution + 1e-9)
            if len(open_) == 0:
                break
            mid = (lo[open_] + hi[open_]) / 2
            hit = collide(at(ok[open_], mid))
            hi[open_[hit]] = mid[hit]
            lo[open_[~hit]] = mid[~hit]
        take = ok[: n_pairs - have]
        free_out.append(at(take, lo[: len(take)]))
        col_out.append(at(take, hi[: len(take)]))
        have += len(take)
    free, col = np.concatenate([empty, *free_out]), np.concatenate([empty, *col_out])
    # The labels must hold for the stored (float32) grasps, unambiguously: the walk's ends lie
    # within a fraction of a millimetre of a GSR face, so some come within round-off of it.
    margin = cfg.label_margin
    ok = collide.unambiguous(free, False, margin) & collide.unambiguous(col, True, margin)
    return free[ok], col[ok], walks


@dataclass(frozen=True, eq=False)
class NcdPairs:
    """NCD grasps with their labels and sources, plus counts and timings for the json."""

    grasps: F32Array
    collision: npt.NDArray[np.uint8]
    near_miss: npt.NDArray[np.uint8]
    counts: dict[str, Any]
    timings: dict[str, float]


def scene_ncd_pairs(
    geometry: SceneGeometry,
    labels: GraspLabels,
    points: F32Array,
    normals: F32Array,
    objectness: npt.NDArray[np.uint8],
    cfg: DatagenConfig,
    rngs: Sequence[np.random.Generator],
) -> NcdPairs:
    """The NCD grasps of one scene (module docstring), shuffled.

    ``rngs``: the generators of the surface grasps and of the near-miss walks.
    """
    rng_surface, rng_walk = rngs
    t0 = time.perf_counter()
    lc = cfg.labels
    full = geometry.collision_points(
        lc.collision_spacing, table_margin=cfg.ncd_table_margin, seed=lc.collision_seed
    )
    collide = SceneCollider.from_points(
        full, geometry.table_z, np.random.default_rng([lc.collision_seed, STREAM_TAG]), lc.spec
    )
    n_pairs = cfg.near_miss_pair_count
    label_free = labels.grasps.array[~labels.collision].astype(np.float32)
    # The labels' collision-free grasps seed the walks; rounding to float32 (what is stored)
    # could in principle move one into collision, so the seeds are re-checked.
    seeds = label_free[~collide(label_free)] if len(label_free) else label_free
    n_label_seeds = len(seeds)
    # A few near-miss pairs end up ambiguous (label_margin) and are dropped; surface grasps of
    # both classes take their place, so a few more free ones than half are kept at hand.
    n_free = (cfg.ncd_pairs - 2 * n_pairs) // 2 + math.ceil(0.05 * n_pairs)
    if n_label_seeds < cfg.near_miss_min_seeds and n_pairs > 0:
        n_free = max(n_free, cfg.near_miss_min_seeds)
    surface = _surface_pool(
        points,
        normals,
        objectness.astype(bool),
        n_free,
        cfg.ncd_pairs,
        collide,
        cfg,
        rng_surface,
    )
    t1 = time.perf_counter()
    if n_label_seeds < cfg.near_miss_min_seeds:
        seeds = np.concatenate([seeds, surface.free[: cfg.near_miss_min_seeds - n_label_seeds]])
    nm_free, nm_col, walks = _near_miss_pairs(seeds, n_pairs, collide, cfg, rng_walk)
    t2 = time.perf_counter()

    # Whatever the near-misses did not fill goes to the surface grasps, free ones first up to
    # half of all pairs, so the classes stay as balanced as the free grasps found allow.
    n_surface = cfg.ncd_pairs - len(nm_free) - len(nm_col)
    use_free = min(len(surface.free), max(cfg.ncd_pairs // 2 - len(nm_free), 0), n_surface)
    use_col = min(len(surface.colliding), n_surface - use_free)
    ncd = np.concatenate([surface.free[:use_free], surface.colliding[:use_col], nm_free, nm_col])
    ncd_collision = np.concatenate(
        [
            np.zeros(use_free, np.uint8),
            np.ones(use_col, np.uint8),
            np.zeros(len(nm_free), np.uint8),
            np.ones(len(nm_col), np.uint8),
        ]
    )
    near_miss = np.concatenate(
        [np.zeros(use_free + use_col, np.uint8), np.ones(len(nm_free) + len(nm_col), np.uint8)]
    )
    order = rng_surface.permutation(len(ncd))
    ncd, ncd_collision, near_miss = ncd[order], ncd_collision[order], near_miss[order]

    counts = {
        "ncd_grasps": int(len(ncd)),
        "ncd_colliding": int(ncd_collision.sum()),
        "ncd_collision_rate": round(float(ncd_collision.mean()), 4) if len(ncd) else None,
        "ncd_near_miss": int(near_miss.sum()),
        "ncd_surface_drawn": surface.drawn,
        "ncd_surface_free_rate": round(surface.free_drawn / max(surface.drawn, 1), 5),
        "near_miss_seeds": int(len(seeds)),
        "near_miss_label_seeds": int(n_label_seeds),
        "near_miss_walks": walks,
        "collision_points": int(len(full)),
        "collision_evaluations": collide.evaluated,
    }
    timings = {"ncd_surface_s": round(t1 - t0, 4), "ncd_near_miss_s": round(t2 - t1, 4)}
    return NcdPairs(ncd.astype(np.float32), ncd_collision, near_miss, counts, timings)
