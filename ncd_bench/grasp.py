"""6-DoF parallel-jaw grasps: :class:`GraspBatch` and the grasp-frame geometry.

A grasp is the paper's eq. 1, ``G = (x, v, phi, w, d)`` in R^9. A :class:`GraspBatch` wraps M of
them as one ``(M, 9)`` float64 array with this row layout:

=======  =========  ====  ===================================================================
column   property   unit  meaning
=======  =========  ====  ===================================================================
0:3      centers    m     grasp centre x, midway between the finger pads (world frame)
3:6      approaches -     unit approach vector v: the grasp frame's x axis (palm -> object)
6        angles     rad   in-plane rotation phi of the closing axis about v (see below)
7        widths     m     opening w between the finger pads
8        depths     m     depth d: the fingertips are at ``x = +d`` in the grasp frame
=======  =========  ====  ===================================================================

plus per-grasp ``scores`` (M,) float64 (default 0) and ``object_ids`` (M,) int64 (default -1).

Grasp frame (GraspNet convention, see :mod:`ncd_bench.gripper`): ``R = [x | y | z]`` with
x = approach v, y = closing axis (the fingers move along +-y; the *left* finger is on -y),
z = x cross y. ``T_world_grasp = [[R, x], [0, 1]]``.

Rotation convention: graspnetAPI's ``batch_viewpoint_params_to_matrix(v, phi)`` (identical except
that the pole fallback applies within ``POLE_EPS`` of the pole instead of only exactly at it).
The closing axis at ``phi = 0`` is the reference axis ``y0(v)``:

* generic v: ``y0 = normalize(e_z x v) = normalize((-v_y, v_x, 0))``; then
  ``z0 = v x y0 = normalize(e_z - (v . e_z) v)`` is world up projected onto the plane normal to v,
  so at ``phi = 0`` the fingers close horizontally and the gripper's z axis points "up";
* pole, ``sqrt(v_x^2 + v_y^2) <= POLE_EPS`` (v = +-z): ``y0 = e_y`` (GraspNet's fallback). This is
  the limit of the generic rule along the meridian ``v_y = 0, v_x > 0``, so the choice is
  deterministic and continuous from that side (no tangent field on the sphere is continuous
  everywhere, so some discontinuity at the poles is unavoidable).

then ``y = cos(phi) y0 + sin(phi) z0`` and ``z = -sin(phi) y0 + cos(phi) z0``, i.e.
``R = [v | y0 | z0] @ Rot_x(phi)``. The inverse is ``phi = atan2(y . z0, y . y0)``, in (-pi, pi].

==========  ===========  ===========  =============================
v           y0 (phi=0)   z0 (phi=0)   note
==========  ===========  ===========  =============================
+x          +y           +z
-x          -y           +z
+y          -x           +z
-y          +x           +z
+z          +y           -x           pole: fallback y0 = e_y
-z          +y           +x           pole: fallback y0 = e_y
horizontal  e_z x v      +z           fingers close horizontally
==========  ===========  ===========  =============================

Contact points (paper eq. 13, ``p = R (d_det, +-w/2, 0) + x``): the grasp centre here is already
midway between the pads, which span ``x in [d - PAD_LENGTH, d]`` around it, so the physical
contacts are ``R (0, +-w/2, 0) + x`` (``x_offset = 0``, the default of
:meth:`GraspBatch.contact_points`). Using the paper's ``d_det = h + d`` literally would put the
contacts ``h`` beyond the fingertips; pass ``x_offset=grasps.depths + GSR_HEIGHT`` to reproduce
eq. 13 verbatim.

The torch functions (:func:`rotations_torch`, :func:`contact_points_torch`) share this
convention and are differentiable; torch is imported lazily so the NumPy API stays light.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from ncd_bench.gripper import ROBOTIQ_2F85, GripperSpec

if TYPE_CHECKING:
    import torch

__all__ = [
    "GRASPNET_ARRAY_LEN",
    "GRASP_ARRAY_LEN",
    "NPY_ARRAY_LEN",
    "POLE_EPS",
    "GraspBatch",
    "OrientedBoxes",
    "approach_angle_to_rotation",
    "as_grasp_batch",
    "contact_points_torch",
    "reference_axes",
    "rotation_to_approach_angle",
    "rotations_torch",
]

#: Columns of the grasp array, ``(x, v, phi, w, d)``.
GRASP_ARRAY_LEN = 9
#: Columns of :meth:`GraspBatch.save_npy` files: the 9 grasp columns, score, object id.
NPY_ARRAY_LEN = GRASP_ARRAY_LEN + 2
#: Columns of a graspnetAPI ``GraspGroup`` array: score, width, height, depth, rotation (9,
#: row-major), translation (3), object id.
GRASPNET_ARRAY_LEN = 17
#: Below this horizontal norm of the (unit) approach vector, v counts as vertical and the
#: reference closing axis falls back to e_y. Far below any physically meaningful tilt, and far
#: above float64 round-off, so normalizing v never flips the decision in practice.
POLE_EPS = 1e-9

# Column slices of the grasp array.
_CENTER = slice(0, 3)
_APPROACH = slice(3, 6)
_ANGLE = 6
_WIDTH = 7
_DEPTH = 8
# Tolerance for "is a rotation matrix" in from_rotations: loose enough for float32 GraspNet
# files (errors ~1e-7), tight enough to reject reflections and garbage.
_ROTATION_TOL = 1e-3

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


def _readonly(a: np.ndarray) -> np.ndarray:
    """Mark ``a`` read-only so a batch's arrays cannot be changed behind its back."""
    a.setflags(write=False)
    return a


