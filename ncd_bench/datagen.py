"""Training data of the learned grasp detector and of Neural Collision Detection (NCD).

One shard per training scene. Scene ``i`` of a task uses the seed
``task.protocol.seed + SEED_OFFSET + i`` (the benchmark uses ``protocol.seed + i`` with
``i < protocol.scenes``, far below the offset), and only the task's non-novel objects: novel
objects never appear in training data, evaluation scenes may contain them. Per scene:

1. **Scene and observation.** :func:`~ncd_bench.scene.generate_scene`, then one multi-view
   capture with the depth noise on (:class:`~ncd_bench.perception.Camera`; whatever the task's
   ``camera.noise`` says, when ``DatagenConfig.camera_noise`` is set): the fused, noisy cloud a
   policy sees. At most ``max_points`` of its points are kept (uniform random subsample).
2. **Analytic grasp labels** on the ground-truth meshes: :func:`~ncd_bench.labels.label_scene`
   with ``DatagenConfig.labels`` (per candidate: min-mu, collision, empty, object id).
3. **Per observed point** (definitions, with ``d_k(p)`` the exact distance from point ``p`` to
   object mesh ``k`` and ``d_T(p) = |p_z - table_z|`` the distance to the table plane):

   * ``objectness = min_k d_k(p) <= objectness_distance (3 mm)`` and ``min_k d_k(p) < d_T(p)``
     (on an object, not on the table next to it);
   * ``point_object_id`` = the id of the nearest object where ``objectness``, else -1 (table,
     background, or noise farther than 3 mm from every object);
   * ``graspness`` (GSNet-style), for a point ``p`` of object ``k``: among the analytic
     candidates of object ``k`` whose **grasp point** lies within ``graspness_radius`` (1 cm) of
     ``p``, the fraction that is *good* at ``mu <= graspness_mu`` (0.6): force closure at 0.6
     (``0 < label_mu <= 0.6``), collision-free and not empty (``GraspLabels.good(0.6)``). 0 when
     no candidate is that close, and 0 on non-object points. The grasp point of a candidate
     (``label_grasp_points``) is where its approach axis enters the object: the first surface
     crossing of the line ``x - t v`` (``t > 0``) from the centre ``x``, which lies inside the
     object (the middle of the chord the fingers close on). That is the surface point the
     gripper approaches, the point GSNet attaches graspness to.

4. **NCD pairs** ``(G, C(P, G) > 0)``, labelled with the exact collision function
   (:func:`~ncd_bench.collision.grasp_collisions`, threshold 0) on the **complete** scene
   geometry :meth:`~ncd_bench.labels.SceneGeometry.collision_points` (full object meshes and the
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

Shard ``scene_{i:05d}.npz`` (sizes and times in ``docs/datagen.md``); flags are uint8
(1 = true), ids int32, everything else float32:

=====================  =========  ==============================================================
key                    shape      meaning
=====================  =========  ==============================================================
``points``             (N, 3)     observed (fused, noisy) cloud, world frame [m]
``normals``            (N, 3)     its outward unit normals
``objectness``         (N,)       uint8, see 3.
``point_object_id``    (N,)       int32, see 3.
``graspness``          (N,)       float32 in [0, 1], see 3.
``label_grasps``       (M, 9)     analytic candidates ``(x, v, phi, w, d)``
``label_mu``           (M,)       min friction level of force closure (0 = none)
``label_collision``    (M,)       uint8, exact C(P, G) > 0 on the scene geometry
``label_empty``        (M,)       uint8, nothing between the fingers
``label_object_id``    (M,)       int32, object the candidate was sampled on
``label_grasp_points`` (M, 3)     where each candidate's approach axis enters its object
``ncd_grasps``         (K, 9)     NCD training grasps
``ncd_collision``      (K,)       uint8, 1 = collides (exact C(P, G) > 0)
``ncd_near_miss``      (K,)       uint8, 1 = from a near-miss walk, 0 = surface grasp
=====================  =========  ==============================================================

plus ``scene_{i:05d}.json`` (seed, objects, counts, timings, the npz's size and SHA-256) and, for
the whole folder, ``manifest.json`` (the shards with their counts, the task and the
:class:`DatagenConfig`). Each file is written to a temporary name and renamed into place, the
npz before its json, so a json that names an npz with the right size and hash marks a complete
shard: a rerun with ``resume`` skips those and redoes missing, truncated or corrupt ones. Scenes
are independent, seeded jobs, so the data do not depend on ``workers``.

This module makes the data. Reading them back (the layout, :class:`DatagenConfig`, the seeds and
:func:`fingerprint`, :func:`load_shard`, :class:`GraspSceneDataset`) is :mod:`ncd_bench.shards`'s,
which imports no simulator, so training does not depend on the executor; a shard's scene rebuilt
(:func:`shard_scene`, :func:`shard_collision_points`, :func:`shard_reference`) and the training
task and pool are :mod:`ncd_bench.shard_scenes`'s. Both are re-exported here.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ncd_bench.assets import ObjectAsset
from ncd_bench.assets.pipeline import file_sha256
from ncd_bench.collision import grasp_collisions, grown_gsr
from ncd_bench.config import (
    TaskConfig,
    load_task,
)
from ncd_bench.exceptions import (
    NcdBenchError,
    SimulationError,
    UnreachableError,
)
from ncd_bench.grasp import GRASP_ARRAY_LEN, GraspBatch
from ncd_bench.grasp_trials import (
    TRIAL_LIFTED,
    TRIAL_UNREACHABLE,
    run_trials,
    sample_trial_candidates,
    trial_code,
)
from ncd_bench.gripper import ROBOTIQ_2F85, GripperSpec
from ncd_bench.io_utils import atomic_path
from ncd_bench.labels import (
    GraspLabels,
    SceneGeometry,
    gsr_lowest_z,
    label_scene,
)
from ncd_bench.perception import Camera
from ncd_bench.process_pool import spawn_pool
from ncd_bench.proximity import distances_within, line_hits
from ncd_bench.scene import SceneGenerationError, generate_scene
from ncd_bench.shard_scenes import (
    ShardReference,
    shard_collision_points,
    shard_reference,
    shard_scene,
    training_pool,
    training_task,
)
from ncd_bench.shards import (
    FORMAT_VERSION,
    MANIFEST_NAME,
    SEED_OFFSET,
    SHARD_KEYS,
    SPLITS,
    STREAM_TAG,
    TRIAL_KEYS,
    DatagenConfig,
    GraspSceneDataset,
    check_format,
    fingerprint,
    load_shard,
    scene_seed,
    split_task,
    validate_shard,
)

__all__ = [
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "SEED_OFFSET",
    "SHARD_KEYS",
    "SPLITS",
    "TRIAL_KEYS",
    "DatagenConfig",
    "GraspSceneDataset",
    "SceneData",
    "generate_dataset",
    "generate_scene_data",
    "label_grasp_points",
    "load_shard",
    "point_labels",
    "sample_surface_grasps",
    "scene_seed",
    "ShardReference",
    "shard_collision_points",
    "shard_reference",
    "shard_scene",
    "split_task",
    "training_pool",
    "training_task",
    "validate_shard",
    "write_shard",
    "fingerprint",
]

FloatArray = npt.NDArray[np.float64]
F32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]

# Nested random subsets (fractions of the points) of the exact collision test: nearly every
# surface grasp collides, and a point of a subset in the GSR settles it with a fraction of the
# work. The last level is all points, so the result is exactly C(P, G) > 0.
_COLLISION_LEVELS = (1 / 16, 1 / 4, 1.0)
# "At or below the table top" [m]: far above the collision kernel's ~1e-16 m round-off, far below
# any point spacing, so skipping those points for grasps above it stays exact.
_TABLE_EPS = 1e-9
# How far along the approach axis the grasp point of a label can lie from its centre [m]: the
# centre is at most finger_length below the surface and half the stroke to the side.
_GRASP_POINT_REACH = 0.1
# Candidates whose approach axis lines agree to this [m and unit-vector components] share one
# line cast (label_grasp_points).
_LINE_KEY_RESOLUTION = 1e-7
# Near-miss walks are drawn with this much slack for walks that never flip.
_WALK_SLACK = 1.5
_MAX_WALK_ROUNDS = 8
# And the physics trials' stream from the others (added later; the others stay as they were).
_TRIAL_TAG = 0x7121A1


# --- the exact collision labels --------------------------------------------------------------


class _ExactCollider:
    """``C(P, G) > 0`` on a fixed point set, exactly, with two shortcuts that change no result.

    * Nested random subsets: a point of a subset in the GSR settles a grasp as colliding with a
      fraction of the work (nearly all surface grasps collide); the last level is all points.
    * Table points: the points at or below the table top (the table grid, most of the scene's
      points) are only tested for grasps whose GSR reaches down to the table top, which is a
      purely geometric bound, so it is exact whatever object a point belongs to.
    """

    def __init__(
        self,
        points: FloatArray,
        table_z: float,
        rng: np.random.Generator,
        spec: GripperSpec = ROBOTIQ_2F85,
    ) -> None:
        # A random order makes every prefix a uniform subset.
        pts = rng.permutation(np.asarray(points, np.float64).reshape(-1, 3))
        low = pts[:, 2] <= table_z + _TABLE_EPS
        self.upper = np.ascontiguousarray(pts[~low])
        self.low = np.ascontiguousarray(pts[low])
        self.table_z = float(table_z)
        self.spec = spec
        self.evaluated = 0

    def __call__(self, grasps: F32Array, grow: float = 0.0) -> BoolArray:
        """``C(P, G) > 0`` of ``(M, 9)`` grasps, the GSR grown by ``grow`` [m] (< 0: shrunk)."""
        batch, spec = grown_gsr(
            GraspBatch.from_array(np.asarray(grasps, np.float64)), self.spec, grow
        )
        hit = np.zeros(len(batch), dtype=bool)
        self.evaluated += len(batch)
        if len(batch) == 0:
            return hit
        reaches_table = gsr_lowest_z(batch, spec) <= self.table_z + _TABLE_EPS
        for frac in _COLLISION_LEVELS:
            for pts, only_reaching in ((self.upper, False), (self.low, True)):
                # Only grasps still undecided *now*: assigning a later test's result to a grasp
                # that an earlier one found colliding would clear its hit.
                todo = np.flatnonzero(~hit & reaches_table if only_reaching else ~hit)
                if len(todo) == 0 or len(pts) == 0:
                    continue
                sub = pts[: math.ceil(len(pts) * frac)]
                hit[todo] |= grasp_collisions(sub, batch[todo], spec) > 0
        return hit

    def unambiguous(self, grasps: F32Array, colliding: bool, margin: float) -> BoolArray:
        """Grasps whose label ``colliding`` also holds ``margin`` inside the GSR's faces.

        A colliding grasp must still collide with the GSR shrunk by ``margin``, a free one stay
        free with it grown by ``margin``: no point lies within ``margin`` of a face, so no
        round-off of any collision kernel (float32 ones included) can flip the label.
        """
        if colliding:
            return self(grasps, -margin)
        return ~self(grasps, margin)


# --- per-point labels ------------------------------------------------------------------------


def label_grasp_points(geometry: SceneGeometry, labels: GraspLabels) -> FloatArray:
    """Where each candidate's approach axis enters its object (module docstring, step 3).

    Returns:
        ``(M, 3)`` world points; a candidate whose axis finds no surface (not expected: the
        centre lies inside the object) keeps its centre.
    """
    grasps = labels.grasps
    out = np.array(grasps.centers, dtype=np.float64)
    if len(grasps) == 0:
        return out
    r = grasps.rotations()
    for oid, mesh in zip(geometry.object_ids, geometry.meshes, strict=True):
        sel = np.flatnonzero(grasps.object_ids == oid)
        if len(sel) == 0:
            continue
        # Candidates that differ only in angle or depth share their approach axis: cast each
        # distinct axis line once (a 16k-face scan took a minute a scene otherwise).
        axis = r[sel, :, 0]
        along = np.einsum("ij,ij->i", out[sel], axis)
        foot = out[sel] - along[:, None] * axis
        key = np.round(np.hstack([foot, axis]) / _LINE_KEY_RESOLUTION).astype(np.int64)
        _, first, line_of = np.unique(key, axis=0, return_index=True, return_inverse=True)
        line_of = line_of.reshape(-1)
        shift = along - along[first][line_of]  # centre = line origin + shift * axis
        ref = sel[first]
        hit_line, hit_t = line_hits(
            mesh, out[ref], axis[first], _GRASP_POINT_REACH + float(np.abs(shift).max())
        )
        # Pair every candidate with its line's hits; t measured from the candidate's centre.
        order = np.argsort(hit_line, kind="stable")
        hit_line, hit_t = hit_line[order], hit_t[order]
        per_line = np.bincount(hit_line, minlength=len(first))
        line_start = np.cumsum(per_line) - per_line
        n = per_line[line_of]
        cand = np.repeat(np.arange(len(sel)), n)
        hit = line_start[line_of][cand] + (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n))
        t = hit_t[hit] - shift[cand]
        behind = (t < 0) & (t >= -_GRASP_POINT_REACH)
        best = np.full(len(sel), -np.inf)
        np.maximum.at(best, cand[behind], t[behind])
        ok = np.isfinite(best)
        out[sel[ok]] += best[ok, None] * r[sel[ok], :, 0]
    return out


def _object_distances(points: FloatArray, geometry: SceneGeometry, limit: float) -> FloatArray:
    """``(N, K)`` exact distance to each object mesh, ``inf`` where it exceeds ``limit``."""
    dist = np.full((len(points), len(geometry.meshes)), np.inf)
    for k, mesh in enumerate(geometry.meshes):
        lo, hi = mesh.bounds[0] - limit, mesh.bounds[1] + limit
        near = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1))
        if len(near) == 0:
            continue
        dist[near, k] = distances_within(mesh, points[near], limit)
    return dist


def point_labels(
    points: npt.ArrayLike,
    geometry: SceneGeometry,
    labels: GraspLabels,
    grasp_points: FloatArray,
    cfg: DatagenConfig,
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.int32], F32Array]:
    """Objectness, object id and graspness of observed points (module docstring, step 3).

    Args:
        points: ``(N, 3)`` observed points.
        geometry: The scene's true geometry.
        labels: Its analytic labels.
        grasp_points: ``(M, 3)`` the labels' grasp points (:func:`label_grasp_points`).
        cfg: Distances and the friction level.

    Returns:
        ``(objectness, point_object_id, graspness)``: uint8, int32 and float32 ``(N,)``.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(p)
    object_id = np.full(n, -1, dtype=np.int32)
    graspness = np.zeros(n, dtype=np.float32)
    if n == 0 or not geometry.meshes:
        return np.zeros(n, dtype=np.uint8), object_id, graspness
    dist = _object_distances(p, geometry, cfg.objectness_distance)
    nearest = np.argmin(dist, axis=1)
    d_obj = dist[np.arange(n), nearest]
    # On an object and closer to it than to the table plane: a table point beside an object's
    # base is within 3 mm of the mesh too, but it belongs to the table.
    objectness = (d_obj <= cfg.objectness_distance) & (d_obj < np.abs(p[:, 2] - geometry.table_z))
    ids = np.asarray(geometry.object_ids, dtype=np.int32)
    object_id[objectness] = ids[nearest[objectness]]
    good = labels.good(cfg.graspness_mu)
    for oid in ids:
        pts = np.flatnonzero(object_id == oid)
        cand = labels.object_ids == oid
        if len(pts) == 0 or not cand.any():
            continue
        total = cKDTree(grasp_points[cand]).query_ball_point(
            p[pts], cfg.graspness_radius, return_length=True
        )
        if not (cand & good).any():
            continue
        n_good = cKDTree(grasp_points[cand & good]).query_ball_point(
            p[pts], cfg.graspness_radius, return_length=True
        )
        graspness[pts] = np.where(total > 0, n_good / np.maximum(total, 1), 0.0)
    return objectness.astype(np.uint8), object_id, graspness


