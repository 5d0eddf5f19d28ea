"""Exact intersections of in-plane lines with a triangle mesh, by slicing the mesh with planes.

The analytic labels close a parallel jaw on an object along ~10^6 lines per scene
(:mod:`ncd_bench.label_candidates`, :func:`ncd_bench.labels.evaluate_grasps`). trimesh's
``RayMeshIntersector`` (no embree here) manages 4k-30k rays/s on the procedural meshes, far too
slow for that. :func:`line_mesh_hits` instead slices the mesh with each line's plane (the pad
plane) and cuts the section polygon with the in-plane lines, so the ``num_angles`` lines of a
plane share one slice. Both steps use half-open sign tests and compute each edge crossing from
the edge's lower-index vertex, so a line through a mesh vertex or edge is counted exactly once
(the section of a watertight mesh stays closed). The tests compare it with trimesh's ray
casting.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import trimesh

__all__ = ["LineHits", "MeshArrays", "line_mesh_hits", "slice_line_hits", "sorted_hits"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# Plane x face entries per slicing chunk: bounds memory (a few tens of MB) and keeps the
# arrays cache-friendly.
_SLICE_BUDGET = 1 << 20
# Meshes with more faces than this get per-chunk face culling (big scanned meshes).
_CULL_FACES = 2048


class LineHits(NamedTuple):
    """Intersections of in-plane lines with a mesh (see :func:`line_mesh_hits`).

    Attributes:
        plane: ``(H,)`` index of the plane.
        line: ``(H,)`` index of the line direction within the plane.
        t: ``(H,)`` signed distance of the hit from the plane origin along the line [m].
        face: ``(H,)`` index of the face hit.
    """

    plane: IntArray
    line: IntArray
    t: FloatArray
    face: IntArray


@dataclass(frozen=True, eq=False)
class MeshArrays:
    """Plain arrays of a triangle mesh (pickles cheaply, no trimesh caches)."""

    vertices: FloatArray
    faces: IntArray
    normals: FloatArray
    centroids: FloatArray
    radii: FloatArray

    @classmethod
    def of(cls, mesh: trimesh.Trimesh) -> MeshArrays:
        v = np.asarray(mesh.vertices, dtype=np.float64)
        f = np.asarray(mesh.faces, dtype=np.int64)
        centroids = v[f].mean(axis=1)
        radii = np.linalg.norm(v[f] - centroids[:, None], axis=2).max(axis=1)
        return cls(v, f, np.asarray(mesh.face_normals, dtype=np.float64), centroids, radii)


def line_mesh_hits(
    mesh: trimesh.Trimesh,
    origins: npt.ArrayLike,
    plane_normals: npt.ArrayLike,
    axis_u: npt.ArrayLike,
    axis_w: npt.ArrayLike,
    directions: npt.ArrayLike,
    reach: float,
) -> LineHits:
    """All intersections of lines ``o + t (c u + s w)`` with a mesh, for ``|t| <= reach``.

    Plane k has origin ``origins[k]``, unit normal ``plane_normals[k]`` and orthonormal in-plane
    axes ``axis_u[k]``, ``axis_w[k]``; every plane carries the same in-plane directions
    ``directions[a] = (c, s)``. Lines are infinite in both directions (``t`` is signed).

    Args:
        mesh: The mesh (watertight for meaningful inside/outside reasoning).
        origins: ``(P, 3)`` plane origins.
        plane_normals: ``(P, 3)`` unit plane normals.
        axis_u: ``(P, 3)`` first in-plane axes.
        axis_w: ``(P, 3)`` second in-plane axes.
        directions: ``(A, 2)`` unit in-plane directions.
        reach: Hits farther than this from the origin are dropped [m].

    Returns:
        :class:`LineHits`, unordered.
    """
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    shapes = [
        np.asarray(a, dtype=np.float64).reshape(-1, 3) for a in (plane_normals, axis_u, axis_w)
    ]
    if any(len(a) != len(o) for a in shapes):
        raise ValueError("origins, plane_normals, axis_u and axis_w must all be (P, 3)")
    dirs = np.asarray(directions, dtype=np.float64).reshape(-1, 2)
    return slice_line_hits(MeshArrays.of(mesh), o, *shapes, dirs, float(reach))


def slice_line_hits(
    mesh: MeshArrays,
    origins: FloatArray,
    normals: FloatArray,
    axis_u: FloatArray,
    axis_w: FloatArray,
    dirs: FloatArray,
    reach: float,
) -> LineHits:
    """:func:`line_mesh_hits` on a mesh's plain arrays (the module docstring says how)."""
    n_planes, nf = len(origins), len(mesh.faces)
    empty = LineHits(*(np.zeros(0, dtype=t) for t in (np.int64, np.int64, np.float64, np.int64)))
    if n_planes == 0 or len(dirs) == 0:
        return empty
    cull = nf > _CULL_FACES
    # Neighbouring planes share culled faces: process them in a coarse spatial order.
    order = _spatial_order(origins, reach) if cull else np.arange(n_planes)
    chunk = max(1, _SLICE_BUDGET // min(nf, _CULL_FACES if cull else nf))
    out: list[LineHits] = []
    for c0 in range(0, n_planes, chunk):
        planes = order[c0 : c0 + chunk]
        o = origins[planes]
        if cull:
            center = (o.min(axis=0) + o.max(axis=0)) / 2
            spread = np.linalg.norm(o - center, axis=1).max()
            near = np.linalg.norm(mesh.centroids - center, axis=1) <= spread + reach + mesh.radii
            face_ids = np.flatnonzero(near)
        else:
            face_ids = np.arange(nf)
        if len(face_ids) == 0:
            continue
        vert_ids, local_faces = np.unique(mesh.faces[face_ids], return_inverse=True)
        local_faces = local_faces.reshape(-1, 3)
        verts = mesh.vertices[vert_ids]
        # Culling may keep many faces for a spread-out chunk: bound planes x faces again.
        sub = max(1, _SLICE_BUDGET // len(face_ids))
        for s0 in range(0, len(planes), sub):
            p_ids = planes[s0 : s0 + sub]
            rel = verts[None, :, :] - origins[p_ids][:, None, :]
            h = np.einsum("pvk,pk->pv", rel, normals[p_ids])
            cu = np.einsum("pvk,pk->pv", rel, axis_u[p_ids])
            cw = np.einsum("pvk,pk->pv", rel, axis_w[p_ids])
            hits = _slice_chunk(h, cu, cw, local_faces, vert_ids, dirs, reach)
            if hits is not None:
                pi, ai, t, fi = hits
                out.append(LineHits(p_ids[pi], ai, t, face_ids[fi]))
    if not out:
        return empty
    return LineHits(*(np.concatenate(x) for x in zip(*out, strict=True)))


def _slice_chunk(
    h: FloatArray,
    cu: FloatArray,
    cw: FloatArray,
    faces: IntArray,
    vert_ids: IntArray,
    dirs: FloatArray,
    reach: float,
) -> tuple[IntArray, IntArray, FloatArray, IntArray] | None:
    """Slice faces by their planes (``h = 0``), then cut the sections with the lines.

    ``h``, ``cu``, ``cw``: ``(P, V)`` plane coordinates of the chunk's vertices; ``faces`` index
    those vertices; ``vert_ids`` are their global ids (to order edge endpoints canonically).
    """
    above = h >= 0.0  # half-open: a vertex on the plane counts as above, consistently
    count = above[:, faces].sum(axis=2)
    pi, fi = np.nonzero((count == 1) | (count == 2))
    if len(pi) == 0:
        return None
    tri = faces[fi]  # (K, 3) local vertex ids
    lone_is_above = count[pi, fi] == 1
    flags = above[pi[:, None], tri]
    lone = np.where(lone_is_above, np.argmax(flags, axis=1), np.argmin(flags, axis=1))
    k = np.arange(len(pi))
    a = tri[k, lone]
    ends = []
    for step in (1, 2):
        b = tri[k, (lone + step) % 3]
        # Compute each crossing from the edge's lower-id vertex, so the two faces sharing the
        # edge produce bit-identical section vertices (no double-counted or missed hits).
        swap = vert_ids[a] > vert_ids[b]
        lo, hi = np.where(swap, b, a), np.where(swap, a, b)
        h_lo, h_hi = h[pi, lo], h[pi, hi]
        lam = h_lo / (h_lo - h_hi)  # h_lo, h_hi have different signs: no division by zero
        u = cu[pi, lo] + lam * (cu[pi, hi] - cu[pi, lo])
        w = cw[pi, lo] + lam * (cw[pi, hi] - cw[pi, lo])
        ends.append((u, w))
    (ua, wa), (ub, wb) = ends
    dc, ds = dirs[:, 0], dirs[:, 1]
    side_a = dc[None, :] * wa[:, None] - ds[None, :] * ua[:, None]  # cross(dir, A)
    side_b = dc[None, :] * wb[:, None] - ds[None, :] * ub[:, None]
    ki, ai = np.nonzero((side_a >= 0.0) != (side_b >= 0.0))
    if len(ki) == 0:
        return None
    sa, sb = side_a[ki, ai], side_b[ki, ai]
    lam = sa / (sa - sb)
    u = ua[ki] + lam * (ub[ki] - ua[ki])
    w = wa[ki] + lam * (wb[ki] - wa[ki])
    t = dc[ai] * u + ds[ai] * w
    keep = np.abs(t) <= reach
    return pi[ki][keep], ai[keep], t[keep], fi[ki][keep]


def _spatial_order(points: FloatArray, cell: float) -> IntArray:
    """A coarse spatial ordering (lexicographic over cells of size ``cell``)."""
    q = np.floor((points - points.min(axis=0)) / max(cell, 1e-6)).astype(np.int64)
    return np.lexsort((q[:, 2], q[:, 1], q[:, 0]))


def sorted_hits(
    hits: LineHits, n_lines: int, line_of: IntArray
) -> tuple[IntArray, FloatArray, IntArray, IntArray]:
    """Hits sorted by (line, t), and each line's ``[start, end)`` range in that order."""
    order = np.lexsort((hits.t, line_of))
    lines = line_of[order]
    starts = np.searchsorted(lines, np.arange(n_lines), side="left")
    ends = np.searchsorted(lines, np.arange(n_lines), side="right")
    return order, hits.t[order], starts, ends
