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

Exactness: both paths evaluate those inequalities in float64 on the grasp-frame coordinates
``R^T (p - x)``, so counts equal a brute-force float64 evaluation except for points within
round-off (~1e-16 m) of a face. Speed comes from culling, not approximation: grasps are sorted
along a Morton curve and cut into tiles of up to 32 nearby grasps, each tile gathers the points
of the voxel-grid columns that meet a ball around all its GSRs, and the (grasp tile x point
tile) pairs are tested in batched matrix products (``_culled_plan``; ``method="dense"`` tests
every pair instead and gives the same counts).
"""

from __future__ import annotations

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
    "DEFAULT_EMPTY_MIN_POINTS",
    "GsrCounts",
    "empty_grasps",
    "grasp_collides",
    "grasp_collisions",
    "grasp_collisions_torch",
    "gsr_counts",
    "gsr_counts_torch",
]

#: Default of :func:`empty_grasps`: fewer points than this between the fingers is "empty".
#: About 2.5 cm^2 of surface at a 5 mm point spacing; scale it with the cloud's density
#: (graspnetAPI's ``ModelFreeCollisionDetector`` uses a volume fraction instead).
DEFAULT_EMPTY_MIN_POINTS = 10

Method = Literal["auto", "culled", "dense"]

# --- tuning knobs of the culled path (performance only; results do not depend on them) -------
# Point grid used to gather candidates: square columns of this size [m] in x-y, each sorted by
# z quantized to _Z_STEP [m], so a ball is one contiguous index range per column it touches.
_VOXEL_SIZE = 0.02
_Z_STEP = 0.001
# Grasps per tile (power of two) and points per tile (multiple of 8, at most 2040 so that the
# byte lanes of the uint64 row count in _row_counts cannot overflow).
_MAX_GRASP_TILE = 32
_POINT_TILES = tuple(range(64, 1025, 64))
_POINT_TILE_SIZES = np.array(_POINT_TILES)
# Pairs (grasps x points) per batched kernel call: big enough to amortize Python overhead,
# small enough that the batch stays in cache.
_BATCH_PAIRS = 1 << 15
# The torch kernel pays more per call (dispatch, thread pool), so it takes bigger batches.
_TORCH_BATCH_PAIRS = 1 << 17
# Cost of one candidate point relative to one grasp-point test (gathering it, finding it, per-
# point kernel overhead): the tile-splitting model in _culled_plan. Measured on a 2-core Xeon.
_SPLIT_POINT_COST = 3.0
# Candidates in a ball grow about as radius^2.5 around grasps in clutter (between a surface's
# r^2 and a volume's r^3: a bigger ball starts to reach the table); measured on the benchmark.
_SPLIT_EXPONENT = 2.5
# Grasp tiles per candidate-gathering group: bounds the memory of the candidate lists.
_TILES_PER_GROUP = 1024
# Added to the GSR bounding-sphere radii [m] so that round-off can never cull a point on a GSR
# corner (the corners lie exactly on the sphere); extra candidates cost time, not exactness.
_RADIUS_SLACK = 1e-6
# Below this many grasp-point pairs the dense path (no culling) is cheaper.
_DENSE_PAIRS = 1 << 18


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
    offsets = np.einsum("mij,mj->mi", axes, centers)  # R^T x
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


# --- work plan: which grasp tile meets which point tile --------------------------------------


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
    gt = min(_MAX_GRASP_TILE, _next_pow2(m))
    nt = _POINT_TILES[-1] if n > _POINT_TILES[-1] else _point_tile(n)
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
    sorted_points: npt.NDArray[np.float64],
    sphere_centers: npt.NDArray[np.float64],
    radii: npt.NDArray[np.float64],
    batch_pairs: int,
) -> Iterator[_Batch]:
    """Tiles of nearby grasps against the points inside each tile's bounding ball.

    Grasps are ordered along a Morton (Z-order) curve of their GSR sphere centres and cut into
    aligned tiles of 32, 16, ..., 1 grasps. Each tile shares one candidate set (the points in a
    ball around all its GSRs), which amortizes the candidate search and the point gathers over
    the tile; a tile is split in two when its halves are so much tighter that the smaller
    candidate sets outweigh the lost amortization (cost model ``radius^e * (A + size)``, see
    _SPLIT_EXPONENT and _SPLIT_POINT_COST). Dense regions thus keep big tiles and isolated
    grasps get their own ball. ``sorted_points`` must be in :func:`_sort_points` order.
    """
    m, n = len(radii), len(sorted_points)
    grid = _VoxelGrid(sorted_points)
    radii = radii + _RADIUS_SLACK
    order = np.argsort(_morton_codes(sphere_centers), kind="stable")
    top = _MAX_GRASP_TILE
    slots = np.full(-(-m // top) * top, m, dtype=np.int64)  # M = padding grasp
    slots[:m] = order
    # Padding slots repeat the last real grasp for the tile balls, so they never enlarge them.
    geo = np.append(order, order[-1])[np.minimum(np.arange(len(slots)), m)]
    c_slot, r_slot = sphere_centers[geo], radii[geo]

    alive = np.ones(len(slots) // top, dtype=bool)  # tiles of the current size still to place
    size = top
    while True:
        tiles = slots.reshape(-1, size)
        c = c_slot.reshape(-1, size, 3)
        centers = (c.min(axis=1) + c.max(axis=1)) / 2
        reach = np.linalg.norm(c - centers[:, None, :], axis=2) + r_slot.reshape(-1, size)
        radius = reach.max(axis=1)
        if size > 1:
            half = size // 2
            c2 = c.reshape(-1, half, 3)
            centers2 = (c2.min(axis=1) + c2.max(axis=1)) / 2
            reach2 = np.linalg.norm(c2 - centers2[:, None, :], axis=2) + r_slot.reshape(-1, half)
            r2 = reach2.max(axis=1).reshape(-1, 2)
            parent_cost = radius**_SPLIT_EXPONENT * (_SPLIT_POINT_COST + size)
            child_cost = (r2**_SPLIT_EXPONENT).sum(axis=1) * (_SPLIT_POINT_COST + half)
            split = alive & (child_cost < parent_cost)
        else:
            split = np.zeros_like(alive)
        use = alive & ~split & (tiles[:, 0] < m)  # all-padding tiles hold no grasp
        yield from _tile_batches(grid, tiles[use], centers[use], radius[use], n, batch_pairs)
        if size == 1:
            return
        alive = np.repeat(split, 2)
        size //= 2


def _tile_batches(
    grid: _VoxelGrid,
    tiles: npt.NDArray[np.int64],
    centers: npt.NDArray[np.float64],
    radii: npt.NDArray[np.float64],
    n: int,
    batch_pairs: int,
) -> Iterator[_Batch]:
    """Batches for equally sized grasp tiles, given each tile's ball."""
    gt = tiles.shape[1]
    for t0 in range(0, len(tiles), _TILES_PER_GROUP):
        t1 = min(t0 + _TILES_PER_GROUP, len(tiles))
        cand, cand_start = grid.ball_candidates(centers[t0:t1], radii[t0:t1])
        cand_slots = np.append(cand, n)  # slot len(cand) = padding point
        # Point tiles: full ones of the largest size, the remainder padded to the next size.
        owner, offset, length = _split(np.diff(cand_start), _POINT_TILES[-1])
        size = _POINT_TILE_SIZES[np.searchsorted(_POINT_TILE_SIZES, length)]
        by_size = np.argsort(size, kind="stable")
        bounds = np.flatnonzero(np.diff(size[by_size])) + 1
        for jobs in np.split(by_size, bounds):
            if len(jobs) == 0:
                continue
            nt = int(size[jobs[0]])
            per_batch = max(1, batch_pairs // (gt * nt))
            for s in range(0, len(jobs), per_batch):
                sel = jobs[s : s + per_batch]
                p_slots = _pad_ranges(
                    cand_start[owner[sel]] + offset[sel], length[sel], nt, len(cand)
                )
                yield _Batch(np.take(tiles, t0 + owner[sel], axis=0), np.take(cand_slots, p_slots))


def _morton_codes(xyz: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
    """63-bit Morton (Z-order) codes of points quantized to 2^21 steps over their bounding box."""
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    scale = ((1 << 21) - 1) / np.maximum(hi - lo, 1e-12)
    q = ((xyz - lo) * scale).astype(np.uint64)
    code = np.zeros(len(xyz), dtype=np.uint64)
    for axis in range(3):
        v = q[:, axis]
        # Spread the 21 bits of v to every third bit (standard "part1by2" bit tricks).
        v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
        v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
        v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
        v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
        v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
        code |= v << np.uint64(axis)
    return code.astype(np.int64)


class _VoxelGrid:
    """Points bucketed in a voxel grid, sorted so each (ix, iy) column is z-ordered and contiguous.

    A ball query then turns into one contiguous index range per voxel column it touches: no
    per-point distance test and no duplicates (every point lies in exactly one column).
    """

    def __init__(self, sorted_points: npt.NDArray[np.float64]) -> None:
        self.keys, self.origin, self.dims, self.steps = _voxel_keys(sorted_points)

    def ball_candidates(
        self, centers: npt.NDArray[np.float64], radii: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """Indices of the points in the grid columns that meet each ball (a superset of the ball).

        Returns:
            ``(cand, start)``: candidates of ball i are ``cand[start[i]:start[i + 1]]``.
        """
        nx, ny, nz = self.dims
        local = (centers - self.origin) / self.steps  # ball centres in bin units
        r = radii / self.steps[0]  # in column units (x and y steps are equal)
        k = int(np.ceil(r.max())) + 1
        offsets = np.arange(-k, k + 1)
        home = np.floor(local[:, :2]).astype(np.int64)
        ix = home[:, 0, None, None] + offsets[None, :, None]  # (C, K, 1)
        iy = home[:, 1, None, None] + offsets[None, None, :]  # (C, 1, K)
        cx, cy = local[:, 0, None, None], local[:, 1, None, None]
        # Distance from the ball centre to each column's square [i, i + 1) x [j, j + 1).
        dx = np.maximum(np.maximum(ix - cx, cx - ix - 1), 0)
        dy = np.maximum(np.maximum(iy - cy, cy - iy - 1), 0)
        dz2 = r[:, None, None] ** 2 - dx**2 - dy**2
        ix, iy = np.broadcast_arrays(ix, iy)
        ok = (dz2 >= 0) & (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        ball = np.nonzero(ok)[0]
        hz = np.sqrt(dz2[ok]) * (self.steps[0] / self.steps[2])  # half chord, in z bins
        z = local[ball, 2]
        iz_lo = np.maximum(np.floor(z - hz).astype(np.int64), 0)
        iz_hi = np.minimum(np.floor(z + hz).astype(np.int64), nz - 1)
        col = (ix[ok] * ny + iy[ok]) * nz
        lo = np.searchsorted(self.keys, col + iz_lo, side="left")
        hi = np.searchsorted(self.keys, col + iz_hi, side="right")
        length = np.maximum(hi - lo, 0)  # iz_lo > iz_hi: the ball misses the grid in z
        # Column over-coverage (up to one column width at the rim) is cheaper to test in the
        # kernel than to filter per point here (measured).
        per_ball = np.bincount(ball, weights=length, minlength=len(centers)).astype(np.int64)
        return _ragged_arange(lo, length), np.concatenate([[0], np.cumsum(per_ball)])


def _voxel_keys(
    points: npt.NDArray[np.float64],
) -> tuple[
    npt.NDArray[np.int64], npt.NDArray[np.float64], tuple[int, int, int], npt.NDArray[np.float64]
]:
    """Column-major keys ``(ix * ny + iy) * nz + iz`` of non-empty ``points``.

    Returns:
        ``(keys, origin, dims, steps)`` with ``steps`` the (x, y, z) bin sizes; they grow for
        huge clouds so that the keys always fit in int64 (2^20 bins per axis at most).
    """
    origin = points.min(axis=0)
    extent = float((points.max(axis=0) - origin).max())
    steps = np.maximum(np.array([_VOXEL_SIZE, _VOXEL_SIZE, _Z_STEP]), extent / (1 << 20))
    idx = np.floor((points - origin) / steps).astype(np.int64)
    nx, ny, nz = (int(d) for d in idx.max(axis=0) + 1)
    keys = (idx[:, 0] * ny + idx[:, 1]) * nz + idx[:, 2]
    return keys, origin, (nx, ny, nz), steps


def _sort_points(points: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Points reordered by voxel key (the order :class:`_VoxelGrid` needs)."""
    keys = _voxel_keys(points)[0]
    return points[np.argsort(keys, kind="stable")]


# --- small index helpers ---------------------------------------------------------------------


def _next_pow2(k: int) -> int:
    return 1 << max(0, int(k) - 1).bit_length()


def _point_tile(k: int) -> int:
    return _POINT_TILES[int(np.searchsorted(np.array(_POINT_TILES), k))]


def _ragged_arange(
    starts: npt.NDArray[np.int64], lengths: npt.NDArray[np.int64]
) -> npt.NDArray[np.int64]:
    """Concatenation of ``arange(s, s + l)`` for each (s, l), vectorized."""
    lengths = np.asarray(lengths, dtype=np.int64)
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    ends = np.cumsum(lengths)
    shift = np.repeat(np.asarray(starts, dtype=np.int64) - (ends - lengths), lengths)
    return np.arange(total, dtype=np.int64) + shift


def _split(
    counts: npt.NDArray[np.int64], tile: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Split each of ``counts`` into tiles of at most ``tile``: (owner, offset, length) per tile."""
    n_tiles = -(-np.asarray(counts, dtype=np.int64) // tile)
    owner = np.repeat(np.arange(len(counts)), n_tiles)
    first = np.cumsum(n_tiles) - n_tiles
    offset = (np.arange(len(owner)) - first[owner]) * tile
    return owner, offset, np.minimum(tile, counts[owner] - offset)


def _pad_ranges(
    starts: npt.NDArray[np.int64], lengths: npt.NDArray[np.int64], size: int, pad: int
) -> npt.NDArray[np.int64]:
    """``(len(starts), size)`` rows ``start + arange(size)``, entries past ``length`` = ``pad``."""
    ar = np.arange(size)
    rows = np.asarray(starts)[:, None] + ar
    return np.where(ar < np.asarray(lengths)[:, None], rows, pad)


# --- kernels ---------------------------------------------------------------------------------


def _row_counts(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.int64]:
    """Count True along the last axis (length a multiple of 8, at most 2040) fast.

    Summing the bool bytes as uint64 words adds 8 byte lanes at once; with at most 255 words
    per row no lane overflows, and the lanes are summed at the end.
    """
    words = mask.view(np.uint64).sum(axis=-1, dtype=np.uint64)
    return words.view(np.uint8).reshape(*mask.shape[:-1], 8).sum(axis=-1, dtype=np.int64)


def _kernel_numpy(
    maps: npt.NDArray[np.float64],
    kappa_y: npt.NDArray[np.float64],
    kappa_x: float,
    points_h: npt.NDArray[np.float64],
    batch: _Batch,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Counts ``(outer box, closing region)`` per (job, grasp slot) of one batch.

    ``maps`` / ``kappa_y`` carry one padding row at index M; ``points_h`` is ``(4, N + 1)``
    homogeneous sorted points whose last column is the NaN padding point.
    """
    gi, pi = batch.grasp_index, batch.point_index
    b, gt = gi.shape
    # np.take is several times faster than fancy indexing for these gathers.
    w = np.take(maps, gi, axis=0).transpose(0, 2, 1, 3).reshape(b, 3 * gt, 4)  # X, Y, Z blocks
    p = np.take(points_h, pi, axis=1).transpose(1, 0, 2)  # (B, 4, Nt)
    q = np.matmul(w, p).reshape(b, 3, gt, -1)
    x = q[:, 0]
    yz = q[:, 1:]
    np.abs(yz, out=yz)
    y, z = yz[:, 0], yz[:, 1]
    outer = np.less_equal(x, 1.0)
    outer &= np.greater_equal(x, -1.0)
    outer &= np.less_equal(y, 1.0)
    outer &= np.less(z, 1.0)
    closing = np.greater(x, kappa_x)
    closing &= np.less(y, np.take(kappa_y, gi)[:, :, None])
    closing &= outer
    return _row_counts(outer), _row_counts(closing)


def _run_numpy(
    points: npt.NDArray[np.float64], grasps: GraspBatch, spec: GripperSpec, method: Method
) -> GsrCounts:
    m, n = len(grasps), len(points)
    if m == 0 or n == 0:
        return GsrCounts(np.zeros(m, np.int64), np.zeros(m, np.int64))
    r = grasps.rotations()
    maps, kappa_y, kappa_x = _scaled_frames(r, grasps.centers, grasps.widths, grasps.depths, spec)
    maps = np.concatenate([maps, np.zeros((1, 3, 4))])
    kappa_y = np.append(kappa_y, 0.0)
    plan, sorted_points = _make_plan(points, r, grasps, spec, method, _BATCH_PAIRS)
    points_h = np.ones((4, n + 1))
    points_h[:3, :n] = sorted_points.T
    points_h[:, n] = np.nan
    outer = np.zeros(m + 1, np.int64)
    closing = np.zeros(m + 1, np.int64)
    for batch in plan:
        o, c = _kernel_numpy(maps, kappa_y, kappa_x, points_h, batch)
        # A grasp appears in one job per point tile of its tile, possibly several in one batch:
        # add.at accumulates repeated indices (plain fancy-index += would drop them).
        np.add.at(outer, batch.grasp_index, o)
        np.add.at(closing, batch.grasp_index, c)
    return GsrCounts(outer[:m] - closing[:m], closing[:m])


def _make_plan(
    points: npt.NDArray[np.float64],
    rotations: npt.NDArray[np.float64],
    grasps: GraspBatch,
    spec: GripperSpec,
    method: Method,
    batch_pairs: int,
) -> tuple[Iterator[_Batch], npt.NDArray[np.float64]]:
    """Pick dense or culled work and return it with the point order it indexes into."""
    m, n = len(grasps), len(points)
    if method == "dense" or (method == "auto" and m * n <= _DENSE_PAIRS):
        return _dense_plan(m, n, batch_pairs), points
    sorted_points = _sort_points(points)
    centers, radii = _bounding_spheres(
        rotations, grasps.centers, grasps.widths, grasps.depths, spec
    )
    return _culled_plan(sorted_points, centers, radii, batch_pairs), sorted_points


# --- public NumPy API ------------------------------------------------------------------------


def gsr_counts(
    points: npt.ArrayLike,
    grasps: GraspBatch | npt.ArrayLike,
    spec: GripperSpec = ROBOTIQ_2F85,
    *,
    method: Method = "auto",
) -> GsrCounts:
    """Points inside each grasp's GSR and inside its closing region, in one pass.

    Args:
        points: ``(N, 3)`` scene points in the world frame (finite).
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
    return _run_numpy(_check_points(points), _as_batch(grasps), spec, method)


def grasp_collisions(
    points: npt.ArrayLike,
    grasps: GraspBatch | npt.ArrayLike,
    spec: GripperSpec = ROBOTIQ_2F85,
) -> npt.NDArray[np.int64]:
    """The exact collision function C(P, G): number of points inside each grasp's GSR.

    Args:
        points: ``(N, 3)`` scene points in the world frame.
        grasps: M grasps, a :class:`GraspBatch` or an ``(M, 9)`` array.
        spec: gripper dimensions.

    Returns:
        ``(M,)`` int64 counts.

    Raises:
        ValueError: on bad shapes or non-finite values.
    """
    return gsr_counts(points, grasps, spec).collisions


def grasp_collides(
    points: npt.ArrayLike,
    grasps: GraspBatch | npt.ArrayLike,
    spec: GripperSpec = ROBOTIQ_2F85,
    threshold: int = 0,
) -> npt.NDArray[np.bool_]:
    """True where more than ``threshold`` points lie in the GSR (the paper uses 0)."""
    return grasp_collisions(points, grasps, spec) > threshold


def empty_grasps(
    points: npt.ArrayLike,
    grasps: GraspBatch | npt.ArrayLike,
    spec: GripperSpec = ROBOTIQ_2F85,
    min_points: int = DEFAULT_EMPTY_MIN_POINTS,
) -> npt.NDArray[np.bool_]:
    """True where fewer than ``min_points`` points lie between the fingers.

    The closing region is ``d - L < x <= d``, ``|y| < w/2``, ``|z| < h/2`` in the grasp frame.
    """
    return gsr_counts(points, grasps, spec).closing < min_points


# --- torch API -------------------------------------------------------------------------------


def _check_tensors(points: torch.Tensor, grasps_array: torch.Tensor) -> None:
    import torch

    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {tuple(points.shape)}")
    if grasps_array.ndim != 2 or grasps_array.shape[1] != GRASP_ARRAY_LEN:
        raise ValueError(
            f"grasps_array must have shape (M, {GRASP_ARRAY_LEN}), got {tuple(grasps_array.shape)}"
        )
    if not bool(torch.isfinite(points).all()):
        raise ValueError("points contain NaN/inf; drop invalid depth pixels before calling")


def gsr_counts_torch(
    points: torch.Tensor,
    grasps_array: torch.Tensor,
    spec: GripperSpec = ROBOTIQ_2F85,
    *,
    method: Method = "auto",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Torch twin of :func:`gsr_counts`: ``(collisions, closing)`` int64 tensors ``(M,)``.

    The arithmetic runs in float64 on the device of ``points``; only the culling plan (index
    bookkeeping) is built with NumPy on the CPU.

    Raises:
        ValueError: on bad shapes or non-finite values.
    """
    import torch

    _check_method(method)
    _check_tensors(points, grasps_array)
    device = points.device
    # Validation and the plan reuse the NumPy code (same inputs -> same plan); GraspBatch
    # normalizes v exactly like rotations_torch does.
    batch = GraspBatch.from_array(grasps_array.detach().cpu().double().numpy())
    pts_np = points.detach().cpu().double().numpy()
    m, n = len(batch), len(pts_np)
    if m == 0 or n == 0:
        zeros = torch.zeros(m, dtype=torch.int64, device=device)
        return zeros, zeros.clone()
    g = grasps_array.detach().to(device=device, dtype=torch.float64)
    r = rotations_torch(g[:, 3:6], g[:, 6])
    maps, kappa_y, kappa_x = _scaled_frames_torch(r, g[:, 0:3], g[:, 7], g[:, 8], spec)
    maps = torch.cat([maps, maps.new_zeros(1, 3, 4)])
    kappa_y = torch.cat([kappa_y, kappa_y.new_zeros(1)])
    plan, sorted_points = _make_plan(
        pts_np, batch.rotations(), batch, spec, method, _TORCH_BATCH_PAIRS
    )
    points_h = torch.ones(4, n + 1, dtype=torch.float64, device=device)
    points_h[:3, :n] = torch.from_numpy(np.ascontiguousarray(sorted_points.T)).to(device)
    points_h[:, n] = float("nan")
    outer = torch.zeros(m + 1, dtype=torch.int64, device=device)
    closing = torch.zeros(m + 1, dtype=torch.int64, device=device)
    for b in plan:
        gi = torch.from_numpy(b.grasp_index).to(device)
        pi = torch.from_numpy(b.point_index).to(device)
        nb, gt = gi.shape
        w = maps.index_select(0, gi.reshape(-1)).view(nb, gt, 3, 4).transpose(1, 2)
        p = points_h.index_select(1, pi.reshape(-1)).view(4, nb, -1).transpose(0, 1)
        q = torch.bmm(w.reshape(nb, 3 * gt, 4), p).view(nb, 3, gt, -1)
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
    points: torch.Tensor,
    grasps_array: torch.Tensor,
    spec: GripperSpec = ROBOTIQ_2F85,
) -> torch.Tensor:
    """Torch twin of :func:`grasp_collisions`: ``(M,)`` int64 GSR point counts.

    Args:
        points: ``(N, 3)`` scene points.
        grasps_array: ``(M, 9)`` grasps ``(x, v, phi, w, d)``.
        spec: gripper dimensions.

    Returns:
        ``(M,)`` int64 tensor on the device of ``points``, equal to the NumPy counts.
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
    offsets = torch.einsum("mij,mj->mi", axes, centers)
    maps = torch.empty(len(widths), 3, 4, dtype=torch.float64, device=rotations.device)
    maps[:, :, :3] = axes
    maps[:, :, 3] = -offsets
    maps[:, 0, 3] -= depths - half_x
    maps[:, 0] /= half_x
    maps[:, 1] /= half_y[:, None]
    maps[:, 2] /= spec.height / 2
    return maps, (widths / 2) / half_y, 1.0 - spec.finger_length / half_x
