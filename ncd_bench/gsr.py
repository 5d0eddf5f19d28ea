"""The Grasp Safety Region (GSR, paper Section III-B, Fig. 2) as geometry: where a grasp's volumes are.

The GSR is a union of boxes in the grasp frame (x approach, y closing, z normal; see
:mod:`ncd_bench.grasp`), all with ``|z| < h/2``:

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
``|z| < h/2``) is where the object belongs: a grasp with too few points there closes on nothing.
``docs/collision.md`` has the figure and the relation to the paper's ``d_det = h + d``.

This module holds the region itself, no counting: the grown or shrunk GSR (:func:`grown_gsr`),
the palm housing written as a GSR (:func:`housing_region`), the collision regions
(:data:`COLLISION_REGIONS`), the lowest point of a GSR's box (:func:`gsr_lowest_z`), and the
affine maps and bounding spheres through which the exact kernels (:mod:`ncd_bench.collision`) and
the culling (:mod:`ncd_bench.collision_culling`) see it.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Literal

import numpy as np
import numpy.typing as npt

from ncd_bench.grasp import GraspBatch, as_grasp_batch
from ncd_bench.gripper import ROBOTIQ_2F85, GripperSpec

if TYPE_CHECKING:
    import torch

__all__ = [
    "COLLISION_REGIONS",
    "CollisionRegion",
    "bounding_spheres",
    "grown_gsr",
    "gsr_length",
    "gsr_lowest_z",
    "housing_region",
    "scaled_frames",
    "scaled_frames_torch",
]

#: What a collision check tests: the paper's GSR (``"gsr"``), or the GSR and the palm housing
#: (``"body"``, :func:`housing_region`), the whole 2F-85 around the fingers.
CollisionRegion = Literal["gsr", "body"]
COLLISION_REGIONS: tuple[str, ...] = ("gsr", "body")


def gsr_length(spec: GripperSpec) -> float:
    """Length of the GSR along the approach, ``L + b + a`` [m] (fingertips to the sweep's end)."""
    return spec.finger_length + spec.base_depth + spec.approach_distance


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

    a = as_grasp_batch(grasps).to_array()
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


def gsr_lowest_z(grasps: GraspBatch, spec: GripperSpec) -> npt.NDArray[np.float64]:
    """Lowest world z of each grasp's GSR bounding box (grasp-frame axis-aligned)."""
    r = grasps.rotations()
    span = gsr_length(spec)
    lo = np.stack(
        [
            grasps.depths - span,
            -(grasps.widths / 2 + spec.finger_width),
            np.full(len(grasps), -spec.height / 2),
        ],
        axis=1,
    )
    hi = np.stack(
        [
            grasps.depths,
            grasps.widths / 2 + spec.finger_width,
            np.full(len(grasps), spec.height / 2),
        ],
        axis=1,
    )
    rz = r[:, 2, :]  # world z of the grasp axes
    return grasps.centers[:, 2] + np.minimum(rz * lo, rz * hi).sum(axis=1)


# --- the GSR as affine maps and spheres (what the kernels and the culling test) ---------------


def scaled_frames(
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
    half_x = gsr_length(spec) / 2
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


def scaled_frames_torch(
    rotations: torch.Tensor,
    centers: torch.Tensor,
    widths: torch.Tensor,
    depths: torch.Tensor,
    spec: GripperSpec,
) -> tuple[torch.Tensor, torch.Tensor, float]:
    """Torch twin of :func:`scaled_frames` (same formulas, same order of operations)."""
    import torch

    half_x = gsr_length(spec) / 2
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


def bounding_spheres(
    rotations: npt.NDArray[np.float64],
    centers: npt.NDArray[np.float64],
    widths: npt.NDArray[np.float64],
    depths: npt.NDArray[np.float64],
    spec: GripperSpec,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Centre and radius of the smallest sphere around each grasp's GSR bounding box."""
    span = gsr_length(spec)
    sphere_centers = centers + rotations[:, :, 0] * (depths - span / 2)[:, None]
    half_y = widths / 2 + spec.finger_width
    radii = np.sqrt((span / 2) ** 2 + half_y**2 + (spec.height / 2) ** 2)
    return sphere_centers, radii