# --- NCD grasps ------------------------------------------------------------------------------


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
    """Grasps around an observed cloud (module docstring, step 4, surface grasps).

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
    collide: _ExactCollider,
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
    collide: _ExactCollider,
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
class _NcdData:
    """NCD grasps with their labels and sources, plus counts and timings for the json."""

    grasps: F32Array
    collision: npt.NDArray[np.uint8]
    near_miss: npt.NDArray[np.uint8]
    counts: dict[str, Any]
    timings: dict[str, float]


def _ncd_pairs(
    geometry: SceneGeometry,
    labels: GraspLabels,
    points: F32Array,
    normals: F32Array,
    objectness: npt.NDArray[np.uint8],
    cfg: DatagenConfig,
    rngs: Sequence[np.random.Generator],
) -> _NcdData:
    """The NCD grasps of one scene (module docstring, step 4), shuffled.

    ``rngs``: the generators of the surface grasps and of the near-miss walks.
    """
    rng_surface, rng_walk = rngs
    t0 = time.perf_counter()
    lc = cfg.labels
    full = geometry.collision_points(
        lc.collision_spacing, table_margin=cfg.ncd_table_margin, seed=lc.collision_seed
    )
    collide = _ExactCollider(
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
    return _NcdData(ncd.astype(np.float32), ncd_collision, near_miss, counts, timings)


# --- one scene -------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SceneData:
    """The arrays of one shard (:data:`SHARD_KEYS`) and its metadata."""

    arrays: dict[str, np.ndarray]
    meta: dict[str, Any]


def generate_scene_data(
    task: TaskConfig,
    index: int,
    cfg: DatagenConfig | None = None,
    pool: Sequence[ObjectAsset] | None = None,
    backend: str = "auto",
) -> SceneData:
    """Everything of training scene ``index`` (module docstring), without writing anything.

    Args:
        task: The task (its non-novel objects, placement, camera).
        index: Training scene index (seed :func:`scene_seed`).
        cfg: Data parameters.
        pool: The training objects (default :func:`training_pool`).
        backend: Depth render backend.

    Returns:
        The shard arrays and the metadata (seed, objects, counts, timings).

    Raises:
        SceneGenerationError: the scene could not be generated.
        SimulationError: the physics diverged while the objects settled.
        UnreachableError: a camera view cannot be reached.
        NcdBenchError: ``pool`` contains a novel object.
    """
    cfg = cfg or DatagenConfig()
    task = training_task(task, cfg)
    seed = scene_seed(task, index)
    pool = list(pool) if pool is not None else training_pool(task)
    if any(task.objects.split_of(a.name) == "novel" for a in pool):
        raise NcdBenchError("the training pool contains novel objects")
    rng_capture, rng_points, rng_labels, *rngs = (
        np.random.default_rng(s) for s in np.random.SeedSequence([seed, STREAM_TAG]).spawn(5)
    )
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    tick = t0

    def lap(name: str) -> None:
        nonlocal tick
        now = time.perf_counter()
        timings[name] = round(now - tick, 4)
        tick = now

    scene = generate_scene(task, seed, pool)
    lap("scene_s")
    with Camera(scene, backend=backend, rgb=False) as camera:
        obs = camera.capture(rng_capture)
    cloud_points, cloud_normals = obs.cloud.points, obs.cloud.normals
    if len(cloud_points) > cfg.max_points:
        keep = np.sort(rng_points.choice(len(cloud_points), size=cfg.max_points, replace=False))
        cloud_points, cloud_normals = cloud_points[keep], cloud_normals[keep]
    lap("capture_s")

    geometry = scene.geometry()
    labels = label_scene(geometry, cfg.labels, rng_labels)
    lap("labels_s")
    grasp_points = label_grasp_points(geometry, labels)
    objectness, point_object_id, graspness = point_labels(
        cloud_points, geometry, labels, grasp_points, cfg
    )
    lap("points_s")

    ncd = _ncd_pairs(geometry, labels, cloud_points, cloud_normals, objectness, cfg, rngs)
    timings.update(ncd.timings)
    trials: dict[str, np.ndarray] = {}
    if cfg.physics_trials:
        tick = time.perf_counter()
        # A stream of its own: the other arrays are those of the same scene without trials.
        rng_trials = np.random.default_rng([seed, STREAM_TAG, _TRIAL_TAG])
        tried = sample_trial_candidates(labels, cfg.physics_trials, cfg.graspness_mu, rng_trials)
        results = run_trials(scene, labels.grasps[tried], task.executor)
        codes = np.array([trial_code(r) for r in results], dtype=np.int8)
        trials = {
            "trial_index": tried.astype(np.int32),
            "trial_reachable": (codes != TRIAL_UNREACHABLE).astype(np.uint8),
            "trial_lifted": (codes == TRIAL_LIFTED).astype(np.uint8),
        }
        lap("trials_s")

    arrays: dict[str, np.ndarray] = {
        "points": np.asarray(cloud_points, np.float32),
        "normals": np.asarray(cloud_normals, np.float32),
        "objectness": objectness,
        "point_object_id": point_object_id,
        "graspness": graspness,
        "label_grasps": labels.grasps.array.astype(np.float32),
        "label_mu": labels.mu.astype(np.float32),
        "label_collision": labels.collision.astype(np.uint8),
        "label_empty": labels.empty.astype(np.uint8),
        "label_object_id": labels.object_ids.astype(np.int32),
        "label_grasp_points": grasp_points.astype(np.float32),
        "ncd_grasps": ncd.grasps,
        "ncd_collision": ncd.collision,
        "ncd_near_miss": ncd.near_miss,
        **trials,
    }
    timings["total_s"] = round(time.perf_counter() - t0, 4)
    good = labels.good(cfg.graspness_mu)
    meta: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "status": "ok",
        "index": index,
        "seed": seed,
        "task": task.name,
        "camera_noise": task.camera.noise,
        "objects": [
            {
                "id": i,
                "name": o.name,
                "set": o.object_set,
                "on_table": i in geometry.object_ids,
            }
            for i, o in enumerate(scene.objects)
        ],
        "counts": {
            "points": int(len(cloud_points)),
            "points_captured": int(len(obs.cloud)),
            "object_points": int(objectness.sum()),
            "graspable_points": int((graspness > 0).sum()),
            "label_grasps": int(len(labels)),
            "label_collision_free": int((~labels.collision).sum()),
            "label_good": int(good.sum()),
            **ncd.counts,
            **(
                {
                    "trials": int(len(trials["trial_index"])),
                    "trials_lifted": int(trials["trial_lifted"].sum()),
                    "trials_unreachable": int((trials["trial_reachable"] == 0).sum()),
                }
                if trials
                else {}
            ),
        },
        "timings": timings,
    }
    return SceneData(arrays, meta)


# --- shards on disk --------------------------------------------------------------------------


def _shard_name(index: int) -> str:
    return f"scene_{index:05d}"


def _write_atomic(path: Path, write: Callable[[Any], None], mode: str = "wb") -> None:
    """Write through ``write(file)`` into a temporary file, then rename it onto ``path``
    (:func:`ncd_bench.io_utils.atomic_path`: fsync-ed, the temp file removed on an error)."""
    with atomic_path(path) as tmp, tmp.open(mode) as f:
        write(f)


def _write_json(path: Path, obj: Any) -> None:
    _write_atomic(path, lambda f: f.write(json.dumps(obj, indent=1)), mode="w")


def write_shard(out: Path, data: SceneData, fprint: str) -> dict[str, Any]:
    """Write ``scene_<i>.npz`` and then ``scene_<i>.json`` atomically; returns the json."""
    out = Path(out)
    name = _shard_name(int(data.meta["index"]))
    npz, meta_path = out / f"{name}.npz", out / f"{name}.json"
    # The json goes first and comes back last: in between, the shard reads as incomplete.
    meta_path.unlink(missing_ok=True)
    _write_atomic(npz, lambda f: np.savez_compressed(f, **data.arrays))
    meta = {
        **data.meta,
        "fingerprint": fprint,
        "npz": {"file": npz.name, "bytes": npz.stat().st_size, "sha256": file_sha256(npz)},
        "shapes": {k: list(v.shape) for k, v in data.arrays.items()},
    }
    _write_json(meta_path, meta)
    return meta


def _read_meta(out: Path, index: int) -> dict[str, Any] | None:
    path = out / f"{_shard_name(index)}.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return check_format(meta, path) if isinstance(meta, dict) else None  # old data: refused


def _is_complete(out: Path, meta: dict[str, Any]) -> bool:
    """The json's shard is there with the recorded size and hash (or the scene failed)."""
    if meta.get("status") == "failed":
        return True
    info = meta.get("npz")
    if meta.get("status") != "ok" or not isinstance(info, dict):
        return False
    npz = out / str(info.get("file"))
    try:
        if npz.stat().st_size != info.get("bytes"):
            return False
    except OSError:
        return False
    return file_sha256(npz) == info.get("sha256")


