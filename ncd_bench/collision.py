"""The exact collision function C(P, G) of the paper (eq. 2): points in the Grasp Safety Region.

For every grasp, :func:`grasp_collisions` counts the scene points that fall inside the grasp's
Grasp Safety Region (GSR, paper Section III-B, Fig. 2; its volumes are defined in
:mod:`ncd_bench.gsr`); a grasp collides when the count exceeds a threshold (0 in the paper).
:func:`empty_grasps` counts the closing region between the fingers instead (same ``|z| < h/2``):
a grasp with too few points there closes on nothing. ``docs/collision.md`` has the figure and
the relation to the paper's ``d_det = h + d``.

This module is the public API (NumPy and torch) and the exact counting kernels. The GSR's
geometry (:func:`~ncd_bench.gsr.grown_gsr`, :func:`~ncd_bench.gsr.housing_region`,
:data:`~ncd_bench.gsr.COLLISION_REGIONS`) is :mod:`ncd_bench.gsr`'s and importable from here
too, as part of the API; which pairs the kernels test is :mod:`ncd_bench.collision_culling`'s.

Exactness: every path evaluates the GSR's inequalities in float64 on the scaled grasp-frame
coordinates of ``R^T (p - x)`` (:func:`~ncd_bench.gsr.scaled_frames`), one 4-term product per
grasp-point pair, so counts equal a brute-force float64 evaluation except for points within
round-off (~1e-16 m) of a face, and the culled and dense paths of each library count exactly the
same (their kernel jobs take the same BLAS route, see ``collision_culling._MIN_JOB_GRASPS``; the
tests check it on points exactly on the faces). Speed comes from culling, not approximation: the
points are cut into patches with bounding boxes, grasps into tiles of nearby grasps, and
conservative float32 tests drop the patches that cannot meet a grasp's GSR
(:mod:`ncd_bench.collision_culling`); only the points of the remaining patches reach the exact
kernels of this module, in jobs of up to 32 grasps against one patch. ``method="dense"`` tests
every pair instead.

The per-cloud part of that work (sorting the points, cutting and bounding the patches) depends
on the points only. :class:`PointIndex` does it once per scene: every function here accepts
one in place of the raw points and returns identical counts, so a scene whose fixed cloud meets
many grasp batches pays for it once.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import numpy.typing as npt

from ncd_bench.collision_culling import (
    BATCH_PAIRS,
    TORCH_BATCH_PAIRS,
    CloudIndex,
    KernelBatch,
    Method,
    build_cloud_index,
    make_plan,
)
from ncd_bench.grasp import GRASP_ARRAY_LEN, GraspBatch, as_grasp_batch, rotations_torch
from ncd_bench.gripper import ROBOTIQ_2F85, GripperSpec
from ncd_bench.gsr import (
    COLLISION_REGIONS,
    CollisionRegion,
    grown_gsr,
    gsr_length,
    housing_region,
    scaled_frames,
    scaled_frames_torch,
)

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
    batch: KernelBatch,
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
    index: CloudIndex | None,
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
    maps, kappa_y, kappa_x = scaled_frames(r, grasps.centers, grasps.widths, grasps.depths, spec)
    plan, plan_points, index = _make_plan(cloud, r, grasps, spec, method, BATCH_PAIRS, maps)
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
) -> tuple[Iterator[KernelBatch], npt.NDArray[np.float64], CloudIndex | None]:
    """:func:`~ncd_bench.collision_culling.make_plan` for a :class:`PointIndex` (its culling
    index reused) or validated ``(N, 3)`` float64 points."""
    if isinstance(cloud, PointIndex):
        return make_plan(
            cloud.points, cloud.culling, rotations, grasps, spec, method, batch_pairs, maps
        )
    return make_plan(cloud, None, rotations, grasps, spec, method, batch_pairs, maps)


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
        self._culling = build_cloud_index(p) if len(p) else None

    @property
    def points(self) -> npt.NDArray[np.float64]:
        """The ``(N, 3)`` float64 points in their original order (read-only)."""
        return self._points

    @property
    def culling(self) -> CloudIndex | None:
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
    return _run_numpy(_as_cloud(points), as_grasp_batch(grasps), spec, method)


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
    cloud, batch = _as_cloud(points), as_grasp_batch(grasps)
    m, n, k = len(batch), len(cloud), len(grows)
    if m == 0 or n == 0:
        return GsrCounts(np.zeros((m, k), np.int64), np.zeros((m, k), np.int64))
    top = max(grows)
    big, big_spec = grown_gsr(batch, spec, top)
    r = big.rotations()
    maps, _, _ = scaled_frames(r, big.centers, big.widths, big.depths, big_spec)
    plan, plan_points, index = _make_plan(cloud, r, big, big_spec, method, BATCH_PAIRS, maps)
    half_x = gsr_length(big_spec) / 2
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
    batch = as_grasp_batch(grasps)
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
    maps, kappa_y, kappa_x = scaled_frames_torch(r, g[:, 0:3], g[:, 7], g[:, 8], spec)
    maps = torch.cat([maps, maps.new_zeros(1, 3, 4)])
    kappa_y = torch.cat([kappa_y, kappa_y.new_zeros(1)])
    plan, plan_points, _ = _make_plan(
        cloud, batch.rotations(), batch, spec, method, TORCH_BATCH_PAIRS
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
