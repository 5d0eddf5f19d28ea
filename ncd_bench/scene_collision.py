"""Exact collision and emptiness of many grasps on one scene's fixed points, with early exits.

The analytic labels (:mod:`ncd_bench.labels`) and the NCD pairs (:mod:`ncd_bench.ncd_pairs`) ask
the same question of 10^4 to 10^6 grasps per scene: is ``C(P, G) > 0`` (paper eq. 2, threshold
0; :func:`~ncd_bench.collision.grasp_collides`) on the scene's complete collision points? Nearly
all of those grasps collide, so :class:`SceneCollider` answers it with two shortcuts that change
no result:

* **Nested random subsets**: every point set is randomly permuted, so each prefix is a uniform
  subset. The grasps are tested on the first 1/16 of the points, the undecided ones on 1/4, the
  rest on all (``_SUBSET_FRACTIONS``). A grasp with a subset point in its GSR collides with the
  full set, and the last level is all points, so the result equals ``grasp_collides`` on all
  points exactly.
* **Table points**: the points at or below the table top (the table grid, most of a scene's
  points) are only tested for grasps whose GSR bounding box reaches down to the table top
  (:func:`~ncd_bench.gsr.gsr_lowest_z`), a purely geometric bound, so that is exact too.

Emptiness (:func:`empty_on_objects`: fewer than ``min_points`` points of any single object in
the closing region) uses the same nested subsets of each object's points, on the closing region
only (:func:`object_closing_counts`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from ncd_bench.collision import grasp_collisions, gsr_counts
from ncd_bench.grasp import GraspBatch, as_grasp_batch
from ncd_bench.gripper import ROBOTIQ_2F85, GripperSpec
from ncd_bench.gsr import grown_gsr, gsr_lowest_z

__all__ = ["CollisionParts", "SceneCollider", "empty_on_objects", "object_closing_counts"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

# Nested random subsets of the early-exit tests (fractions of each point set); the last level
# is all points, which makes every result exact.
_SUBSET_FRACTIONS = (1 / 16, 1 / 4, 1.0)
# "At or below the table top" [m], and the slack of the closing regions' ball test: far above
# the ~1e-16 m round-off of the collision kernel, far below any point spacing, so the points
# and objects these tests skip could not have counted.
_TABLE_EPS = 1e-9


class CollisionParts(NamedTuple):
    """A scene's collision points split by source; each array randomly permuted (nested subsets).

    Attributes:
        objects: The points above the table top: one array per object
            (:meth:`~ncd_bench.scene_geometry.SceneGeometry.collision_points`' objects), or one
            array of all of them (:meth:`SceneCollider.from_points`).
        table: The points at (or below) the table top, tested only for grasps reaching down to
            it.
    """

    objects: tuple[FloatArray, ...]
    table: FloatArray


class SceneCollider:
    """``C(P, G) > 0`` on a scene's fixed points, exactly, with the shortcuts of the module docstring.

    Args:
        parts: The points, already permuted (:class:`CollisionParts`).
        table_z: Height of the table top [m].
        spec: Gripper dimensions of the GSR.

    Attributes:
        evaluated: Grasps tested so far (every call adds its batch size).
    """

    def __init__(
        self, parts: CollisionParts, table_z: float, spec: GripperSpec = ROBOTIQ_2F85
    ) -> None:
        self.parts = parts
        self.table_z = float(table_z)
        self.spec = spec
        self.evaluated = 0

    @classmethod
    def from_points(
        cls,
        points: npt.ArrayLike,
        table_z: float,
        rng: np.random.Generator,
        spec: GripperSpec = ROBOTIQ_2F85,
    ) -> SceneCollider:
        """A collider on ``(N, 3)`` points: randomly permuted by ``rng``, then split at the table
        top (whatever object a point belongs to)."""
        # A random order makes every prefix a uniform subset.
        pts = rng.permutation(np.asarray(points, np.float64).reshape(-1, 3))
        low = pts[:, 2] <= table_z + _TABLE_EPS
        parts = CollisionParts((np.ascontiguousarray(pts[~low]),), np.ascontiguousarray(pts[low]))
        return cls(parts, table_z, spec)

    def __call__(self, grasps: GraspBatch | npt.ArrayLike, grow: float = 0.0) -> BoolArray:
        """``C(P, G) > 0`` of the grasps (a batch or an ``(M, 9)`` array), the GSR grown by
        ``grow`` [m] on every face (< 0: shrunk; :func:`~ncd_bench.gsr.grown_gsr`)."""
        batch, spec = grown_gsr(as_grasp_batch(grasps), self.spec, grow)
        hit = np.zeros(len(batch), dtype=bool)
        self.evaluated += len(batch)
        if len(batch) == 0:
            return hit
        reaches_table = gsr_lowest_z(batch, spec) <= self.table_z + _TABLE_EPS
        for frac in _SUBSET_FRACTIONS:
            # Only grasps still undecided *now* are tested: a later test's result assigned to a
            # grasp that an earlier one found colliding would clear its hit.
            todo = np.flatnonzero(~hit)
            if len(todo) == 0:
                break
            # Subsets are taken per array, so every level thins every object uniformly.
            above = _prefixes(self.parts.objects, frac)
            if len(above):
                hit[todo] = grasp_collisions(above, batch[todo], spec) > 0
            todo = np.flatnonzero(~hit & reaches_table)
            table = self.parts.table[: math.ceil(len(self.parts.table) * frac)]
            if len(todo) and len(table):
                hit[todo] = grasp_collisions(table, batch[todo], spec) > 0
        return hit

    def unambiguous(
        self, grasps: GraspBatch | npt.ArrayLike, colliding: bool, margin: float
    ) -> BoolArray:
        """Grasps whose label ``colliding`` also holds ``margin`` inside the GSR's faces.

        A colliding grasp must still collide with the GSR shrunk by ``margin``, a free one stay
        free with it grown by ``margin``: no point lies within ``margin`` of a face, so no
        round-off of any collision kernel (float32 ones included) can flip the label.
        """
        if colliding:
            return self(grasps, -margin)
        return ~self(grasps, margin)


def _prefixes(arrays: Sequence[FloatArray], fraction: float) -> FloatArray:
    """The first ``fraction`` of each array, as one ``(n, 3)`` array."""
    subsets = [p[: math.ceil(len(p) * fraction)] for p in arrays]
    if len(subsets) == 1:
        return subsets[0]  # the same points as concatenated, without the copy
    return np.concatenate([np.zeros((0, 3)), *subsets])


# --- emptiness ---------------------------------------------------------------------------------


def _closing_spec(spec: GripperSpec) -> GripperSpec:
    """A GSR with no palm or approach volume: same closing region, a much smaller ball to cull."""
    return replace(spec, base_depth=0.0, approach_distance=0.0)


def object_closing_counts(
    parts: CollisionParts, grasps: GraspBatch, spec: GripperSpec, fraction: float = 1.0
) -> IntArray:
    """``(M, K)`` points of each object (its first ``fraction``) in each closing region."""
    closing = _closing_spec(spec)
    m = len(grasps)
    out = np.zeros((m, len(parts.objects)), dtype=np.int64)
    if m == 0:
        return out
    # Ball around each closing region; only grasps whose ball meets an object's bounding box
    # can count any of its points, so the others skip that object (exact, just less work).
    center = grasps.centers + grasps.approaches * (grasps.depths - spec.finger_length / 2)[:, None]
    radius = np.sqrt(
        (spec.finger_length / 2) ** 2 + (grasps.widths / 2) ** 2 + (spec.height / 2) ** 2
    )
    for k, all_pts in enumerate(parts.objects):
        pts = all_pts[: math.ceil(len(all_pts) * fraction)]
        if len(pts) == 0:
            continue
        gap = np.maximum(np.maximum(pts.min(axis=0) - center, center - pts.max(axis=0)), 0.0)
        near = np.flatnonzero(np.linalg.norm(gap, axis=1) <= radius + _TABLE_EPS)
        if len(near):
            out[near, k] = gsr_counts(pts, grasps[near], closing).closing
    return out


def empty_on_objects(
    parts: CollisionParts,
    grasps: GraspBatch,
    spec: GripperSpec,
    min_points: int,
    hint: IntArray | None = None,
) -> BoolArray:
    """Exactly ``object_closing_counts(...).max(axis=1) < min_points``, with early exits.

    A grasp with ``min_points`` points of one object in a subset of that object's points has at
    least as many in the full set, so it is decided non-empty at the first level that shows it.
    ``hint`` (per grasp, an index into ``parts.objects`` or -1) names the object to try first:
    for labels that is the object the contacts lie on, which settles nearly every grasp with one
    object's points instead of all of them.
    """
    m = len(grasps)
    empty = np.ones(m, dtype=bool)
    if hint is not None:
        closing = _closing_spec(spec)
        for k, pts in enumerate(parts.objects):
            own = np.flatnonzero(hint == k)
            for frac in _SUBSET_FRACTIONS:
                own = own[empty[own]]
                sub = pts[: math.ceil(len(pts) * frac)]
                if len(own) == 0 or len(sub) == 0:
                    break
                empty[own] = gsr_counts(sub, grasps[own], closing).closing < min_points
    for frac in _SUBSET_FRACTIONS:
        todo = np.flatnonzero(empty)
        if len(todo) == 0:
            break
        counts = object_closing_counts(parts, grasps[todo], spec, frac)
        empty[todo] = counts.max(axis=1, initial=0) < min_points
    return empty
