"""The culling plan of the exact collision check: which grasps meet which points.

:mod:`ncd_bench.collision` counts the points in every grasp's GSR exactly; this module decides
which (grasp, point) pairs its kernels test, so that the counts equal the dense evaluation of
every pair while most pairs are never touched. Every step is conservative (``_culled_plan``):

1. the points are cut into **patches** (runs of at most 16 points in a 2 cm x-y column and a
   2 cm layer) with bounding boxes (:func:`build_cloud_index`, once per cloud; a
   :class:`~ncd_bench.collision.PointIndex` keeps it for a scene);
2. grasps are sorted along a Morton curve and cut into tiles of up to 32, whose balls around
   their GSRs (:func:`~ncd_bench.gsr.bounding_spheres`) select candidate patches;
3. every grasp drops the candidate patches that lie entirely beyond one of its GSR box's face
   pairs (a separating-axis test along the grasp axes, in float32 with margins that bound the
   round-off of both evaluations);
4. the surviving (grasp, patch) pairs are grouped into kernel jobs of up to 32 grasps against
   one patch's points (:class:`KernelBatch`).

``method="dense"`` plans every pair instead (:func:`make_plan`). The knobs below change only
the speed, never a count.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from ncd_bench.grasp import GraspBatch
from ncd_bench.gripper import GripperSpec
from ncd_bench.gsr import bounding_spheres, scaled_frames

__all__ = [
    "BATCH_PAIRS",
    "TORCH_BATCH_PAIRS",
    "CloudIndex",
    "KernelBatch",
    "Method",
    "build_cloud_index",
    "make_plan",
]

#: How the pairs are planned: ``"culled"``, ``"dense"`` (every pair) or ``"auto"`` (dense below
#: a small size). All give the same counts.
Method = Literal["auto", "culled", "dense"]

# --- tuning knobs of the culled path (performance only; results do not depend on them) -------
# Points are sorted into square x-y columns of _VOXEL_SIZE [m], each ordered by z quantized to
# _Z_STEP [m]. A patch is a run of at most _PATCH_POINTS consecutive sorted points in one column
# and one _PATCH_Z [m] layer (so a patch is a contiguous index range with a tight bounding box).
_VOXEL_SIZE = 0.02
_Z_STEP = 0.001
_PATCH_Z = 0.02
# A multiple of 8 (the kernel pads point rows to multiples of 8) and at most 2040 (the kernels'
# row counts, collision._row_counts).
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
BATCH_PAIRS = 1 << 15
# The torch kernel pays more per call (dispatch, thread pool), so it takes bigger batches.
TORCH_BATCH_PAIRS = 1 << 17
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
# the plan and of the kernels (ncd_bench.collision) is below it by construction.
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


# --- work plan: which grasps meet which points ------------------------------------------------


@dataclass(frozen=True)
class KernelBatch:
    """One kernel call: B jobs, each ``Gt`` grasps against ``Nt`` points.

    Attributes:
        grasp_index: ``(B, Gt)`` grasp indices; ``M`` marks padding.
        point_index: ``(B, Nt)`` indices into the sorted points; ``N`` marks padding (a NaN
            point, which fails every comparison and so is never counted).
    """

    grasp_index: npt.NDArray[np.int64]
    point_index: npt.NDArray[np.int64]


def _dense_plan(m: int, n: int, batch_pairs: int) -> Iterator[KernelBatch]:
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
        yield KernelBatch(
            _pad_ranges(g0[g], np.minimum(gt, m - g0[g]), gt, m),
            _pad_ranges(p0[p], np.minimum(nt, n - p0[p]), nt, n),
        )


def _culled_plan(
    cloud: CloudIndex,
    maps: npt.NDArray[np.float64],
    sphere_centers: npt.NDArray[np.float64],
    radii: npt.NDArray[np.float64],
    batch_pairs: int,
) -> Iterator[KernelBatch]:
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


class CloudIndex(NamedTuple):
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


def build_cloud_index(points: npt.NDArray[np.float64]) -> CloudIndex:
    """Sort and patch a validated, non-empty ``(N, 3)`` float64 cloud (what a
    :class:`~ncd_bench.collision.PointIndex` keeps)."""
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
    return CloudIndex(sp, patches, float(np.abs(sp.points_t).max()), box_c32, box_e32, points_h)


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


def _patch_maps(maps: npt.NDArray[np.float64], cloud: CloudIndex, max_abs: float) -> _PatchTest:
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
        per_batch = max(1, BATCH_PAIRS // (gt * pt))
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
) -> Iterator[KernelBatch]:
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
            yield KernelBatch(all_g[s : s + per_batch], all_p[s : s + per_batch])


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


def make_plan(
    points: npt.NDArray[np.float64],
    index: CloudIndex | None,
    rotations: npt.NDArray[np.float64],
    grasps: GraspBatch,
    spec: GripperSpec,
    method: Method,
    batch_pairs: int,
    maps: npt.NDArray[np.float64] | None = None,
) -> tuple[Iterator[KernelBatch], npt.NDArray[np.float64], CloudIndex | None]:
    """Pick dense or culled work for a non-empty cloud.

    ``points`` are validated ``(N, 3)`` float64 points and ``index`` their culling index when
    one was built before (a :class:`~ncd_bench.collision.PointIndex`'s; the points are sorted
    and patched here when the culled path needs it and ``index`` is None); ``maps`` are the
    ``(M, 3, 4)`` :func:`~ncd_bench.gsr.scaled_frames` of the grasps (computed when None).

    Returns:
        ``(plan, points, index)``: the kernel batches, the ``(N, 3)`` points in the order their
        point indices refer to, and the culling index (None on the dense path).
    """
    m, n = len(grasps), len(points)
    if method == "dense" or (method == "auto" and m * n <= _DENSE_PAIRS):
        return _dense_plan(m, n, batch_pairs), points, None
    if maps is None:
        maps = scaled_frames(rotations, grasps.centers, grasps.widths, grasps.depths, spec)[0]
    if index is None:
        index = build_cloud_index(points)
    centers, radii = bounding_spheres(rotations, grasps.centers, grasps.widths, grasps.depths, spec)
    plan = _culled_plan(index, maps, centers, radii, batch_pairs)
    return plan, index.sorted.points, index