# --- the dataset -----------------------------------------------------------------------------


def _failed_meta(task: TaskConfig, index: int, error: Exception) -> dict[str, Any]:
    return {
        "format_version": FORMAT_VERSION,
        "status": "failed",
        "index": index,
        "seed": scene_seed(task, index),
        "task": task.name,
        "error": f"{type(error).__name__}: {error}",
    }


def _scene_job(
    args: tuple[TaskConfig, int, DatagenConfig, str, str, str],
) -> dict[str, Any]:
    """One scene, generated and written (runs in a worker process or in this one)."""
    task, index, cfg, out, backend, fprint = args
    try:
        data = generate_scene_data(task, index, cfg, training_pool(task), backend)
    except (SceneGenerationError, SimulationError, UnreachableError) as exc:
        # Deterministic: the same seed fails again, so the failure is recorded as the result.
        meta = {**_failed_meta(task, index, exc), "fingerprint": fprint}
        _write_json(Path(out) / f"{_shard_name(index)}.json", meta)
        return meta
    return write_shard(Path(out), data, fprint)


def _manifest(out: Path, task: TaskConfig, cfg: DatagenConfig, fprint: str) -> dict[str, Any]:
    shards, failed = [], []
    for path in sorted(out.glob("scene_*.json")):
        try:
            meta = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if meta.get("fingerprint") != fprint or not _is_complete(out, meta):
            continue
        if meta["status"] == "failed":
            failed.append({k: meta[k] for k in ("index", "seed", "error")})
            continue
        shards.append(
            {
                "index": meta["index"],
                "seed": meta["seed"],
                "file": meta["npz"]["file"],
                "bytes": meta["npz"]["bytes"],
                "objects": [o["name"] for o in meta["objects"]],
                "counts": meta["counts"],
                "seconds": meta["timings"]["total_s"],
            }
        )
    totals = {
        key: int(sum(s["counts"][key] for s in shards))
        for key in ("points", "label_grasps", "ncd_grasps", "ncd_colliding", "ncd_near_miss")
    }
    if cfg.physics_trials:
        for key in ("trials", "trials_lifted", "trials_unreachable"):
            totals[key] = int(sum(s["counts"].get(key, 0) for s in shards))
    return {
        "format_version": FORMAT_VERSION,
        "fingerprint": fprint,
        "seed_offset": SEED_OFFSET,
        "task": task.to_dict(),
        "config": cfg.to_dict(),
        "novel_objects": list(task.objects.novel),
        "shards": shards,
        "failed": failed,
        "totals": {**totals, "scenes": len(shards), "bytes": sum(s["bytes"] for s in shards)},
    }


