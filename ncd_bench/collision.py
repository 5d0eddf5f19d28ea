"""The exact collision function C(P, G) of the paper (eq. 2): points in the Grasp Safety Region.

For every grasp, :func:`grasp_collisions` counts the scene points that fall inside the grasp's
Grasp Safety Region (GSR, paper Section III-B, Fig. 2); a grasp collides when the count exceeds a
threshold (0 in the paper). The GSR is a union of boxes in the grasp frame (x approach,
y closing, z normal; see :mod:`ncd_bench.grasp`), all with ``|z| < h/2``:

===============  ==========================================  ==============================
volume           x (along the approach)                      y (closing axis)
===============  ==========================================  ==============================
left finger      ``[d - L, d]``                              ``[-(w/2 + w_f), -w/2]``
right finger     ``[d - L, d]``                              ``[w/2, w/2 + w_f]``
palm / base      ``[d - L - b, d - L]``                      ``[-(w/2 + w_f), w/2 + w_f]``
approach sweep   ``[d - L - b - a, d - L - b]``              ``[-(w/2 + w_f), w/2 + w_f]``
===============  ==========================================  ==============================

with ``h = spec.height``, ``w_f = spec.finger_width``, ``L = spec.finger_length``,
``b = spec.base_depth``, ``a = spec.approach_distance`` (:class:`~ncd_bench.gripper.GripperSpec`),
``w`` the grasp width and ``d`` its depth (fingertips at ``x = d``). Equivalently, a point is in
the GSR iff ``|z| < h/2``, ``|y| <= w/2 + w_f``, ``d - L - b - a <= x <= d`` and it is *not* in
the closing region ``{d - L < x <= d, |y| < w/2}`` between the fingers. The closing region (same
``|z| < h/2``) is what :func:`empty_grasps` counts: a grasp with too few points there closes on
nothing. ``docs/collision.md`` has the figure and the relation to the paper's ``d_det = h + d``.

Exactness: every path evaluates those inequalities in float64 on the scaled grasp-frame
coordinates of ``R^T (p - x)``, one 4-term product per grasp-point pair, so counts equal a
brute-force float64 evaluation except for points within round-off (~1e-16 m) of a face, and the
culled and dense paths of each library count exactly the same (their kernel jobs take the same
BLAS route, see ``_MIN_JOB_GRASPS``; the tests check it on points exactly on the faces). Speed comes from culling, not approximation (``_culled_plan``): the points
are cut into patches (runs of at most 16 points in a 2 cm cell) with bounding boxes; grasps are
sorted along a Morton curve and cut into tiles of up to 32, whose balls around their GSRs select
candidate patches; every grasp then drops the candidate patches that lie entirely beyond one of
its GSR box's face pairs (a separating-axis test along the grasp axes, in float32 with margins
that bound the round-off of both evaluations); only the points of the remaining patches reach
the exact kernel, in jobs of up to 32 grasps against one patch. ``method="dense"`` tests every
pair instead.

The per-cloud part of that work (sorting the points, cutting and bounding the patches) depends
on the points only. :class:`PointIndex` does it once per scene: every function here accepts
one in place of the raw points and returns identical counts, so a scene whose fixed cloud meets
many grasp batches pays for it once.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from ncd_bench.grasp import GRASP_ARRAY_LEN, GraspBatch, rotations_torch
from ncd_bench.gripper import ROBOTIQ_2F85, GripperSpec

if TYPE_CHECKING:
    import torch

__all__ = [
    "COLLISION_REGIONS",
    "DEFAULT_EMPTY_MIN_POINTS",
    "CollisionRegion",
    "GsrCounts",
    "PointIndex",
    "empty_grasps",
    "grasp_collides",
    "grasp_collisions",
    "grasp_collisions_torch",
    "grown_gsr",
    "gsr_counts",
    "gsr_counts_grown",
    "gsr_counts_torch",
    "housing_collisions",
    "housing_region",
    "region_collides",
]

#: Default of :func:`empty_grasps`: fewer points than this between the fingers is "empty".
#: About 2.5 cm^2 of surface at a 5 mm point spacing; scale it with the cloud's density
#: (graspnetAPI's ``ModelFreeCollisionDetector`` uses a volume fraction instead).
DEFAULT_EMPTY_MIN_POINTS = 10

Method = Literal["auto", "culled", "dense"]

# --- tuning knobs of the culled path (performance only; results do not depend on them) -------
# Points are sorted into square x-y columns of _VOXEL_SIZE [m], each ordered by z quantized to
# _Z_STEP [m]. A patch is a run of at most _PATCH_POINTS consecutive sorted points in one column
# and one _PATCH_Z [m] layer (so a patch is a contiguous index range with a tight bounding box).
_VOXEL_SIZE = 0.02
_Z_STEP = 0.001
_PATCH_Z = 0.02
# A multiple of 8 (the kernel pads point rows to multiples of 8) and at most 2040 (_row_counts).
_PATCH_POINTS = 16
# Grasps per tile (power of two): a tile shares one ball query for candidate patches.
_MAX_GRASP_TILE = 32
# Fewest grasps per kernel job (padded): BLAS (NumPy: matrix-vector products; torch: a naive
# loop for tiny products) rounds small products differently from bigger ones, which could make
# a point within round-off of a face count differently on the culled and the dense path. Jobs of
# at least 8 grasps x 8 points all take the same (gemm) route, element by element identical.
_MIN_JOB_GRASPS = 8
# Candidate patches per job of the patch-vs-GSR test (the last job of a tile is padded to one of
# these sizes).
_PATCH_TILES = np.array([16, 32, 64, 128, 256])
# Points per job of the dense path (every grasp against every point).
_DENSE_POINT_TILES = tuple(range(64, 1025, 64))
# Pairs (grasps x points or grasps x patches) per batched kernel call: big enough to amortize
# Python overhead, small enough that the batch stays in cache.
_BATCH_PAIRS = 1 << 15
# The torch kernel pays more per call (dispatch, thread pool), so it takes bigger batches.
_TORCH_BATCH_PAIRS = 1 << 17
# Tile-splitting model of _grasp_tiles: a tile of s grasps with ball radius r costs about
# r^_SPLIT_EXPONENT * (_SPLIT_TILE_COST + s) (candidates grow about as r^2.5 around grasps in
# clutter, between a surface's r^2 and a volume's r^3); measured on the benchmark.
_SPLIT_TILE_COST = 10.0
_SPLIT_EXPONENT = 2.5
# A tile size holding at most this many grasp slots is padded to the next size (fewer shapes,
# less per-call overhead); likewise for job classes with at most _MERGE_PAIRS padded pairs.
_MERGE_SLOTS = 64
_MERGE_PAIRS = 1 << 13
# Tile-vs-patch ball tests per chunk (bounds the memory of the (tiles x patches) matrix).
_BALL_TEST_CHUNK = 1 << 21
# Most multiply-adds per BLAS product. OpenBLAS (NumPy's BLAS) runs bigger products (about
# 2^18 multiply-adds and up) on several threads, whose workers then keep spinning on the cores
# after the product: on the benchmark's loaded 2-core machine that made the ball test and the
# work after it several times slower. The ball test is therefore a stack of products of at
# most this size (one NumPy call, single-threaded BLAS per product); every other product of
# this module is below it by construction.
_BLAS_ITEM_MACS = 1 << 17
# Added to the GSR and patch bounding-sphere radii [m] (plus _CULL_TOL_F64 times the largest
# coordinate) so that round-off can never cull a point on a GSR corner (the corners lie
# exactly on the sphere); extra candidates cost time only.
_RADIUS_SLACK = 1e-6
# Margins of the ball and patch-vs-GSR tests, relative to the magnitudes of the terms involved:
# the tests run in float32 (round-off below 1e-6 relative, so at least 10x margin) and must
# cover the float64 round-off of the exact kernel (below 1e-15 relative) too; both are far
# below any geometric scale.
_CULL_TOL_F32 = 1e-5
_CULL_TOL_F64 = 1e-12
# float32 keeps that relative round-off bound only far from overflow: when a magnitude in a
# culling test reaches this, the test runs in float64 instead (same margins, still valid).
_F32_SAFE = 1e15
# Below this many grasp-point pairs the dense path (no culling) is cheaper.
_DENSE_PAIRS = 1 << 20
# Grasp tiles per round of ball and patch tests, and (grasp, patch) pairs collected before they
# are grouped into kernel jobs: bound the memory of the intermediate lists.
_TILES_PER_GROUP = 1024
_PENDING_PAIRS = 1 << 21


class GsrCounts(NamedTuple):
    """Per-grasp point counts.

    Attributes:
        collisions: ``(M,)`` int64, points inside the GSR (the paper's C(P, G)).
        closing: ``(M,)`` int64, points in the closing region between the fingers.
    """

    collisions: npt.NDArray[np.int64]
    closing: npt.NDArray[np.int64]


# --- input validation ------------------------------------------------------------------------


def _check_points(points: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Validate a point cloud, returning it as contiguous float64 ``(N, 3)``."""
    p = np.ascontiguousarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {p.shape}")
    if np.isfinite(p).all():
        return p
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        raise ValueError(
            f"points contain NaN/inf in {int(bad.sum())} rows (first: {np.flatnonzero(bad)[:5]}); "
            "drop invalid depth pixels before calling"
        )
    return p


def _check_method(method: str) -> None:
    if method not in ("auto", "culled", "dense"):
        raise ValueError(f"method must be 'auto', 'culled' or 'dense', got {method!r}")


def _as_batch(grasps: GraspBatch | npt.ArrayLike) -> GraspBatch:
    """Accept a :class:`GraspBatch` or an ``(M, 9)`` array (validated by ``from_array``)."""
    return grasps if isinstance(grasps, GraspBatch) else GraspBatch.from_array(grasps)


# --- grasp-frame tests as affine maps --------------------------------------------------------


def _scaled_frames(
    rotations: npt.NDArray[np.float64],
    centers: npt.NDArray[np.float64],
    widths: npt.NDArray[np.float64],
    depths: npt.NDArray[np.float64],
    spec: GripperSpec,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float]:
    """Affine maps from homogeneous world points to scaled grasp-frame coordinates.

    Row k of ``maps[m]`` applied to ``(p, 1)`` gives (X, Y, Z) with the GSR's bounding box at
    ``|X| <= 1, |Y| <= 1, |Z| < 1``: X maps ``x in [d - span, d]`` to [-1, 1], Y divides y by
    ``w/2 + w_f``, Z divides z by ``h/2``. The closing region is then ``X > kappa_x``,
    ``|Y| < kappa_y[m]`` inside that box.

    Returns:
        ``maps`` ``(M, 3, 4)``, ``kappa_y`` ``(M,)`` and the scalar ``kappa_x``.
    """
    span = spec.finger_length + spec.base_depth + spec.approach_distance
    half_x = span / 2
    half_y = widths / 2 + spec.finger_width
    half_z = spec.height / 2
    axes = np.swapaxes(rotations, 1, 2)  # rows: approach, closing, normal (= R^T)
    # R^T x term by term: the same rounding for a grasp in any batch (einsum's rounding may
    # depend on the batch size, moving points within round-off of a face).
    offsets = axes[:, :, 0] * centers[:, None, 0]
    offsets += axes[:, :, 1] * centers[:, None, 1]
    offsets += axes[:, :, 2] * centers[:, None, 2]
    maps = np.empty((len(widths), 3, 4))
    maps[:, :, :3] = axes
    maps[:, :, 3] = -offsets
    maps[:, 0, 3] -= depths - half_x  # x - (d - span/2)
    maps[:, 0] /= half_x
    maps[:, 1] /= half_y[:, None]
    maps[:, 2] /= half_z
    kappa_x = 1.0 - spec.finger_length / half_x  # x = d - L in scaled units
    kappa_y = (widths / 2) / half_y
    return maps, kappa_y, kappa_x


def _bounding_spheres(
    rotations: npt.NDArray[np.float64],
    centers: npt.NDArray[np.float64],
    widths: npt.NDArray[np.float64],
    depths: npt.NDArray[np.float64],
    spec: GripperSpec,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Centre and radius of the smallest sphere around each grasp's GSR bounding box."""
    span = spec.finger_length + spec.base_depth + spec.approach_distance
    sphere_centers = centers + rotations[:, :, 0] * (depths - span / 2)[:, None]
    half_y = widths / 2 + spec.finger_width
    radii = np.sqrt((span / 2) ** 2 + half_y**2 + (spec.height / 2) ** 2)
    return sphere_centers, radii


# --- work plan: which grasps meet which points ------------------------------------------------


@dataclass(frozen=True)
class _Batch:
    """One kernel call: B jobs, each ``Gt`` grasps against ``Nt`` points.

    Attributes:
        grasp_index: ``(B, Gt)`` grasp indices; ``M`` marks padding.
        point_index: ``(B, Nt)`` indices into the sorted points; ``N`` marks padding (a NaN
            point, which fails every comparison and so is never counted).
    """

    grasp_index: npt.NDArray[np.int64]
    point_index: npt.NDArray[np.int64]


def _dense_plan(m: int, n: int, batch_pairs: int) -> Iterator[_Batch]:
    """Every grasp against every point (no culling), in padded tiles built batch by batch."""
    gt = max(_MIN_JOB_GRASPS, min(_MAX_GRASP_TILE, _next_pow2(m)))
    tiles = _DENSE_POINT_TILES
    nt = tiles[-1] if n > tiles[-1] else tiles[int(np.searchsorted(np.array(tiles), n))]
    g0 = np.arange(0, m, gt)
    p0 = np.arange(0, n, nt)
    n_jobs = len(g0) * len(p0)
    per_batch = max(1, batch_pairs // (gt * nt))
    for s in range(0, n_jobs, per_batch):
        g, p = np.divmod(np.arange(s, min(s + per_batch, n_jobs)), len(p0))
        yield _Batch(
            _pad_ranges(g0[g], np.minimum(gt, m - g0[g]), gt, m),
            _pad_ranges(p0[p], np.minimum(nt, n - p0[p]), nt, n),
        )


def _culled_plan(
    cloud: _CloudIndex,
    maps: npt.NDArray[np.float64],
    sphere_centers: npt.NDArray[np.float64],
    radii: npt.NDArray[np.float64],
    batch_pairs: int,
) -> Iterator[_Batch]:
    """Three culling levels, each conservative, then the exact test on the surviving pairs.

    1. Grasp tiles (:func:`_grasp_tiles`) against point patches (:func:`_make_patches`): a
       patch is a candidate of a tile when its bounding sphere meets the tile's ball
       (:func:`_ball_patches`).
    2. Every grasp of the tile against every candidate patch: the patch's box is dropped when
       it lies entirely beyond one of the GSR box's face pairs (separating-axis test along the
       grasp axes, :func:`_patch_hits`).
    3. The surviving (grasp, patch) pairs are grouped by patch into jobs of up to 32 grasps
       against the patch's points (:func:`_point_batches`), which the kernel tests exactly.
    """
    m, n = len(radii), len(cloud.sorted.points)
    patches, max_abs = cloud.patches, cloud.max_abs
    # Sphere slack: absolute, plus relative to the coordinates' magnitude (the kernel's GSR and
    # the computed sphere centres are off from the exact boxes by round-off of that size).
    slack = _RADIUS_SLACK + _CULL_TOL_F64 * max(max_abs, float(np.abs(sphere_centers).max()))
    test = _patch_maps(maps, cloud, max_abs)
    grasp_ids: list[npt.NDArray[np.int64]] = []
    patch_ids: list[npt.NDArray[np.int64]] = []
    pending = 0
    for tiles, centers, radius in _merge_tile_sizes(
        list(_grasp_tiles(sphere_centers, radii + slack, slack)), m
    ):
        for t0 in range(0, len(tiles), _TILES_PER_GROUP):
            t1 = min(t0 + _TILES_PER_GROUP, len(tiles))
            cand, cand_start = _ball_patches(patches, centers[t0:t1], radius[t0:t1], slack)
            g, p = _patch_hits(test, patches, tiles[t0:t1], cand, cand_start)
            grasp_ids.append(g)
            patch_ids.append(p)
            pending += len(g)
            if pending >= _PENDING_PAIRS:
                yield from _point_batches(grasp_ids, patch_ids, patches, m, n, batch_pairs)
                grasp_ids, patch_ids, pending = [], [], 0
    if pending:
        yield from _point_batches(grasp_ids, patch_ids, patches, m, n, batch_pairs)


def _grasp_tiles(
    sphere_centers: npt.NDArray[np.float64], radii: npt.NDArray[np.float64], slack: float
) -> Iterator[tuple[npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.float64]]]:
    """Tiles of nearby grasps and a ball around each tile's GSR spheres.

    Grasps are ordered along a Morton (Z-order) curve of their GSR sphere centres and cut into
    aligned tiles of 32, 16, ..., 1 grasps; each tile shares one candidate search. A tile is
    split in two when its halves are so much tighter that the smaller candidate sets outweigh
    the lost amortization (cost model ``radius^e * (A + size)``, see _SPLIT_EXPONENT and
    _SPLIT_TILE_COST). Dense regions thus keep big tiles and isolated grasps get their own ball.

    Yields:
        ``(tiles, centers, radii)`` for each tile size: ``(T, size)`` grasp indices (``M``
        pads the last tile), ``(T, 3)`` ball centres and ``(T,)`` radii (grown by ``slack``).
    """
    m = len(radii)
    order = _morton_order(sphere_centers)
    size = _MAX_GRASP_TILE
    slots = np.full(-(-m // size) * size, m, dtype=np.int64)  # M = padding grasp
    slots[:m] = order
    # Padding slots repeat the last real grasp for the tile balls, so they never enlarge them.
    geo = np.append(order, order[-1])[np.minimum(np.arange(len(slots)), m)]
    c_slot, r_slot = sphere_centers[geo].T, radii[geo]
    alive = np.arange(len(slots) // size)  # tiles of the current size still to place
    centers, radius = _tile_balls(c_slot, r_slot, alive, size, slack)
    while len(alive):
        tiles = slots.reshape(-1, size)[alive]
        if size > 1:
            half = size // 2
            kids = (2 * alive[:, None] + np.arange(2)).ravel()
            c2, r2 = _tile_balls(c_slot, r_slot, kids, half, slack)
            parent_cost = radius**_SPLIT_EXPONENT * (_SPLIT_TILE_COST + size)
            child_cost = (r2.reshape(-1, 2) ** _SPLIT_EXPONENT).sum(axis=1) * (
                _SPLIT_TILE_COST + half
            )
            split = child_cost < parent_cost
        else:
            split = np.zeros(len(alive), dtype=bool)
        use = ~split & (tiles[:, 0] < m)  # all-padding tiles hold no grasp
        if use.any():
            yield tiles[use], centers[:, use].T, radius[use]
        if size == 1:
            return
        # The split tiles' halves are the next round's tiles (balls already computed).
        keep = np.repeat(split, 2)
        alive, centers, radius = kids[keep], c2[:, keep], r2[keep]
        size = half


def _merge_tile_sizes(
    classes: list[tuple[npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.float64]]],
    m: int,
) -> list[tuple[npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.float64]]]:
    """Pad the tiles of a rare size to the next size up (grasp ``M``), fewer kernel shapes.

    Every tile size costs fixed per-call overhead downstream; a size with few tiles is cheaper
    padded (the padding grasp fails every test) than run on its own.
    """
    by_size = {c[0].shape[1]: c for c in classes}
    size = 1
    while size < _MAX_GRASP_TILE:
        if size in by_size and len(by_size[size][0]) * size <= _MERGE_SLOTS:
            tiles, centers, radius = by_size.pop(size)
            tiles = np.pad(tiles, ((0, 0), (0, size)), constant_values=m)
            if 2 * size in by_size:
                t2, c2, r2 = by_size[2 * size]
                tiles, centers, radius = (
                    np.concatenate([t2, tiles]),
                    np.concatenate([c2, centers]),
                    np.concatenate([r2, radius]),
                )
            by_size[2 * size] = (tiles, centers, radius)
        size *= 2
    return [by_size[k] for k in sorted(by_size, reverse=True)]


def _tile_balls(
    c_slot: npt.NDArray[np.float64],
    r_slot: npt.NDArray[np.float64],
    tiles: npt.NDArray[np.int64],
    size: int,
    slack: float,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Ball around the spheres of each given tile of ``size`` slots (radius grown by ``slack``).

    Args:
        c_slot: ``(3, slots)`` sphere centres in slot order; r_slot: ``(slots,)`` radii.
        tiles: indices of the tiles (slots ``size * t`` to ``size * t + size - 1``).

    Returns:
        ``(3, T)`` ball centres and ``(T,)`` radii.
    """
    # (3, S, T) and (S, T): numpy reduces over a middle axis much faster than over short rows.
    c = np.ascontiguousarray(c_slot.reshape(3, -1, size)[:, tiles].transpose(0, 2, 1))
    r = np.ascontiguousarray(r_slot.reshape(-1, size)[tiles].T)
    centers = (c.min(axis=1) + c.max(axis=1)) / 2
    d = c - centers[:, None, :]
    dist = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    # The slack covers the round-off of the centre and the distances.
    return centers, (dist + r).max(axis=0) + slack


def _spread_bits(v: npt.NDArray[np.uint64]) -> npt.NDArray[np.uint64]:
    """Move bit i of each (up to 21-bit) value to bit 3 i (standard "part1by2" bit tricks)."""
    v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    return (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)


_MORTON_BITS = 16
_SPREAD_TABLE = _spread_bits(np.arange(1 << _MORTON_BITS, dtype=np.uint64)).astype(np.int64)


def _morton_order(xyz: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
    """Indices that sort points along a Morton (Z-order) curve over their bounding box.

    The codes (up to _MORTON_BITS bits per axis) and the point index share one int64 key, so
    a plain sort orders by code and breaks ties by index.
    """
    index_bits = max(1, (len(xyz) - 1).bit_length())
    bits = max(1, min(_MORTON_BITS, (63 - index_bits) // 3))
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    scale = ((1 << bits) - 1) / np.maximum(hi - lo, 1e-12)
    q = ((xyz - lo) * scale).astype(np.int64)
    code = _SPREAD_TABLE[q[:, 0]] | (_SPREAD_TABLE[q[:, 1]] << 1) | (_SPREAD_TABLE[q[:, 2]] << 2)
    key = (code << index_bits) | np.arange(len(xyz))
    return np.sort(key) & ((1 << index_bits) - 1)


# --- point patches ----------------------------------------------------------------------------


class _SortedPoints(NamedTuple):
    """Points in voxel-key order: each x-y column contiguous and sorted by quantized z.

    Attributes:
        points: ``(N, 3)`` the reordered points (a view of points_t); points_t: the same as a
            contiguous ``(3, N)`` array.
        keys: ``(N,)`` their non-decreasing keys ``(ix * ny + iy) * nz + iz``.
        nz: number of z bins; ``z_step``: their size [m].
    """

    points: npt.NDArray[np.float64]
    points_t: npt.NDArray[np.float64]
    keys: npt.NDArray[np.int64]
    nz: int
    z_step: float


def _sort_points(points: npt.NDArray[np.float64]) -> _SortedPoints:
    """Bucket points into x-y columns of _VOXEL_SIZE, each sorted by z in _Z_STEP bins.

    The bin sizes grow for huge clouds so that the keys always fit in int64 (2^20 bins per
    axis at most).
    """
    n = len(points)
    p = np.ascontiguousarray(points.T)  # (3, N): numpy reduces rows much faster than columns
    origin = p.min(axis=1)
    extent = float((p.max(axis=1) - origin).max())
    steps = np.maximum(np.array([_VOXEL_SIZE, _VOXEL_SIZE, _Z_STEP]), extent / (1 << 20))
    idx = np.floor((p - origin[:, None]) / steps[:, None]).astype(np.int64)
    _, ny, nz = (int(d) for d in idx.max(axis=1) + 1)
    keys = (idx[0] * ny + idx[1]) * nz + idx[2]
    index_bits = max(1, (n - 1).bit_length())
    if int(keys.max()).bit_length() + index_bits <= 63:
        # Key and index in one int64: a plain sort is stable by construction (and fast).
        order = np.sort((keys << index_bits) | np.arange(n)) & ((1 << index_bits) - 1)
    else:
        order = np.argsort(keys, kind="stable")
    points_t = np.take(p, order, axis=1)
    return _SortedPoints(
        points_t.T,  # a view: one gather serves both layouts
        points_t,
        np.take(keys, order),
        nz,
        float(steps[2]),
    )


class _Patches(NamedTuple):
    """Runs of sorted points with their axis-aligned bounding boxes.

    Attributes:
        start, length: ``(P,)`` index range of each patch in the sorted points.
        centers, radii: ``(3, P)``, ``(P,)`` bounding spheres of the boxes (the culling tests
            grow the radii by their slack).
        origin: ``(3,)`` the centre of the patch centres, origin of the box columns.
        box_c: ``(4, P + 1)`` columns ``(c - origin, 1)`` (c the box centre).
        box_e: ``(4, P + 1)`` columns ``(e, 1)`` (e the box half extents).
            Column P of both (NaN) pads jobs and fails every test.
        reach: largest ``|c - origin|_inf + |e|_inf`` of the patches.
    """

    start: npt.NDArray[np.int64]
    length: npt.NDArray[np.int64]
    centers: npt.NDArray[np.float64]
    radii: npt.NDArray[np.float64]
    origin: npt.NDArray[np.float64]
    box_c: npt.NDArray[np.float64]
    box_e: npt.NDArray[np.float64]
    reach: float


def _make_patches(sp: _SortedPoints) -> _Patches:
    """Cut the sorted points into patches: one x-y column, one _PATCH_Z layer, <= _PATCH_POINTS.

    Within a column the points are z-sorted, so the pieces of a long run are thin z slices.
    """
    ratio = max(1, round(_PATCH_Z / sp.z_step))
    layer = sp.keys // sp.nz * (sp.nz // ratio + 1) + sp.keys % sp.nz // ratio
    run_start = np.concatenate([[0], np.flatnonzero(np.diff(layer)) + 1])
    run_len = np.diff(np.append(run_start, len(layer)))
    owner, offset, length = _split(run_len, _PATCH_POINTS)
    start = run_start[owner] + offset
    lo = np.minimum.reduceat(sp.points_t, start, axis=1)  # (3, P)
    hi = np.maximum.reduceat(sp.points_t, start, axis=1)
    centers = (lo + hi) / 2
    half = (hi - lo) / 2
    origin = (centers.min(axis=1) + centers.max(axis=1)) / 2
    local = centers - origin[:, None]
    box_c = np.full((4, len(start) + 1), np.nan)
    box_c[:3, :-1] = local
    box_c[3, :-1] = 1.0
    box_e = np.full((4, len(start) + 1), np.nan)
    box_e[:3, :-1] = half
    box_e[3, :-1] = 1.0
    reach = float((np.abs(local).max(axis=0) + half.max(axis=0)).max())
    radii = np.sqrt(half[0] ** 2 + half[1] ** 2 + half[2] ** 2)
    return _Patches(start, length, centers, radii, origin, box_c, box_e, reach)


class _CloudIndex(NamedTuple):
    """Everything the culled path needs of a (non-empty) cloud, independent of the grasps.

    Attributes:
        sorted: the points in voxel-key order (:func:`_sort_points`).
        patches: their patches (:func:`_make_patches`).
        max_abs: the largest absolute coordinate of the cloud.
        box_c32, box_e32: ``patches.box_c`` and ``patches.box_e`` as float32 (the patch test's
            usual type).
        points_h: ``(4, N + 1)`` float64 homogeneous sorted points, last column NaN (the
            padding point of the NumPy kernel).
    """

    sorted: _SortedPoints
    patches: _Patches
    max_abs: float
    box_c32: npt.NDArray[np.float32]
    box_e32: npt.NDArray[np.float32]
    points_h: npt.NDArray[np.float64]


def _build_cloud_index(points: npt.NDArray[np.float64]) -> _CloudIndex:
    """Sort and patch a validated, non-empty ``(N, 3)`` float64 cloud (see :class:`PointIndex`)."""
    sp = _sort_points(points)
    patches = _make_patches(sp)
    n = len(points)
    points_h = np.ones((4, n + 1))
    points_h[:3, :n] = sp.points_t
    points_h[:, n] = np.nan
    for a in (*sp, *patches, points_h):
        if isinstance(a, np.ndarray):
            a.flags.writeable = False  # shared by every call on this cloud
    box_c32, box_e32 = patches.box_c.astype(np.float32), patches.box_e.astype(np.float32)
    box_c32.flags.writeable = box_e32.flags.writeable = False
    return _CloudIndex(sp, patches, float(np.abs(sp.points_t).max()), box_c32, box_e32, points_h)


def _ball_patches(
    patches: _Patches,
    centers: npt.NDArray[np.float64],
    radii: npt.NDArray[np.float64],
    slack: float,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Patches whose bounding spheres (radii grown by ``slack``) meet each ball.

    ``|c - c_p|^2 - (r + r_p)^2`` is expanded into one float32 matrix product over all (ball,
    patch) pairs, relative to the patches' origin; a tolerance far above its round-off (terms
    up to ``scale``, relative error below 1e-6) keeps the test conservative. (float64 when
    ``scale`` is huge, see _F32_SAFE.)

    Returns:
        ``(cand, start)``: the candidates of ball i are ``cand[start[i]:start[i + 1]]``.
    """
    ct = centers - patches.origin
    cp = patches.centers - patches.origin[:, None]  # (3, P)
    rp = patches.radii + slack
    ct2 = np.einsum("ij,ij->i", ct, ct)
    cp2 = cp[0] ** 2 + cp[1] ** 2 + cp[2] ** 2
    scale = (np.sqrt(ct2.max()) + np.sqrt(cp2.max())) ** 2 + (radii.max() + rp.max()) ** 2
    dtype = np.float32 if scale < _F32_SAFE**2 else np.float64
    n_p = len(rp)
    # Rows per BLAS product (see _BLAS_ITEM_MACS); NaN padding rows fail every test.
    item = max(1, min(16, _BLAS_ITEM_MACS // (6 * n_p)))
    rows = np.full((-(-len(ct) // item) * item, 6), np.nan, dtype=dtype)
    rows[: len(ct), 0] = ct2 - radii**2 - _CULL_TOL_F32 * scale
    rows[: len(ct), 1] = 1.0
    rows[: len(ct), 2:5] = -2.0 * ct
    rows[: len(ct), 5] = -2.0 * radii
    cols = np.empty((6, n_p), dtype=dtype)
    cols[0] = 1.0
    cols[1] = cp2 - rp**2
    cols[2:5] = cp
    cols[5] = rp
    step = max(1, _BALL_TEST_CHUNK // (n_p * item)) * item
    flat = [
        np.flatnonzero(np.matmul(rows[t0 : t0 + step].reshape(-1, item, 6), cols) <= 0.0) + t0 * n_p
        for t0 in range(0, len(rows), step)
    ]
    tile, cand = np.divmod(np.concatenate(flat), n_p)
    counts = np.bincount(tile, minlength=len(ct))
    return cand, np.concatenate([[0], np.cumsum(counts)])


class _PatchTest(NamedTuple):
    """Operands of the patch-vs-GSR test (:func:`_patch_maps`), all of one float type.

    Attributes:
        wq, wr: ``(M + 1, 3, 4)`` per-grasp matrices (row M: NaN padding grasp).
        box_c, box_e: ``(4, P + 1)`` the patch columns of :class:`_Patches`.
    """

    wq: npt.NDArray[np.floating]
    wr: npt.NDArray[np.floating]
    box_c: npt.NDArray[np.floating]
    box_e: npt.NDArray[np.floating]


def _patch_maps(maps: npt.NDArray[np.float64], cloud: _CloudIndex, max_abs: float) -> _PatchTest:
    """Per-grasp ``(3, 4)`` matrices of the patch test, in float32 unless magnitudes are huge.

    For a patch box with centre c and half extents e, ``wq[m] @ (c - origin, 1)`` gives the
    centre's scaled grasp coordinates ``Q_k`` (k = X, Y, Z; ``maps[m]`` moved to the patches'
    origin) and ``wr[m] @ (e, 1)`` the box's half extent along each grasp axis plus one plus a
    margin, ``R_k = |maps[m, k, :3]| . e + 1 + tol_k``. Every point of the patch has a kernel
    coordinate ``|V_k| >= |Q_k| - (R_k - 1 - tol_k) - err``, so the patch cannot hold a GSR
    point when ``|Q_k| > R_k`` for some k, as long as ``tol_k`` exceeds the round-off ``err``
    of both evaluations: float32 here (terms up to ``|maps[m, k, :3]|_1 * reach`` and the
    moved offset; relative round-off below 1e-6) and float64 in the kernel (terms up to
    ``|maps[m, k, :3]|_1 * max_abs`` and ``|maps[m, k, 3]|``; below 1e-15), bounded with a
    wide margin by _CULL_TOL_F32 and _CULL_TOL_F64.
    """
    m = len(maps)
    patches = cloud.patches
    lin = np.abs(maps[:, :, :3])
    norm1 = lin[:, :, 0] + lin[:, :, 1] + lin[:, :, 2]
    o = patches.origin
    offset = maps[:, :, 3]
    moved = offset + maps[:, :, 0] * o[0] + maps[:, :, 1] * o[1] + maps[:, :, 2] * o[2]
    tol = _CULL_TOL_F32 * (norm1 * patches.reach + np.abs(moved) + 1.0)
    tol += _CULL_TOL_F64 * (norm1 * max_abs + np.abs(offset) + 1.0)
    big = max(float(norm1.max()), float(np.abs(moved).max()), float(tol.max()), patches.reach)
    dtype = np.float32 if big < _F32_SAFE else np.float64
    wq = np.empty((m + 1, 3, 4), dtype=dtype)
    wq[:m, :, :3] = maps[:, :, :3]
    wq[:m, :, 3] = moved
    wr = np.empty((m + 1, 3, 4), dtype=dtype)
    wr[:m, :, :3] = lin
    wr[:m, :, 3] = 1.0 + tol
    wq[m] = wr[m] = np.nan
    if dtype == np.float32:
        return _PatchTest(wq, wr, cloud.box_c32, cloud.box_e32)
    return _PatchTest(wq, wr, patches.box_c, patches.box_e)


def _patch_hits(
    test: _PatchTest,
    patches: _Patches,
    tiles: npt.NDArray[np.int64],
    cand: npt.NDArray[np.int64],
    cand_start: npt.NDArray[np.int64],
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """The (grasp, patch) pairs of each tile whose patch box may meet the grasp's GSR box.

    Separating-axis test along the three grasp axes, with the margins of :func:`_patch_maps`
    (a patch is dropped only when it lies entirely beyond a GSR face pair).

    Returns:
        ``(grasps, patches)`` index arrays of the surviving pairs.
    """
    wq, wr = test.wq, test.wr
    gt = tiles.shape[1]
    cand_slots = np.append(cand, len(patches.start))  # slot len(cand) = the NaN padding patch
    owner, offset, length = _split(np.diff(cand_start), int(_PATCH_TILES[-1]))
    size = _coarsen(_PATCH_TILES[np.searchsorted(_PATCH_TILES, length)], _PATCH_TILES, gt)
    out_g, out_p = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    for pt in np.unique(size):
        jobs = np.flatnonzero(size == pt)
        pt = int(pt)
        all_p = np.take(
            cand_slots,
            _pad_ranges(cand_start[owner[jobs]] + offset[jobs], length[jobs], pt, len(cand)),
        )
        all_g = np.take(tiles, owner[jobs], axis=0)
        per_batch = max(1, _BATCH_PAIRS // (gt * pt))
        for s in range(0, len(jobs), per_batch):
            pidx, gidx = all_p[s : s + per_batch], all_g[s : s + per_batch]
            b = len(pidx)
            c = np.take(test.box_c, pidx, axis=1).transpose(1, 0, 2)  # (B, 4, Pt)
            e = np.take(test.box_e, pidx, axis=1).transpose(1, 0, 2)
            q = np.matmul(np.take(wq, gidx, axis=0).reshape(b, 3 * gt, 4), c)
            r = np.matmul(np.take(wr, gidx, axis=0).reshape(b, 3 * gt, 4), e)
            np.abs(q, out=q)
            near = np.less_equal(q, r).reshape(b, gt, 3, pt)
            hit = near[:, :, 0]
            hit &= near[:, :, 1]
            hit &= near[:, :, 2]
            flat = np.flatnonzero(hit)  # (job * gt + grasp) * pt + patch
            row = flat // pt
            out_g.append(np.take(gidx, row))
            out_p.append(np.take(pidx, flat - (row - row // gt) * pt))
    return np.concatenate(out_g), np.concatenate(out_p)


def _point_batches(
    grasp_ids: list[npt.NDArray[np.int64]],
    patch_ids: list[npt.NDArray[np.int64]],
    patches: _Patches,
    m: int,
    n: int,
    batch_pairs: int,
) -> Iterator[_Batch]:
    """Kernel batches for (grasp, patch) pairs: grouped by patch, up to 32 grasps per job.

    A patch's grasps are cut into jobs of 32 and a remainder padded to a power of two (at
    least _MIN_JOB_GRASPS); its points are padded to a multiple of 8.
    """
    p = np.concatenate(patch_ids)
    n_patches = len(patches.start)
    g = np.concatenate(grasp_ids)
    g_sorted = np.empty(len(p) + 1, np.int64)
    g_sorted[-1] = m  # slot len(p) = padding grasp
    shift = max(1, m.bit_length())
    if n_patches.bit_length() + shift <= 63:
        # One int64 key (patch, grasp): a plain sort groups the pairs by patch, grasps ascending.
        np.bitwise_and(np.sort((p << shift) | g), (1 << shift) - 1, out=g_sorted[:-1])
    else:
        g_sorted[:-1] = g[np.lexsort((g, p))]
    counts = np.bincount(p, minlength=n_patches)
    run_start = np.cumsum(counts) - counts
    owner, offset, length = _split(counts, _MAX_GRASP_TILE)
    plen = patches.length[owner]
    nt = -(-plen // 8) * 8
    gt = np.maximum(_MIN_JOB_GRASPS, np.left_shift(1, np.ceil(np.log2(length)).astype(np.int64)))
    grasp_sizes = _MIN_JOB_GRASPS << np.arange((_MAX_GRASP_TILE // _MIN_JOB_GRASPS).bit_length())
    for nt_class in np.unique(nt):
        sel = nt == nt_class
        gt[sel] = _coarsen(gt[sel], grasp_sizes, int(nt_class))
    cls = gt * (_PATCH_POINTS + 1) + nt
    for job_class in np.unique(cls):
        jobs = np.flatnonzero(cls == job_class)
        gtj, ntj = int(gt[jobs[0]]), int(nt[jobs[0]])
        all_g = np.take(
            g_sorted, _pad_ranges(run_start[owner[jobs]] + offset[jobs], length[jobs], gtj, len(p))
        )
        all_p = _pad_ranges(patches.start[owner[jobs]], plen[jobs], ntj, n)
        per_batch = max(1, batch_pairs // (gtj * ntj))
        for s in range(0, len(jobs), per_batch):
            yield _Batch(all_g[s : s + per_batch], all_p[s : s + per_batch])


# --- small index helpers ---------------------------------------------------------------------


def _next_pow2(k: int) -> int:
    return 1 << max(0, int(k) - 1).bit_length()


def _split(
    counts: npt.NDArray[np.int64], tile: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Split each of ``counts`` into tiles of at most ``tile``: (owner, offset, length) per tile."""
    n_tiles = -(-np.asarray(counts, dtype=np.int64) // tile)
    owner = np.repeat(np.arange(len(counts)), n_tiles)
    first = np.cumsum(n_tiles) - n_tiles
    offset = (np.arange(len(owner)) - first[owner]) * tile
    return owner, offset, np.minimum(tile, counts[owner] - offset)


def _coarsen(
    size: npt.NDArray[np.int64], choices: npt.NDArray[np.int64], other: int
) -> npt.NDArray[np.int64]:
    """Raise rare job sizes to the next of ``choices`` (ascending) to save per-call overhead.

    A size class moves up while its padding would add at most _MERGE_PAIRS pairs (``other``
    is the job's other dimension).
    """
    size = size.copy()
    for small, big in zip(choices[:-1], choices[1:], strict=True):
        sel = size == small
        if 0 < sel.sum() * (big - small) * other <= _MERGE_PAIRS:
            size[sel] = big
    return size


def _pad_ranges(
    starts: npt.NDArray[np.int64], lengths: npt.NDArray[np.int64], size: int, pad: int
) -> npt.NDArray[np.int64]:
    """``(len(starts), size)`` rows ``start + arange(size)``, entries past ``length`` = ``pad``."""
    ar = np.arange(size)
    lengths = np.asarray(lengths)
    rows = np.asarray(starts)[:, None] + ar
    if len(lengths) and lengths.min() < size:
        # One masked write (boolean row selection of the short rows copies them twice).
        np.copyto(rows, pad, where=ar >= lengths[:, None])
    return rows


# --- kernels ---------------------------------------------------------------------------------


_BYTE_SUM = np.uint64(0x0101010101010101)


def _row_counts(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.int64]:
    """Count True along the last axis (length a multiple of 8, at most 2040) fast.

    The bool bytes are summed as uint64 words, which adds 8 byte lanes at once (with at most
    255 words per row no lane overflows). Rows of at most 255 entries then sum their 8 lanes
    with one multiplication (the top byte of ``word * 0x0101...01`` is the lane sum); longer
    rows sum the lanes as bytes.
    """
    words = mask.view(np.uint64)
    if words.shape[-1] == 1:
        total = words[..., 0]
    elif words.shape[-1] == 2:
        total = words[..., 0] + words[..., 1]
    else:
        total = words.sum(axis=-1, dtype=np.uint64)
    if mask.shape[-1] <= 255:
        return ((total * _BYTE_SUM) >> np.uint64(56)).astype(np.int64)
    return total.view(np.uint8).reshape(*mask.shape[:-1], 8).sum(axis=-1, dtype=np.int64)


def _kernel_numpy(
    axes_maps: tuple[npt.NDArray[np.float64], ...],
    kappa_y: npt.NDArray[np.float64],
    kappa_x: float,
    points_h: npt.NDArray[np.float64],
    batch: _Batch,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Counts ``(outer box, closing region)`` per (job, grasp slot) of one batch.

    ``axes_maps`` are the X, Y and Z rows of the maps as three contiguous ``(M + 1, 4)``
    arrays, and ``kappa_y`` ``(M + 1,)``, each with a padding row at index M; ``points_h`` is
    ``(4, N + 1)`` homogeneous sorted points whose last column is the NaN padding point.
    """
    gi, pi = batch.grasp_index, batch.point_index
    # np.take is several times faster than fancy indexing for these gathers.
    p = np.take(points_h, pi, axis=1).transpose(1, 0, 2)  # (B, 4, Nt)
    x, y, z = (np.matmul(np.take(a, gi, axis=0), p) for a in axes_maps)  # (B, Gt, Nt) each
    np.abs(y, out=y)
    np.abs(z, out=z)
    outer = np.less_equal(x, 1.0)
    outer &= np.greater_equal(x, -1.0)
    outer &= np.less_equal(y, 1.0)
    outer &= np.less(z, 1.0)
    closing = np.greater(x, kappa_x)
    closing &= np.less(y, np.take(kappa_y, gi)[:, :, None])
    closing &= outer
    return _row_counts(outer), _row_counts(closing)


def _kernel_operands(
    maps: npt.NDArray[np.float64],
    plan_points: npt.NDArray[np.float64],
    index: _CloudIndex | None,
) -> tuple[tuple[npt.NDArray[np.float64], ...], npt.NDArray[np.float64]]:
    """:func:`_kernel_numpy`'s ``axes_maps`` (X, Y, Z rows with a padding grasp row) and
    ``points_h`` (homogeneous points with a NaN padding column) for a plan's maps and points."""
    maps = np.concatenate([maps, np.zeros((1, 3, 4))])
    axes_maps = tuple(np.ascontiguousarray(maps[:, k]) for k in range(3))
    if index is not None:
        return axes_maps, index.points_h
    n = len(plan_points)
    points_h = np.ones((4, n + 1))
    points_h[:3, :n] = plan_points.T
    points_h[:, n] = np.nan
    return axes_maps, points_h


def _run_numpy(
    cloud: PointIndex | npt.NDArray[np.float64],
    grasps: GraspBatch,
    spec: GripperSpec,
    method: Method,
) -> GsrCounts:
    m, n = len(grasps), len(cloud)
    if m == 0 or n == 0:
        return GsrCounts(np.zeros(m, np.int64), np.zeros(m, np.int64))
    r = grasps.rotations()
    maps, kappa_y, kappa_x = _scaled_frames(r, grasps.centers, grasps.widths, grasps.depths, spec)
    plan, plan_points, index = _make_plan(cloud, r, grasps, spec, method, _BATCH_PAIRS, maps)
    axes_maps, points_h = _kernel_operands(maps, plan_points, index)
    kappa_y = np.append(kappa_y, 0.0)
    # Slot M collects the padding grasps' counts and is dropped.
    outer = np.zeros(m + 1, np.int64)
    closing = np.zeros(m + 1, np.int64)
    for batch in plan:
        o, c = _kernel_numpy(axes_maps, kappa_y, kappa_x, points_h, batch)
        # A grasp may appear in several jobs of one batch: add.at accumulates repeated indices
        # (plain fancy-index += would drop them); its 1-D form is the fast one.
        index = batch.grasp_index.ravel()
        np.add.at(outer, index, o.ravel())
        np.add.at(closing, index, c.ravel())
    return GsrCounts(outer[:m] - closing[:m], closing[:m])


def _make_plan(
    cloud: PointIndex | npt.NDArray[np.float64],
    rotations: npt.NDArray[np.float64],
    grasps: GraspBatch,
    spec: GripperSpec,
    method: Method,
    batch_pairs: int,
    maps: npt.NDArray[np.float64] | None = None,
) -> tuple[Iterator[_Batch], npt.NDArray[np.float64], _CloudIndex | None]:
    """Pick dense or culled work for a non-empty cloud.

    ``cloud`` is a :class:`PointIndex` or validated ``(N, 3)`` float64 points (sorted and
    patched here when the culled path needs it); ``maps`` are the ``(M, 3, 4)``
    :func:`_scaled_frames` of the grasps (computed when None).

    Returns:
        ``(plan, points, index)``: the kernel batches, the ``(N, 3)`` points in the order their
        point indices refer to, and the culling index (None on the dense path).
    """
    points = cloud.points if isinstance(cloud, PointIndex) else cloud
    m, n = len(grasps), len(points)
    if method == "dense" or (method == "auto" and m * n <= _DENSE_PAIRS):
        return _dense_plan(m, n, batch_pairs), points, None
    if maps is None:
        maps = _scaled_frames(rotations, grasps.centers, grasps.widths, grasps.depths, spec)[0]
    index = cloud.culling if isinstance(cloud, PointIndex) else None
    if index is None:
        index = _build_cloud_index(points)
    centers, radii = _bounding_spheres(
        rotations, grasps.centers, grasps.widths, grasps.depths, spec
    )
    plan = _culled_plan(index, maps, centers, radii, batch_pairs)
    return plan, index.sorted.points, index


# --- reusable per-cloud index ----------------------------------------------------------------


class PointIndex:
    """A scene's point cloud prepared once for many collision queries.

    Every NumPy function of this module (and :func:`gsr_counts_torch`) accepts a
    ``PointIndex`` in place of the raw ``(N, 3)`` points and returns exactly the same counts.
    Building it validates the points and does the per-cloud work of the culled path (sorting
    the points into x-y columns, cutting them into patches with bounding boxes), which a call
    with raw points repeats every time: worth it whenever the same cloud meets several grasp
    batches (a scene's cloud is fixed while its grasps are labelled or filtered batch by batch).

    The index holds a private read-only copy of the points, so later changes to the caller's
    array do not affect it. An empty cloud (``N = 0``) is allowed (every count is 0).

    Args:
        points: ``(N, 3)`` scene points in the world frame (finite).

    Raises:
        ValueError: on a bad shape or NaN/inf points.

    Example::

        index = PointIndex(points)                # once per scene
        for grasps in batches:
            n = grasp_collisions(index, grasps)   # == grasp_collisions(points, grasps)
    """

    __slots__ = ("_culling", "_points")

    def __init__(self, points: npt.ArrayLike) -> None:
        p = np.array(_check_points(points), dtype=np.float64, order="C", copy=True)
        p.flags.writeable = False
        self._points = p
        self._culling = _build_cloud_index(p) if len(p) else None

    @property
    def points(self) -> npt.NDArray[np.float64]:
        """The ``(N, 3)`` float64 points in their original order (read-only)."""
        return self._points

    @property
    def culling(self) -> _CloudIndex | None:
        """The culled path's sorted points and patches (None for an empty cloud)."""
        return self._culling

    def __len__(self) -> int:
        return len(self._points)

    def __repr__(self) -> str:
        n_patches = 0 if self._culling is None else len(self._culling.patches.start)
        return f"PointIndex({len(self._points)} points, {n_patches} patches)"


def _as_cloud(points: PointIndex | npt.ArrayLike) -> PointIndex | npt.NDArray[np.float64]:
    """A :class:`PointIndex` as is, anything else validated by :func:`_check_points`."""
    return points if isinstance(points, PointIndex) else _check_points(points)


# --- public NumPy API ------------------------------------------------------------------------


def gsr_counts(
    points: PointIndex | npt.ArrayLike,
    grasps: GraspBatch | npt.ArrayLike,
    spec: GripperSpec = ROBOTIQ_2F85,
    *,
    method: Method = "auto",
) -> GsrCounts:
    """Points inside each grasp's GSR and inside its closing region, in one pass.

    Args:
        points: ``(N, 3)`` scene points in the world frame (finite), or a :class:`PointIndex`
            of them (same counts, without the per-cloud work).
        grasps: M grasps, a :class:`GraspBatch` or an ``(M, 9)`` array.
        spec: gripper dimensions.
        method: ``"culled"`` (spatial culling), ``"dense"`` (every pair; for tiny inputs) or
            ``"auto"`` (dense below a small size). All give the same counts.

    Returns:
        :class:`GsrCounts` with ``(M,)`` int64 ``collisions`` and ``closing``.

    Raises:
        ValueError: on bad shapes or non-finite points/grasps.
    """
    _check_method(method)
    return _run_numpy(_as_cloud(points), _as_batch(grasps), spec, method)


def grasp_collisions(
    points: PointIndex | npt.ArrayLike,
    grasps: GraspBatch | npt.ArrayLike,
    spec: GripperSpec = ROBOTIQ_2F85,
) -> npt.NDArray[np.int64]:
    """The exact collision function C(P, G): number of points inside each grasp's GSR.

    Args:
        points: ``(N, 3)`` scene points in the world frame, or a :class:`PointIndex` of them
            (build one per scene when it meets many grasp batches).
        grasps: M grasps, a :class:`GraspBatch` or an ``(M, 9)`` array.
        spec: gripper dimensions.

    Returns:
        ``(M,)`` int64 counts.

    Raises:
        ValueError: on bad shapes or non-finite values.
    """
    return gsr_counts(points, grasps, spec).collisions


def grasp_collides(
    points: PointIndex | npt.ArrayLike,
    grasps: GraspBatch | npt.ArrayLike,
    spec: GripperSpec = ROBOTIQ_2F85,
    threshold: int = 0,
) -> npt.NDArray[np.bool_]:
    """True where more than ``threshold`` points lie in the GSR (the paper uses 0).

    ``points`` is an ``(N, 3)`` cloud or a :class:`PointIndex` of it.
    """
    return grasp_collisions(points, grasps, spec) > threshold


def grown_gsr(grasps: GraspBatch, spec: GripperSpec, grow: float) -> tuple[GraspBatch, GripperSpec]:
    """The grasps and spec whose GSR is the given one grown by ``grow`` [m] on every face (< 0:
    shrunk).

    In the grasp frame the GSR is ``|z| < h/2``, ``|y| <= w/2 + w_f``, ``d - L - b - a <= x <=
    d`` minus the closing region ``x > d - L``, ``|y| < w/2`` (module docstring);
    ``w - 2g``, ``d + g``, ``w_f + 2g``, ``h + 2g``, ``a + 2g`` move each of those faces ``g``
    outwards.
    """
    if grow == 0.0:
        return grasps, spec
    a = grasps.to_array()
    a[:, 7] = np.maximum(a[:, 7] - 2 * grow, 0.0)
    a[:, 8] += grow
    grown = dataclasses.replace(
        spec,
        finger_width=spec.finger_width + 2 * grow,
        height=spec.height + 2 * grow,
        approach_distance=spec.approach_distance + 2 * grow,
    )
    return GraspBatch.from_array(a), grown


def gsr_counts_grown(
    points: PointIndex | npt.ArrayLike,
    grasps: GraspBatch | npt.ArrayLike,
    grows: tuple[float, ...],
    spec: GripperSpec = ROBOTIQ_2F85,
    *,
    method: Method = "auto",
) -> GsrCounts:
    """:func:`gsr_counts` of the GSR grown by each of ``grows`` [m] (:func:`grown_gsr`), in one
    pass: ``(M, K)`` int64 ``collisions`` and ``closing``, column k for ``grows[k]``.

    The work is planned (culled) once for the largest growth, whose region holds every smaller
    one, and each point is mapped once into that region's scaled frame, where every growth's
    faces are planes at thresholds: ``|X| <= 1 - (G - g) / h_x``, ``|Y| <= hy_g / hy_G``,
    ``|Z| < hz_g / hz_G`` for the box and ``X > 1 - (L + G - g) / h_x``, ``|Y| < (w_g / 2) / hy_G``
    for the closing region (``G`` the largest growth, ``h``/``hy``/``hz`` half extents). So it
    gives the counts of ``len(grows)`` calls of :func:`gsr_counts`, except for points within
    round-off (~1e-16 m) of a face, in a fraction of their time.
    """
    _check_method(method)
    grows = tuple(float(g) for g in grows)
    if not grows or not all(np.isfinite(grows)):
        raise ValueError(f"grows must be a non-empty tuple of finite growths, got {grows}")
    cloud, batch = _as_cloud(points), _as_batch(grasps)
    m, n, k = len(batch), len(cloud), len(grows)
    if m == 0 or n == 0:
        return GsrCounts(np.zeros((m, k), np.int64), np.zeros((m, k), np.int64))
    top = max(grows)
    big, big_spec = grown_gsr(batch, spec, top)
    r = big.rotations()
    maps, _, _ = _scaled_frames(r, big.centers, big.widths, big.depths, big_spec)
    plan, plan_points, index = _make_plan(cloud, r, big, big_spec, method, _BATCH_PAIRS, maps)
    half_x = (big_spec.finger_length + big_spec.base_depth + big_spec.approach_distance) / 2
    half_y_top = big.widths / 2 + big_spec.finger_width
    x_lim, z_lim, cx, y_lim, cy = [], [], [], [], []
    for g in grows:
        w_g = np.maximum(batch.widths - 2 * g, 0.0)
        x_lim.append(1.0 - (top - g) / half_x)
        z_lim.append((spec.height / 2 + g) / (big_spec.height / 2))
        cx.append(1.0 - (spec.finger_length + top - g) / half_x)
        y_lim.append(np.append((w_g / 2 + spec.finger_width + 2 * g) / half_y_top, 0.0))
        cy.append(np.append((w_g / 2) / half_y_top, 0.0))
    axes_maps, points_h = _kernel_operands(maps, plan_points, index)
    outer = np.zeros((k, m + 1), np.int64)  # slot M collects the padding grasps' counts
    closing = np.zeros((k, m + 1), np.int64)
    for job in plan:
        gi, pi = job.grasp_index, job.point_index
        ph = np.take(points_h, pi, axis=1).transpose(1, 0, 2)  # (B, 4, Nt)
        x, y, z = (np.matmul(np.take(a, gi, axis=0), ph) for a in axes_maps)
        np.abs(y, out=y)
        np.abs(z, out=z)
        ax = np.abs(x)
        flat = gi.ravel()
        for j in range(k):
            box = np.less_equal(ax, x_lim[j])
            box &= np.less_equal(y, np.take(y_lim[j], gi)[:, :, None])
            box &= np.less(z, z_lim[j])
            inner = np.greater(x, cx[j])
            inner &= np.less(y, np.take(cy[j], gi)[:, :, None])
            inner &= box
            np.add.at(outer[j], flat, _row_counts(box).ravel())
            np.add.at(closing[j], flat, _row_counts(inner).ravel())
    return GsrCounts((outer[:, :m] - closing[:, :m]).T.copy(), closing[:, :m].T.copy())


def housing_region(
    grasps: GraspBatch | npt.ArrayLike, spec: GripperSpec = ROBOTIQ_2F85, grow: float = 0.0
) -> tuple[GraspBatch, GripperSpec]:
    """The grasps and spec whose GSR is each grasp's palm-housing box at its final pose, grown
    by ``grow`` [m] on every face (< 0: shrunk).

    Not part of the paper's C(P, G): its GSR is a 2 cm slab through the fingers (``h``), while
    the 2F-85's housing is a box ``HOUSING_LENGTH`` deep behind the palm face (``x`` in
    ``[d - L - HOUSING_LENGTH, d - L]``), ``2 PALM_HALF_Y`` wide and ``2 PALM_HALF_Z`` tall, so
    a neighbour beside the finger plane hits the housing without entering the GSR. With zero
    width the GSR's closing region is empty and its fingers merge into one box ``|y| <= w_f``:
    a grasp of width 0 and depth ``d - L`` with ``w_f = PALM_HALF_Y``, ``h = 2 PALM_HALF_Z``,
    ``L = HOUSING_LENGTH`` and no base or approach volume has exactly the housing as its GSR,
    so the housing is counted by the same exact, culled kernels as the GSR.
    """
    from ncd_bench.gripper import HOUSING_LENGTH, PALM_HALF_Y, PALM_HALF_Z

    a = _as_batch(grasps).to_array()
    a[:, 8] += grow - spec.finger_length
    a[:, 7] = 0.0
    box = dataclasses.replace(
        spec,
        finger_width=PALM_HALF_Y + grow,
        height=2 * (PALM_HALF_Z + grow),
        finger_length=HOUSING_LENGTH + 2 * grow,
        base_depth=0.0,
        approach_distance=0.0,
    )
    return GraspBatch.from_array(a), box


def housing_collisions(
    points: PointIndex | npt.ArrayLike,
    grasps: GraspBatch | npt.ArrayLike,
    spec: GripperSpec = ROBOTIQ_2F85,
) -> npt.NDArray[np.int64]:
    """Points inside the palm housing of each grasp's final pose, ``(M,)``
    (:func:`housing_region`). ``points`` is an ``(N, 3)`` cloud or a :class:`PointIndex`."""
    batch, box = housing_region(grasps, spec)
    return gsr_counts(points, batch, box).collisions


#: What a collision check tests: the paper's GSR (``"gsr"``), or the GSR and the palm housing
#: (``"body"``, :func:`housing_region`), the whole 2F-85 around the fingers.
CollisionRegion = Literal["gsr", "body"]
COLLISION_REGIONS: tuple[str, ...] = ("gsr", "body")


def region_collides(
    points: PointIndex | npt.ArrayLike,
    grasps: GraspBatch | npt.ArrayLike,
    region: CollisionRegion = "gsr",
    spec: GripperSpec = ROBOTIQ_2F85,
    grow: float = 0.0,
) -> npt.NDArray[np.bool_]:
    """True where a point lies in the grasp's collision ``region`` (``"gsr"``: C(P, G) > 0),
    every volume of it grown by ``grow`` [m] on every face (< 0: shrunk; :func:`grown_gsr`)."""
    if region not in COLLISION_REGIONS:
        raise ValueError(f"region must be one of {COLLISION_REGIONS}, got {region!r}")
    cloud = _as_cloud(points)
    batch = _as_batch(grasps)
    hit = grasp_collides(cloud, *grown_gsr(batch, spec, grow))
    if region == "body":
        box_grasps, box = housing_region(batch, spec, grow)
        hit |= gsr_counts(cloud, box_grasps, box).collisions > 0
    return hit


def empty_grasps(
    points: PointIndex | npt.ArrayLike,
    grasps: GraspBatch | npt.ArrayLike,
    spec: GripperSpec = ROBOTIQ_2F85,
    min_points: int = DEFAULT_EMPTY_MIN_POINTS,
) -> npt.NDArray[np.bool_]:
    """True where fewer than ``min_points`` points lie between the fingers.

    The closing region is ``d - L < x <= d``, ``|y| < w/2``, ``|z| < h/2`` in the grasp frame.
    ``points`` is an ``(N, 3)`` cloud or a :class:`PointIndex` of it.
    """
    return gsr_counts(points, grasps, spec).closing < min_points


# --- torch API -------------------------------------------------------------------------------


def _check_tensors(points: torch.Tensor | PointIndex, grasps_array: torch.Tensor) -> None:
    import torch

    if not isinstance(points, PointIndex) and (points.ndim != 2 or points.shape[1] != 3):
        raise ValueError(f"points must have shape (N, 3), got {tuple(points.shape)}")
    if grasps_array.ndim != 2 or grasps_array.shape[1] != GRASP_ARRAY_LEN:
        raise ValueError(
            f"grasps_array must have shape (M, {GRASP_ARRAY_LEN}), got {tuple(grasps_array.shape)}"
        )
    if not isinstance(points, PointIndex) and not bool(torch.isfinite(points).all()):
        raise ValueError("points contain NaN/inf; drop invalid depth pixels before calling")


def gsr_counts_torch(
    points: torch.Tensor | PointIndex,
    grasps_array: torch.Tensor,
    spec: GripperSpec = ROBOTIQ_2F85,
    *,
    method: Method = "auto",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Torch twin of :func:`gsr_counts`: ``(collisions, closing)`` int64 tensors ``(M,)``.

    The counting arithmetic runs in float64 on the device of ``points`` (of ``grasps_array``
    when ``points`` is a :class:`PointIndex`, whose per-cloud culling work is then reused);
    only the culling plan (conservative patch tests and index bookkeeping) is built with NumPy
    on the CPU.

    Raises:
        ValueError: on bad shapes or non-finite values.
    """
    import torch

    _check_method(method)
    _check_tensors(points, grasps_array)
    # Validation and the plan reuse the NumPy code (same inputs -> same plan); GraspBatch
    # normalizes v exactly like rotations_torch does.
    batch = GraspBatch.from_array(grasps_array.detach().cpu().double().numpy())
    cloud: PointIndex | npt.NDArray[np.float64]
    if isinstance(points, PointIndex):
        device, cloud = grasps_array.device, points
    else:
        device, cloud = points.device, points.detach().cpu().double().numpy()
    m, n = len(batch), len(cloud)
    if m == 0 or n == 0:
        zeros = torch.zeros(m, dtype=torch.int64, device=device)
        return zeros, zeros.clone()
    g = grasps_array.detach().to(device=device, dtype=torch.float64)
    r = rotations_torch(g[:, 3:6], g[:, 6])
    maps, kappa_y, kappa_x = _scaled_frames_torch(r, g[:, 0:3], g[:, 7], g[:, 8], spec)
    maps = torch.cat([maps, maps.new_zeros(1, 3, 4)])
    kappa_y = torch.cat([kappa_y, kappa_y.new_zeros(1)])
    plan, plan_points, _ = _make_plan(
        cloud, batch.rotations(), batch, spec, method, _TORCH_BATCH_PAIRS
    )
    points_h = torch.ones(4, n + 1, dtype=torch.float64, device=device)
    # A writable copy: torch.from_numpy warns on the read-only arrays of a PointIndex.
    points_h[:3, :n] = torch.from_numpy(np.array(plan_points.T, order="C")).to(device)
    points_h[:, n] = float("nan")
    outer = torch.zeros(m + 1, dtype=torch.int64, device=device)
    closing = torch.zeros(m + 1, dtype=torch.int64, device=device)
    for b in plan:
        gi = torch.from_numpy(b.grasp_index).to(device)
        pi = torch.from_numpy(b.point_index).to(device)
        nb, gt = gi.shape
        w = maps.index_select(0, gi.reshape(-1)).view(nb, gt, 3, 4).transpose(1, 2)
        p = points_h.index_select(1, pi.reshape(-1)).view(4, nb, -1).transpose(0, 1)
        # The affine map term by term, not torch.bmm: BLAS picks its kernel (FMA or not,
        # summation order) by shape, so a point within round-off of a face could count
        # differently in the culled and the dense plan; elementwise ops round the same always.
        w = w.reshape(nb, 3 * gt, 4)
        q = w[:, :, 0:1] * p[:, 0:1, :]
        q += w[:, :, 1:2] * p[:, 1:2, :]
        q += w[:, :, 2:3] * p[:, 2:3, :]
        q += w[:, :, 3:4]  # the homogeneous 1 (the padding point is NaN through x, y, z)
        q = q.view(nb, 3, gt, -1)
        x = q[:, 0]
        yz = q[:, 1:].abs_()
        y, z = yz[:, 0], yz[:, 1]
        inside = x <= 1.0
        inside &= x >= -1.0
        inside &= y <= 1.0
        inside &= z < 1.0
        between = x > kappa_x
        between &= y < kappa_y.index_select(0, gi.reshape(-1)).view(nb, gt, 1)
        between &= inside
        flat = gi.reshape(-1)
        outer.index_add_(0, flat, inside.sum(-1).reshape(-1))
        closing.index_add_(0, flat, between.sum(-1).reshape(-1))
    return outer[:m] - closing[:m], closing[:m]


def grasp_collisions_torch(
    points: torch.Tensor | PointIndex,
    grasps_array: torch.Tensor,
    spec: GripperSpec = ROBOTIQ_2F85,
) -> torch.Tensor:
    """Torch twin of :func:`grasp_collisions`: ``(M,)`` int64 GSR point counts.

    Args:
        points: ``(N, 3)`` scene points, or a :class:`PointIndex` of them.
        grasps_array: ``(M, 9)`` grasps ``(x, v, phi, w, d)``.
        spec: gripper dimensions.

    Returns:
        ``(M,)`` int64 tensor on the device of ``points`` (of ``grasps_array`` for a
        :class:`PointIndex`), equal to the NumPy counts.
    """
    return gsr_counts_torch(points, grasps_array, spec)[0]


def _scaled_frames_torch(
    rotations: torch.Tensor,
    centers: torch.Tensor,
    widths: torch.Tensor,
    depths: torch.Tensor,
    spec: GripperSpec,
) -> tuple[torch.Tensor, torch.Tensor, float]:
    """Torch twin of :func:`_scaled_frames` (same formulas, same order of operations)."""
    import torch

    span = spec.finger_length + spec.base_depth + spec.approach_distance
    half_x = span / 2
    half_y = widths / 2 + spec.finger_width
    axes = rotations.transpose(1, 2)
    offsets = axes[:, :, 0] * centers[:, None, 0]
    offsets += axes[:, :, 1] * centers[:, None, 1]
    offsets += axes[:, :, 2] * centers[:, None, 2]
    maps = torch.empty(len(widths), 3, 4, dtype=torch.float64, device=rotations.device)
    maps[:, :, :3] = axes
    maps[:, :, 3] = -offsets
    maps[:, 0, 3] -= depths - half_x
    maps[:, 0] /= half_x
    maps[:, 1] /= half_y[:, None]
    maps[:, 2] /= spec.height / 2
    return maps, (widths / 2) / half_y, 1.0 - spec.finger_length / half_x
