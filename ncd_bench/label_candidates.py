"""The candidates of the analytic labels: grasps sampled on each object's true mesh, with contacts.

:func:`scene_candidates` (per object, vectorized) makes what :func:`ncd_bench.labels.label_scene`
labels:

1. **Grasp points** ``p``: farthest-point samples of the object's surface (spacing
   ``LabelConfig.point_spacing``), each with the outward normal ``n`` of its triangle.
2. **Views**: ``num_views`` view directions ``u`` on a Fibonacci sphere (graspnetAPI's
   ``generate_views``); the approach is ``v = -u``, pointing *into* the object. A point keeps the
   views within ``max_view_angle`` of its normal (``u . n >= cos(max_view_angle)``; approaching
   along or from inside the surface gives no sensible grasp) whose approach does not come from
   below the table (``v_z <= max_approach_z``), and draws ``views_per_point`` of them.
3. **Angles and depths**: ``num_angles`` angles ``phi`` over ``[0, pi)`` (``phi + pi`` only swaps
   the fingers), closing axis ``y = cos(phi) y0(v) + sin(phi) z0(v)``
   (:func:`ncd_bench.grasp.reference_axes`), and every depth ``d`` in ``depths`` (the fingertips
   are ``d`` beyond the contact plane, grasp.py's convention).
4. **Contacts**: the contacts lie on the pad plane ``x = 0`` of the grasp frame (see
   :mod:`ncd_bench.grasp`), a plane normal to ``v`` at some depth ``s`` below the grasp point.
   For each ``s`` on the grid ``inset_range`` / ``inset_step``, the closing line ``q + t y``
   through ``q = p + s v`` is intersected with the object's mesh (exact float64, :mod:`ncd_bench.mesh_slicing`) and
   gives the chord ``[t_a, t_b]`` that contains ``q`` (``t_b`` = first hit at ``t > 0``, an exit
   along ``+y``; ``t_a`` = the hit before, an exit along ``-y``). A line is dropped when ``q`` is
   outside the object, or when more of the object lies within a finger's thickness (plus half the
   margin) beyond a contact: that finger would be embedded in it. Width ``w = t_b - t_a +
   width_margin``; chords with ``w`` outside ``[min_width, max_width]`` do not fit. For each depth
   the contact plane is the **widest fitting section** with ``s + d <= finger_length -
   palm_clearance`` (shallowest among near-ties): a parallel jaw closing on the object touches it
   where it is widest, so the fingers clear the rest of it, and a deeper plane would put the
   palm face below the grasp point. The grasp centre is the chord's midpoint, so both contacts lie
   on the pad plane at ``y = -+(t_b - t_a) / 2``.
5. **Force closure**: the contact normals give each candidate the smallest friction level of
   ``mu_levels`` at which it is force closure (:func:`ncd_bench.force_closure.force_closure_mu`,
   paper eqs. 8-10) and GraspNet's score ``1.1 - mu`` (``GRASPNET_SCORE_OFFSET``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import trimesh

from ncd_bench.force_closure import GRASPNET_SCORE_OFFSET, force_closure_mu
from ncd_bench.grasp import GRASP_ARRAY_LEN, GraspBatch, reference_axes
from ncd_bench.label_config import LabelConfig
from ncd_bench.mesh_slicing import LineHits, MeshArrays, slice_line_hits, sorted_hits
from ncd_bench.scene_geometry import SceneGeometry, sample_area

__all__ = ["fibonacci_views", "scene_candidates"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

# Dense surface samples per final grasp point before farthest-point thinning.
_FPS_OVERSAMPLE = 4
# Sections whose chord is within this of the widest count as equally wide [m].
_WIDEST_TOL = 1e-3


def scene_candidates(
    geometry: SceneGeometry, cfg: LabelConfig, rng: np.random.Generator
) -> tuple[GraspBatch, npt.NDArray[np.float32]]:
    """The force-closure-scored candidates of :func:`~ncd_bench.labels.label_scene`, before the
    collision flags.

    Returns:
        ``(grasps, mu)``: grasps with object ids and GraspNet scores, and their min mu.
    """
    views = fibonacci_views(cfg.num_views)
    arrays, mus, ids = [np.zeros((0, GRASP_ARRAY_LEN))], [np.zeros(0, np.float32)], []
    for oid, mesh in zip(geometry.object_ids, geometry.meshes, strict=True):
        cand = _object_candidates(mesh, cfg, views, rng)
        arrays.append(cand.array)
        mus.append(cand.mu)
        ids.append(np.full(len(cand.mu), oid, dtype=np.int64))
    mu = np.concatenate(mus)
    object_ids = np.concatenate([np.zeros(0, np.int64), *ids])
    scores = np.where(mu > 0, GRASPNET_SCORE_OFFSET - mu.astype(np.float64), 0.0)
    return GraspBatch(np.concatenate(arrays), scores, object_ids), mu


def _grasp_points(
    mesh: trimesh.Trimesh, cfg: LabelConfig, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray]:
    """Farthest-point samples of the surface with their outward (face) normals."""
    cap = cfg.max_points_per_object
    estimate = math.ceil(mesh.area / cfg.point_spacing**2)
    n_dense = max(256, _FPS_OVERSAMPLE * min(estimate, cap or estimate))
    dense, faces = sample_area(mesh, n_dense, rng)
    chosen = [int(rng.integers(n_dense))]
    dist = np.linalg.norm(dense - dense[chosen[0]], axis=1)
    limit = cap if cap is not None else n_dense
    # Greedy farthest-point sampling until every dense sample is within the spacing of a chosen
    # one (a spacing-cover); the loop runs once per chosen point, the work per step is O(dense).
    while len(chosen) < limit:
        i = int(np.argmax(dist))
        if dist[i] < cfg.point_spacing:
            break
        chosen.append(i)
        np.minimum(dist, np.linalg.norm(dense - dense[i], axis=1), out=dist)
    idx = np.asarray(chosen)
    return dense[idx], np.asarray(mesh.face_normals, dtype=np.float64)[faces[idx]]


def fibonacci_views(n: int) -> FloatArray:
    """``n`` unit view directions on a Fibonacci sphere (graspnetAPI's ``generate_views``)."""
    if n < 1:
        raise ValueError(f"need at least one view, got {n}")
    i = np.arange(n)
    golden = (math.sqrt(5) - 1) / 2
    z = (2 * i + 1) / n - 1
    r = np.sqrt(1 - z**2)
    return np.column_stack(
        [r * np.cos(2 * np.pi * i * golden), r * np.sin(2 * np.pi * i * golden), z]
    )


class _Candidates(NamedTuple):
    array: FloatArray  # (M, 9)
    mu: npt.NDArray[np.float32]


def _object_candidates(
    mesh: trimesh.Trimesh, cfg: LabelConfig, views: FloatArray, rng: np.random.Generator
) -> _Candidates:
    """Force-closure-scored candidates on one object (steps 1-5 of the module docstring)."""
    points, normals = _grasp_points(mesh, cfg, rng)
    # Views per point: admissible ones (within the cone around the normal), then a random subset.
    admissible = normals @ views.T >= math.cos(cfg.max_view_angle)
    # Approaches from below the table top (approach z = -view z) always put the palm and the
    # approach volume through the table: not worth labelling.
    admissible &= (-views[:, 2] <= cfg.max_approach_z)[None, :]
    keys = np.where(admissible, rng.random(admissible.shape), np.inf)
    k = admissible.shape[1] if cfg.views_per_point is None else min(cfg.views_per_point, len(views))
    pick = np.argsort(keys, axis=1, kind="stable")[:, :k]
    ok = np.take_along_axis(admissible, pick, axis=1)
    point_idx, slot = np.nonzero(ok)
    approach = -views[pick[point_idx, slot]]
    y0, z0 = reference_axes(approach)
    insets = cfg.insets()
    n_pairs, n_insets, n_angles = len(point_idx), len(insets), cfg.num_angles
    # Planes (pair, inset), pair-major; lines (plane, angle), plane-major.
    origins = points[point_idx][:, None, :] + insets[None, :, None] * approach[:, None, :]
    origins = origins.reshape(-1, 3)
    rep = np.repeat(np.arange(n_pairs), n_insets)
    angles = np.arange(n_angles) * (np.pi / n_angles)
    dirs = np.column_stack([np.cos(angles), np.sin(angles)])
    arrays = MeshArrays.of(mesh)
    clearance = cfg.width_margin / 2 + cfg.spec.finger_width
    reach = cfg.max_width + clearance
    hits = slice_line_hits(arrays, origins, approach[rep], y0[rep], z0[rep], dirs, reach)
    chords = _chords(hits, len(origins), n_angles, arrays, y0[rep], z0[rep], dirs, clearance)
    width = chords.t_b - chords.t_a + cfg.width_margin
    fits = chords.valid & (width >= cfg.min_width) & (width <= cfg.max_width)
    score = np.where(fits, width, -np.inf).reshape(n_pairs, n_insets, n_angles)
    arrays_out, mus = [], []
    for d in cfg.depths:
        # Contacts at the widest fitting section with s + d + palm clearance <= finger length
        # (a deeper contact plane would put the palm face below the grasp point): a parallel
        # jaw closing on the object touches it where it is widest, so the fingers clear the rest.
        allowed = insets + d <= cfg.spec.finger_length - cfg.palm_clearance + 1e-12
        sc = np.where(allowed[None, :, None], score, -np.inf)
        best = sc.max(axis=1, keepdims=True)
        # Near-ties (flat sides): the shallowest section, which keeps the fingertips highest.
        j = np.argmax(sc >= best - _WIDEST_TOL, axis=1)  # (pair, angle)
        pair_i, ang_i = np.nonzero(np.isfinite(best[:, 0, :]))
        j = j[pair_i, ang_i]
        line = (pair_i * n_insets + j) * n_angles + ang_i
        y = dirs[ang_i, 0, None] * y0[pair_i] + dirs[ang_i, 1, None] * z0[pair_i]
        t_a, t_b = chords.t_a[line], chords.t_b[line]
        centers = origins[line // n_angles] + y * ((t_a + t_b) / 2)[:, None]
        mus.append(force_closure_mu(chords.n_a[line], chords.n_b[line], y, cfg.mu_levels))
        arrays_out.append(
            np.column_stack(
                [centers, approach[pair_i], angles[ang_i], width[line], np.full(len(line), d)]
            )
        )
    return _Candidates(np.concatenate(arrays_out), np.concatenate(mus))


class _Chords(NamedTuple):
    """Per line: the chord of the object that contains the line's origin."""

    valid: BoolArray
    t_a: FloatArray
    t_b: FloatArray
    n_a: FloatArray
    n_b: FloatArray


def _chords(
    hits: LineHits,
    n_planes: int,
    n_angles: int,
    mesh: MeshArrays,
    axis_u: FloatArray,
    axis_w: FloatArray,
    dirs: FloatArray,
    clearance: float,
) -> _Chords:
    """Chord ``[t_a, t_b]`` through each line's origin, and the outward normals at its ends.

    Valid when the origin is inside the object (``t_b`` = first hit at ``t > 0`` is an exit along
    ``+y``, ``t_a`` = the hit before it an exit along ``-y``) and no other surface of the object
    lies within ``clearance`` beyond either end (a finger there would be embedded in material).
    """
    n_lines = n_planes * n_angles
    line_of = hits.plane * n_angles + hits.line
    order, t, starts, ends = sorted_hits(hits, n_lines, line_of)
    face = hits.face[order]
    n_pos = np.bincount(line_of[hits.t > 0], minlength=n_lines)
    b = ends - n_pos  # index of the first hit with t > 0
    valid = (n_pos > 0) & (b > starts)
    b = np.where(valid, b, 0)
    a = np.where(valid, b - 1, 0)
    t_a = np.where(valid, t[a] if len(t) else 0.0, 0.0)
    t_b = np.where(valid, t[b] if len(t) else 0.0, 0.0)
    n_a = mesh.normals[face[a]] if len(t) else np.zeros((n_lines, 3))
    n_b = mesh.normals[face[b]] if len(t) else np.zeros((n_lines, 3))
    plane = np.arange(n_lines) // n_angles
    ang = np.arange(n_lines) % n_angles
    y = dirs[ang, 0, None] * axis_u[plane] + dirs[ang, 1, None] * axis_w[plane]
    valid &= (np.einsum("ij,ij->i", n_a, y) < 0) & (np.einsum("ij,ij->i", n_b, y) > 0)
    if len(t):
        after = np.minimum(b + 1, len(t) - 1)
        before = np.maximum(a - 1, 0)
        valid &= (b + 1 >= ends) | (t[after] > t_b + clearance)
        valid &= (a - 1 < starts) | (t[before] < t_a - clearance)
    return _Chords(valid, t_a, t_b, n_a, n_b)