def generate_dataset(
    task: TaskConfig | str,
    n_scenes: int,
    out: Path,
    workers: int = 1,
    resume: bool = True,
    progress: bool = True,
    cfg: DatagenConfig | None = None,
    backend: str = "auto",
) -> Path:
    """Generate training scenes ``0 .. n_scenes - 1`` of a task into ``out``.

    Args:
        task: A task config or a task name / YAML path.
        n_scenes: Scenes to generate.
        out: Output folder (created).
        workers: Parallel processes over scenes (the data do not depend on it).
        resume: Keep complete shards already in ``out`` (their json names an npz of the
            recorded size and hash); without it every scene is regenerated.
        progress: Show a tqdm bar.
        cfg: Data parameters.
        backend: Depth render backend.

    Returns:
        The path of ``manifest.json``.

    Raises:
        NcdBenchError: ``out`` holds shards of another task or config (with ``resume``), or the
            task has too few non-novel objects.
    """
    from tqdm import tqdm

    cfg = cfg or DatagenConfig()
    task = load_task(task) if isinstance(task, str) else task
    task = training_task(task, cfg)
    if n_scenes < 0:
        raise ValueError(f"n_scenes must be >= 0, got {n_scenes}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fprint = fingerprint(task, cfg)
    training_pool(task, progress=progress)  # fail fast, and build the asset cache once
    todo = []
    for i in range(n_scenes):
        meta = _read_meta(out, i) if resume else None
        if meta is not None and meta.get("fingerprint") != fprint:
            raise NcdBenchError(
                f"{out / (_shard_name(i) + '.json')} was generated with another task or "
                "config; use another output folder (or resume=False to overwrite)"
            )
        if meta is None or not _is_complete(out, meta):
            todo.append(i)
    jobs = [(task, i, cfg, str(out), backend, fprint) for i in todo]
    bar = tqdm(total=len(jobs), desc=f"{task.name} datagen", disable=not progress)
    manifest = out / MANIFEST_NAME
    try:
        if workers > 1 and jobs:
            # Spawned, not forked: a fork of a process that has rendered before (an earlier
            # in-process scene) deadlocks in the software GL driver's threads.
            with spawn_pool(min(workers, len(jobs))) as pool:
                futures = [pool.submit(_scene_job, job) for job in jobs]
                for fut in as_completed(futures):
                    fut.result()
                    bar.update(1)
        else:
            for job in jobs:
                _scene_job(job)
                bar.update(1)
    finally:
        bar.close()
        # Written even after an error, so the finished shards are indexed.
        _write_json(manifest, _manifest(out, task, cfg, fprint))
    return manifest
