"""Per-point labels of an observed cloud from the true geometry: objectness, object id, graspness.

What a datagen shard (:mod:`ncd_bench.datagen`, step 3) stores for every observed point, with
``d_k(p)`` the exact distance from point ``p`` to object mesh ``k`` and ``d_T(p) = |p_z -
table_z|`` the distance to the table plane:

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
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from ncd_bench.labels import GraspLabels
from ncd_bench.proximity import distances_within, line_hits
from ncd_bench.scene_geometry import SceneGeometry
from ncd_bench.shards import DatagenConfig

__all__ = ["label_grasp_points", "point_labels"]

FloatArray = npt.NDArray[np.float64]
F32Array = npt.NDArray[np.float32]

# How far along the approach axis the grasp point of a label can lie from its centre [m]: the
# centre is at most finger_length below the surface and half the stroke to the side.
_GRASP_POINT_REACH = 0.1
# Candidates whose approach axis lines agree to this [m and unit-vector components] share one
# line cast (label_grasp_points).
_LINE_KEY_RESOLUTION = 1e-7


def label_grasp_points(geometry: SceneGeometry, labels: GraspLabels) -> FloatArray:
    """Where each candidate's approach axis enters its object (module docstring).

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
    """Objectness, object id and graspness of observed points (module docstring).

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