# --- rotation convention (NumPy) -------------------------------------------------------------


def reference_axes(approach: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Reference closing axis ``y0`` and normal ``z0`` at ``phi = 0`` for unit approach vectors.

    Args:
        approach: ``(..., 3)`` unit approach vectors v.

    Returns:
        ``(y0, z0)``, each ``(..., 3)``, with ``[v | y0 | z0]`` a right-handed rotation.
    """
    v = np.asarray(approach, dtype=np.float64)
    horizontal = np.stack([-v[..., 1], v[..., 0], np.zeros_like(v[..., 0])], axis=-1)
    norm = np.linalg.norm(horizontal, axis=-1, keepdims=True)
    pole = norm <= POLE_EPS
    # Dividing by 1 at the pole keeps the division warning-free; np.where then picks e_y there.
    y0 = np.where(pole, np.array([0.0, 1.0, 0.0]), horizontal / np.where(pole, 1.0, norm))
    z0 = np.cross(v, y0)
    return y0, z0


def approach_angle_to_rotation(approach: npt.ArrayLike, angle: npt.ArrayLike) -> FloatArray:
    """Rotation matrices ``R = [v | y | z]`` from approach vectors and in-plane angles.

    Args:
        approach: ``(..., 3)`` approach vectors (normalized here; must be non-zero).
        angle: ``(...)`` in-plane rotations phi [rad].

    Returns:
        ``(..., 3, 3)`` rotations whose columns are approach, closing and normal axes.
    """
    v = np.asarray(approach, dtype=np.float64)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    phi = np.asarray(angle, dtype=np.float64)[..., None]
    y0, z0 = reference_axes(v)
    c, s = np.cos(phi), np.sin(phi)
    y = c * y0 + s * z0
    z = c * z0 - s * y0
    return np.stack([v, y, z], axis=-1)


def rotation_to_approach_angle(rotations: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Inverse of :func:`approach_angle_to_rotation`.

    Args:
        rotations: ``(..., 3, 3)`` rotation matrices (columns approach, closing, normal).

    Returns:
        ``(approach, angle)``: ``(..., 3)`` unit approach vectors and ``(...)`` angles in
        (-pi, pi].
    """
    r = np.asarray(rotations, dtype=np.float64)
    v = r[..., :, 0]
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    y = r[..., :, 1]
    y0, z0 = reference_axes(v)
    angle = np.arctan2(np.sum(y * z0, axis=-1), np.sum(y * y0, axis=-1))
    return v, angle


# --- rotation convention (torch) -------------------------------------------------------------


def _reference_axes_torch(v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Torch twin of :func:`reference_axes` (gradient-safe at the pole)."""
    import torch

    zeros = torch.zeros_like(v[..., 0])
    horizontal = torch.stack([-v[..., 1], v[..., 0], zeros], dim=-1)
    norm_sq = (horizontal * horizontal).sum(dim=-1, keepdim=True)
    pole = norm_sq <= POLE_EPS**2
    # sqrt of a safe value: sqrt'(0) is infinite and would poison gradients through where().
    norm = torch.sqrt(torch.where(pole, torch.ones_like(norm_sq), norm_sq))
    e_y = torch.zeros_like(v)
    e_y[..., 1] = 1.0
    y0 = torch.where(pole, e_y, horizontal / norm)
    z0 = torch.linalg.cross(v, y0, dim=-1)
    return y0, z0


def rotations_torch(approach: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Differentiable twin of :func:`approach_angle_to_rotation`.

    Args:
        approach: ``(..., 3)`` approach vectors (normalized here, so raw network outputs work).
        angle: ``(...)`` in-plane rotations phi [rad].

    Returns:
        ``(..., 3, 3)`` rotations ``[v | y | z]`` in the dtype/device of ``approach``.
    """
    import torch

    v = approach / torch.linalg.vector_norm(approach, dim=-1, keepdim=True)
    y0, z0 = _reference_axes_torch(v)
    phi = angle.to(v.dtype).unsqueeze(-1)
    c, s = torch.cos(phi), torch.sin(phi)
    y = c * y0 + s * z0
    z = c * z0 - s * y0
    return torch.stack([v, y, z], dim=-1)


def contact_points_torch(
    centers: torch.Tensor,
    approach: torch.Tensor,
    angle: torch.Tensor,
    widths: torch.Tensor,
    x_offset: float | torch.Tensor = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Differentiable twin of :meth:`GraspBatch.contact_points`.

    Args:
        centers: ``(..., 3)`` grasp centres.
        approach: ``(..., 3)`` approach vectors.
        angle: ``(...)`` in-plane rotations.
        widths: ``(...)`` grasp widths.
        x_offset: offset of the contacts along the approach axis (scalar or ``(...)``);
            0 = the pad plane through the centre (see the module docstring for eq. 13).

    Returns:
        ``(p_left, p_right)``, each ``(..., 3)``: ``R (x_offset, -+w/2, 0) + x``.
    """
    import torch

    r = rotations_torch(approach, angle)
    offset = torch.as_tensor(x_offset, dtype=r.dtype, device=r.device)
    base = centers.to(r.dtype) + r[..., :, 0] * offset.unsqueeze(-1)
    closing = r[..., :, 1] * (0.5 * widths.to(r.dtype)).unsqueeze(-1)
    return base - closing, base + closing


# --- oriented boxes --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class OrientedBoxes:
    """M oriented boxes: ``T_world_box = [[rotations, centers], [0, 1]]``, half-extents per axis.

    Attributes:
        centers: ``(M, 3)`` box centres in the world frame.
        rotations: ``(M, 3, 3)`` box orientations (columns are the box axes in the world).
        half_extents: ``(M, 3)`` half side lengths along the box axes.
    """

    centers: FloatArray
    rotations: FloatArray
    half_extents: FloatArray

    def __len__(self) -> int:
        return int(self.centers.shape[0])

    def corners(self) -> FloatArray:
        """Return the ``(M, 8, 3)`` box corners in the world frame (x fastest, then y, z)."""
        signs = np.array(
            [[sx, sy, sz] for sz in (-1, 1) for sy in (-1, 1) for sx in (-1, 1)], dtype=float
        )
        local = signs[None] * self.half_extents[:, None, :]
        return self.centers[:, None, :] + np.einsum("mij,mkj->mki", self.rotations, local)

    def contains(self, points: npt.ArrayLike) -> BoolArray:
        """Closed point-in-box test, brute force.

        Args:
            points: ``(N, 3)`` world points.

        Returns:
            ``(M, N)`` bool, True where point n lies inside (or on) box m.
        """
        p = np.asarray(points, dtype=np.float64)
        local = np.einsum("mji,mnj->mni", self.rotations, p[None] - self.centers[:, None, :])
        return np.all(np.abs(local) <= self.half_extents[:, None, :], axis=-1)


# --- the grasp batch -------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, repr=False)
class GraspBatch:
    """M grasps ``(x, v, phi, w, d)`` as one ``(M, 9)`` array (layout in the module docstring).

    Immutable: the arrays are read-only copies and every operation returns a new batch.
    Build one with :meth:`from_array`, :meth:`from_rotations`, :meth:`from_graspnet` or
    :meth:`load_npy`.

    Attributes:
        array: ``(M, 9)`` float64 grasp parameters; approach vectors have unit length.
        scores: ``(M,)`` float64 per-grasp scores (0 when not given).
        object_ids: ``(M,)`` int64 per-grasp object ids (-1 when unknown).
    """

    array: FloatArray
    scores: FloatArray = field(default=None)  # type: ignore[assignment]
    object_ids: IntArray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        a = np.array(self.array, dtype=np.float64)  # always a private copy
        if a.ndim != 2 or a.shape[1] != GRASP_ARRAY_LEN:
            raise ValueError(
                f"grasp array must have shape (M, {GRASP_ARRAY_LEN}) = (x, v, phi, w, d), "
                f"got {a.shape}"
            )
        bad = ~np.isfinite(a).all(axis=1)
        if bad.any():
            raise ValueError(f"grasp array has NaN/inf values in rows {np.flatnonzero(bad)[:10]}")
        norm = np.linalg.norm(a[:, _APPROACH], axis=1)
        if (norm == 0).any():
            raise ValueError(
                f"approach vector v has zero length in rows {np.flatnonzero(norm == 0)[:10]}"
            )
        if (a[:, _WIDTH] < 0).any():
            raise ValueError(
                f"negative grasp width in rows {np.flatnonzero(a[:, _WIDTH] < 0)[:10]}"
            )
        a[:, _APPROACH] /= norm[:, None]
        m = a.shape[0]
        scores = _per_grasp(self.scores, m, np.float64, 0.0, "scores")
        ids = _per_grasp(self.object_ids, m, np.int64, -1, "object_ids")
        object.__setattr__(self, "array", _readonly(a))
        object.__setattr__(self, "scores", _readonly(scores))
        object.__setattr__(self, "object_ids", _readonly(ids))

    # --- construction ---------------------------------------------------------------------

    @classmethod
    def from_array(
        cls,
        a: npt.ArrayLike,
        scores: npt.ArrayLike | None = None,
        object_ids: npt.ArrayLike | None = None,
    ) -> GraspBatch:
        """Build a batch from an ``(M, 9)`` array ``(x, v, phi, w, d)``.

        Args:
            a: ``(M, 9)`` grasp parameters; v need not be unit length (it is normalized).
            scores: optional ``(M,)`` scores.
            object_ids: optional ``(M,)`` integer object ids.

        Returns:
            A new batch holding a copy of the data.

        Raises:
            ValueError: on a wrong shape, NaN/inf, a zero-length v or a negative width.
        """
        return cls(np.asarray(a), scores, object_ids)  # type: ignore[arg-type]

    @classmethod
    def from_rotations(
        cls,
        centers: npt.ArrayLike,
        rotations: npt.ArrayLike,
        widths: npt.ArrayLike,
        depths: npt.ArrayLike,
        scores: npt.ArrayLike | None = None,
        object_ids: npt.ArrayLike | None = None,
    ) -> GraspBatch:
        """Build a batch from grasp poses; the exact inverse of :meth:`rotations`.

        Args:
            centers: ``(M, 3)`` grasp centres.
            rotations: ``(M, 3, 3)`` rotations ``[approach | closing | normal]``.
            widths: ``(M,)`` widths.
            depths: ``(M,)`` depths.
            scores: optional ``(M,)`` scores.
            object_ids: optional ``(M,)`` object ids.

        Returns:
            A new batch whose :meth:`rotations` reproduce ``rotations`` (to round-off).

        Raises:
            ValueError: on wrong shapes, non-finite values or a matrix that is not a rotation.
        """
        r = np.asarray(rotations, dtype=np.float64)
        c = np.asarray(centers, dtype=np.float64)
        if r.ndim != 3 or r.shape[1:] != (3, 3):
            raise ValueError(f"rotations must have shape (M, 3, 3), got {r.shape}")
        m = r.shape[0]
        if c.shape != (m, 3):
            raise ValueError(f"centers must have shape ({m}, 3), got {c.shape}")
        if not np.isfinite(r).all():
            raise ValueError("rotations contain NaN/inf")
        err = np.abs(np.einsum("mki,mkj->mij", r, r) - np.eye(3)).max(axis=(1, 2), initial=0.0)
        bad = (err > _ROTATION_TOL) | (np.linalg.det(r) <= 0) if m else np.zeros(0, bool)
        if bad.any():
            raise ValueError(
                f"rotations in rows {np.flatnonzero(bad)[:10]} are not proper rotation matrices"
            )
        v, angle = rotation_to_approach_angle(r)
        a = np.concatenate(
            [c, v, angle[:, None], _column(widths, m, "widths"), _column(depths, m, "depths")],
            axis=1,
        )
        return cls(a, scores, object_ids)  # type: ignore[arg-type]

    @classmethod
    def concatenate(cls, batches: Sequence[GraspBatch]) -> GraspBatch:
        """Stack batches in order; an empty sequence gives an empty batch."""
        if not batches:
            return cls(np.zeros((0, GRASP_ARRAY_LEN)))
        return cls(
            np.concatenate([b.array for b in batches]),
            np.concatenate([b.scores for b in batches]),
            np.concatenate([b.object_ids for b in batches]),
        )

    def with_scores(self, scores: npt.ArrayLike) -> GraspBatch:
        """Return a copy with new ``(M,)`` scores."""
        return GraspBatch(self.array, np.asarray(scores), self.object_ids)

    # --- columns ---------------------------------------------------------------------------

    @property
    def centers(self) -> FloatArray:
        """``(M, 3)`` grasp centres x (read-only view)."""
        return self.array[:, _CENTER]

    @property
    def approaches(self) -> FloatArray:
        """``(M, 3)`` unit approach vectors v (read-only view)."""
        return self.array[:, _APPROACH]

    @property
    def angles(self) -> FloatArray:
        """``(M,)`` in-plane rotations phi [rad] (read-only view)."""
        return self.array[:, _ANGLE]

    @property
    def widths(self) -> FloatArray:
        """``(M,)`` grasp widths w [m] (read-only view)."""
        return self.array[:, _WIDTH]

    @property
    def depths(self) -> FloatArray:
        """``(M,)`` grasp depths d [m] (read-only view)."""
        return self.array[:, _DEPTH]

    def to_array(self) -> FloatArray:
        """Return a writable ``(M, 9)`` copy of the grasp parameters."""
        return self.array.copy()

    def __len__(self) -> int:
        return int(self.array.shape[0])

    def __getitem__(self, index: int | slice | npt.ArrayLike) -> GraspBatch:
        """Select grasps by int, slice, bool mask or index array; always returns a batch."""
        if isinstance(index, (int, np.integer)):
            index = [int(index)]  # keep the 2-D shape; negative ints and IndexError work as usual
        elif not isinstance(index, slice):
            index = np.asarray(index)
            if index.size == 0 and index.dtype != bool:
                index = index.astype(np.int64)  # [] comes in as float64: an empty selection
            if index.dtype == bool and index.shape != (len(self),):
                raise IndexError(f"bool mask must have shape ({len(self)},), got {index.shape}")
        return GraspBatch(self.array[index], self.scores[index], self.object_ids[index])

    def __repr__(self) -> str:
        return f"GraspBatch(M={len(self)})"

    # --- geometry --------------------------------------------------------------------------

    def rotations(self) -> FloatArray:
        """Return ``(M, 3, 3)`` rotations ``[approach | closing | normal]`` of the grasp frames."""
        return approach_angle_to_rotation(self.approaches, self.angles)

    def tool_poses(self) -> FloatArray:
        """Return ``(M, 4, 4)`` homogeneous poses ``T_world_grasp``."""
        t = np.zeros((len(self), 4, 4))
        t[:, :3, :3] = self.rotations()
        t[:, :3, 3] = self.centers
        t[:, 3, 3] = 1.0
        return t

    def contact_points(
        self, x_offset: float | npt.ArrayLike = 0.0
    ) -> tuple[FloatArray, FloatArray]:
        """Finger contact points ``R (x_offset, -+w/2, 0) + x`` (paper eq. 13).

        Args:
            x_offset: position of the contacts along the approach axis, scalar or ``(M,)``.
                The default 0 is the physical contact on the pad plane through the centre;
                ``depths + GSR_HEIGHT`` reproduces eq. 13's ``d_det`` literally.

        Returns:
            ``(p_left, p_right)``, each ``(M, 3)``; left is the -y finger.
        """
        r = self.rotations()
        off = np.asarray(x_offset, dtype=np.float64)[..., None]
        base = self.centers + r[:, :, 0] * off
        closing = r[:, :, 1] * (0.5 * self.widths[:, None])
        return base - closing, base + closing

    def _boxes(
        self,
        x_range: tuple[FloatArray, FloatArray],
        y_range: tuple[FloatArray, FloatArray],
        half_z: float,
    ) -> OrientedBoxes:
        """Grasp-frame axis-aligned boxes (per-grasp x and y ranges) as world oriented boxes."""
        (x_lo, x_hi), (y_lo, y_hi) = x_range, y_range
        r = self.rotations()
        zeros = np.zeros(len(self))
        local_center = np.stack([(x_lo + x_hi) / 2, (y_lo + y_hi) / 2, zeros], axis=1)
        half = np.stack([(x_hi - x_lo) / 2, (y_hi - y_lo) / 2, zeros + half_z], axis=1)
        centers = self.centers + np.einsum("mij,mj->mi", r, local_center)
        return OrientedBoxes(centers, r, half)

    def finger_boxes(self, spec: GripperSpec = ROBOTIQ_2F85) -> tuple[OrientedBoxes, OrientedBoxes]:
        """GSR finger volumes ``(left, right)`` (see ``docs/collision.md``).

        In the grasp frame: ``x in [d - L, d]``, left ``y in [-(w/2 + w_f), -w/2]``, right
        ``y in [w/2, w/2 + w_f]``, ``|z| <= h/2``.
        """
        x = (self.depths - spec.finger_length, self.depths.copy())
        outer = self.widths / 2 + spec.finger_width
        inner = self.widths / 2
        left = self._boxes(x, (-outer, -inner), spec.height / 2)
        right = self._boxes(x, (inner, outer), spec.height / 2)
        return left, right

    def palm_boxes(self, spec: GripperSpec = ROBOTIQ_2F85) -> OrientedBoxes:
        """GSR palm/base volume: ``x in [d - L - base_depth, d - L]``, ``|y| <= w/2 + w_f``."""
        x_hi = self.depths - spec.finger_length
        outer = self.widths / 2 + spec.finger_width
        return self._boxes((x_hi - spec.base_depth, x_hi), (-outer, outer), spec.height / 2)

    def approach_boxes(self, spec: GripperSpec = ROBOTIQ_2F85) -> OrientedBoxes:
        """GSR approach (sweep) volume, ``approach_distance`` long behind the palm volume."""
        x_hi = self.depths - spec.finger_length - spec.base_depth
        outer = self.widths / 2 + spec.finger_width
        return self._boxes((x_hi - spec.approach_distance, x_hi), (-outer, outer), spec.height / 2)

    def closing_boxes(self, spec: GripperSpec = ROBOTIQ_2F85) -> OrientedBoxes:
        """Closing region between the fingers: ``x in [d - L, d]``, ``|y| <= w/2``."""
        half = self.widths / 2
        x = (self.depths - spec.finger_length, self.depths.copy())
        return self._boxes(x, (-half, half), spec.height / 2)

    # --- ordering and de-duplication -------------------------------------------------------

    def sort_by_score(self, descending: bool = True) -> GraspBatch:
        """Return the grasps sorted by score (stable, so ties keep their order)."""
        keys = -self.scores if descending else self.scores
        return self[np.argsort(keys, kind="stable")]

    def nms_indices(
        self,
        translation_thresh: float = 0.03,
        rotation_thresh_deg: float = 30.0,
        symmetric: bool = True,
    ) -> IntArray:
        """Indices kept by greedy non-maximum suppression, best score first.

        Grasp j is suppressed by a kept, better-scored grasp i when both
        ``|x_i - x_j| < translation_thresh`` and the rotation angle between their frames is
        ``< rotation_thresh_deg``. Widths and depths are ignored, as in graspnetAPI.

        Args:
            translation_thresh: centre distance threshold [m].
            rotation_thresh_deg: rotation distance threshold [deg].
            symmetric: treat a frame rotated by 180 deg about the approach axis as the same
                grasp (the 2F-85 is symmetric: the fingers just swap).

        Returns:
            ``(K,)`` int64 indices into this batch, in descending score order.
        """
        from scipy.spatial import cKDTree

        order = np.argsort(-self.scores, kind="stable")
        m = len(self)
        if m == 0:
            return order.astype(np.int64)
        # Work in score order (rank r is grasp order[r]): a grasp can only be suppressed by a
        # better-ranked one, so each close pair counts from its lower rank only.
        centers = self.centers[order]
        r = self.rotations()[order]
        # Candidate pairs come from a KD-tree on the centres, so the cost is O(M log M + pairs)
        # instead of O(M^2). query_pairs gives i < j and uses <=: the strict test is lazy too.
        pairs = cKDTree(centers).query_pairs(translation_thresh, output_type="ndarray")
        # CSR by the better rank (a stable radix sort where ranks fit 16 bits).
        src = pairs[:, 0].astype(np.int16 if m < 2**15 else np.int64)
        by_src = np.argsort(src, kind="stable")
        dst = pairs[by_src, 1]
        starts = np.searchsorted(src[by_src], np.arange(m + 1)).tolist()
        # The exact tests run lazily, for the neighbours of kept grasps only: most pairs of a
        # detector's clustered candidates join two grasps that are both suppressed.
        suppressed = np.zeros(m, dtype=bool)
        keep = []
        for i in range(m):
            if suppressed[i]:
                continue
            keep.append(i)
            nb = dst[starts[i] : starts[i + 1]]
            nb = nb[~suppressed[nb]]
            nb = nb[np.linalg.norm(centers[nb] - centers[i], axis=1) < translation_thresh]
            if len(nb):
                close = _rotations_close(
                    r[np.full(len(nb), i)], r[nb], rotation_thresh_deg, symmetric
                )
                suppressed[nb[close]] = True
        return order[np.asarray(keep, dtype=np.int64)].astype(np.int64)

    def nms(
        self,
        translation_thresh: float = 0.03,
        rotation_thresh_deg: float = 30.0,
        symmetric: bool = True,
    ) -> GraspBatch:
        """Greedy non-maximum suppression; see :meth:`nms_indices`. Result is best-first."""
        return self[self.nms_indices(translation_thresh, rotation_thresh_deg, symmetric)]

    def near(
        self,
        other: GraspBatch,
        translation_thresh: float = 0.03,
        rotation_thresh_deg: float = 30.0,
        symmetric: bool = True,
    ) -> BoolArray:
        """``(M,)``: which grasps lie within NMS distance of some grasp of ``other`` (centres
        closer than ``translation_thresh`` and frames closer than ``rotation_thresh_deg``, as in
        :meth:`nms_indices`)."""
        from scipy.spatial import cKDTree

        out = np.zeros(len(self), dtype=bool)
        if len(self) == 0 or len(other) == 0:
            return out
        hits = cKDTree(other.centers).query_ball_point(self.centers, translation_thresh)
        i = np.repeat(np.arange(len(self)), [len(h) for h in hits])
        j = np.fromiter((k for h in hits for k in h), dtype=np.int64, count=len(i))
        keep = np.linalg.norm(self.centers[i] - other.centers[j], axis=1) < translation_thresh
        i, j = i[keep], j[keep]
        close = _rotations_close(
            self.rotations()[i], other.rotations()[j], rotation_thresh_deg, symmetric
        )
        out[i[close]] = True
        return out

    # --- I/O -------------------------------------------------------------------------------

    def save_npy(self, path: str | Path) -> None:
        """Save as an ``(M, 11)`` float64 ``.npy``: the 9 grasp columns, score, object id."""
        out = np.concatenate(
            [self.array, self.scores[:, None], self.object_ids[:, None].astype(np.float64)], axis=1
        )
        np.save(Path(path), out, allow_pickle=False)

    @classmethod
    def load_npy(cls, path: str | Path) -> GraspBatch:
        """Load a file written by :meth:`save_npy` (a bare ``(M, 9)`` array also works).

        Raises:
            ValueError: if the array has the wrong shape or values.
        """
        a = np.load(Path(path), allow_pickle=False)
        if a.ndim == 2 and a.shape[1] == NPY_ARRAY_LEN:
            return cls(a[:, :GRASP_ARRAY_LEN], a[:, 9], _as_ids(a[:, 10]))
        if a.ndim == 2 and a.shape[1] == GRASP_ARRAY_LEN:
            return cls(a)
        raise ValueError(
            f"{path}: expected shape (M, {NPY_ARRAY_LEN}) or (M, {GRASP_ARRAY_LEN}), got {a.shape}"
        )

    def to_graspnet(self, spec: GripperSpec = ROBOTIQ_2F85) -> FloatArray:
        """Export as a graspnetAPI ``GraspGroup`` array.

        Returns:
            ``(M, 17)`` float64: score, width, height (= ``spec.height``, the GSR height),
            depth, rotation (9, row-major), translation (3), object id.
        """
        m = len(self)
        out = np.empty((m, GRASPNET_ARRAY_LEN))
        out[:, 0] = self.scores
        out[:, 1] = self.widths
        out[:, 2] = spec.height
        out[:, 3] = self.depths
        out[:, 4:13] = self.rotations().reshape(m, 9)
        out[:, 13:16] = self.centers
        out[:, 16] = self.object_ids
        return out

    @classmethod
    def from_graspnet(cls, arr: npt.ArrayLike) -> GraspBatch:
        """Import a graspnetAPI ``(M, 17)`` array (the height column is ignored).

        Raises:
            ValueError: on a wrong shape, non-finite values or invalid rotations.
        """
        a = np.asarray(arr, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != GRASPNET_ARRAY_LEN:
            raise ValueError(
                f"graspnet array must have shape (M, {GRASPNET_ARRAY_LEN}), got {a.shape}"
            )
        if not np.isfinite(a).all():
            raise ValueError("graspnet array contains NaN/inf")
        return cls.from_rotations(
            a[:, 13:16], a[:, 4:13].reshape(-1, 3, 3), a[:, 1], a[:, 3], a[:, 0], _as_ids(a[:, 16])
        )


def as_grasp_batch(grasps: GraspBatch | npt.ArrayLike) -> GraspBatch:
    """A :class:`GraspBatch` as it is, anything else as an ``(M, 9)`` array validated by
    :meth:`GraspBatch.from_array` (what the functions that take either accept)."""
    return grasps if isinstance(grasps, GraspBatch) else GraspBatch.from_array(grasps)


# --- helpers ---------------------------------------------------------------------------------


def _rotations_close(
    ri: FloatArray, rj: FloatArray, thresh_deg: float, symmetric: bool
) -> BoolArray:
    """Whether paired rotations ``(P, 3, 3)`` differ by less than ``thresh_deg`` (with
    ``symmetric``, a turn of 180 deg about the approach counts as no difference)."""
    dots = np.einsum("pkc,pkc->pc", ri, rj)  # per-axis cosines x.x, y.y, z.z
    trace = dots.sum(axis=1)
    if symmetric:
        trace = np.maximum(trace, dots[:, 0] - dots[:, 1] - dots[:, 2])
    return (trace - 1.0) / 2.0 > np.cos(np.deg2rad(thresh_deg))


def _per_grasp(
    values: npt.ArrayLike | None, m: int, dtype: type, default: float, name: str
) -> np.ndarray:
    """Validate an optional per-grasp column, returning a private copy."""
    if values is None:
        return np.full(m, default, dtype=dtype)
    a = np.asarray(values)
    if a.shape != (m,):
        raise ValueError(f"{name} must have shape ({m},), got {a.shape}")
    if np.issubdtype(dtype, np.integer) and not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"{name} must be integers, got dtype {a.dtype}")
    out = np.array(a, dtype=dtype)
    if np.issubdtype(dtype, np.floating) and not np.isfinite(out).all():
        raise ValueError(f"{name} contain NaN/inf")
    return out


def _column(values: npt.ArrayLike, m: int, name: str) -> FloatArray:
    """An ``(M,)`` input as an ``(M, 1)`` float64 column."""
    a = np.asarray(values, dtype=np.float64)
    if a.shape != (m,):
        raise ValueError(f"{name} must have shape ({m},), got {a.shape}")
    return a[:, None]


def _as_ids(values: FloatArray) -> IntArray:
    """Float-stored object ids (npy/GraspNet files) back to int64."""
    return np.rint(values).astype(np.int64)
