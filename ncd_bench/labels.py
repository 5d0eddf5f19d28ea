"""Analytic grasp labels from the true scene geometry, GraspNet-style (training data and AP_mu).

:func:`label_scene` labels every object of a scene (:class:`SceneGeometry`, the true meshes and
the table top) with the parameters of a :class:`LabelConfig`:

1. **Candidates** (:mod:`ncd_bench.label_candidates`): grasp points on each object's surface,
   views, angles and depths, and the contacts where a parallel jaw closing on the widest fitting
   section touches the object (exact line/mesh intersection, :mod:`ncd_bench.mesh_slicing`).
2. **Force closure** (:mod:`ncd_bench.force_closure`, paper eqs. 8-10): the label ``mu`` is the
   smallest of ``mu_levels`` that passes (0 = none does), as in GraspNet.
3. **Collision**: exactly ``grasp_collides(collision_points, grasps)`` (paper eq. 2, threshold 0)
   on :meth:`SceneGeometry.collision_points` (all objects and the table top). **Empty**: fewer
   than ``empty_min_points`` points of any single object in the closing region. Both are exact,
   with early exits (:mod:`ncd_bench.scene_collision`).

The result is a :class:`GraspLabels` (also the on-disk label cache). :func:`evaluate_grasps`
scores arbitrary grasps (a detector's) against the same ground truth, for AP_mu.
:class:`LabelConfig` (:mod:`ncd_bench.label_config`) and :class:`SceneGeometry`
(:mod:`ncd_bench.scene_geometry`) are importable from here too, as part of the labels' API.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import trimesh

from ncd_bench.force_closure import force_closure_mu
from ncd_bench.grasp import GraspBatch, as_grasp_batch
from ncd_bench.label_candidates import scene_candidates
from ncd_bench.label_config import LabelConfig
from ncd_bench.mesh_slicing import LineHits, MeshArrays, slice_line_hits, sorted_hits
from ncd_bench.process_pool import spawn_pool
from ncd_bench.scene_collision import SceneCollider, empty_on_objects, object_closing_counts
from ncd_bench.scene_geometry import SceneGeometry

__all__ = [
    "GraspEvaluation",
    "GraspLabels",
    "LabelConfig",
    "SceneGeometry",
    "evaluate_grasps",
    "label_scene",
    "label_scenes",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

#: Version of the :meth:`GraspLabels.save` file layout.
LABELS_FORMAT_VERSION = 1


@dataclass(frozen=True, eq=False)
class GraspLabels:
    """Labelled grasp candidates of one scene.

    Attributes:
        grasps: The candidates, with ``object_ids`` set and ``scores`` = GraspNet's
            ``1.1 - mu`` for force-closure grasps (0 otherwise).
        mu: ``(M,)`` float32 smallest friction level at which the grasp is force closure
            (0 = at none of the levels).
        collision: ``(M,)`` bool, exact ``C(P, G) > 0`` on the scene's collision points.
        empty: ``(M,)`` bool, too few object points between the fingers.
        mu_levels: The friction levels used.
    """

    grasps: GraspBatch
    mu: npt.NDArray[np.float32]
    collision: BoolArray
    empty: BoolArray
    mu_levels: tuple[float, ...] = LabelConfig.mu_levels

    def __post_init__(self) -> None:
        m = len(self.grasps)
        mu = np.array(self.mu, dtype=np.float32)
        col = np.array(self.collision, dtype=bool)
        emp = np.array(self.empty, dtype=bool)
        for name, a in (("mu", mu), ("collision", col), ("empty", emp)):
            if a.shape != (m,):
                raise ValueError(f"{name} must have shape ({m},), got {a.shape}")
        for a in (mu, col, emp):
            a.setflags(write=False)
        object.__setattr__(self, "mu", mu)
        object.__setattr__(self, "collision", col)
        object.__setattr__(self, "empty", emp)
        object.__setattr__(self, "mu_levels", tuple(float(x) for x in self.mu_levels))

    @property
    def object_ids(self) -> IntArray:
        """``(M,)`` id of the object each grasp was sampled on."""
        return self.grasps.object_ids

    def __len__(self) -> int:
        return len(self.grasps)

    def force_closure(self, mu_max: float) -> BoolArray:
        """Force closure at friction ``mu_max`` (``0 < mu <= mu_max``)."""
        return (self.mu > 0) & (self.mu <= mu_max + 1e-6)

    def good(self, mu_max: float) -> BoolArray:
        """Force closure at ``mu_max`` (or lower), collision-free and not empty."""
        return self.force_closure(mu_max) & ~self.collision & ~self.empty

    def save(self, path: str | Path) -> None:
        """Write one compressed ``.npz`` (the on-disk label cache)."""
        np.savez_compressed(
            Path(path),
            format_version=np.int64(LABELS_FORMAT_VERSION),
            grasps=self.grasps.array,
            scores=self.grasps.scores,
            object_ids=self.grasps.object_ids,
            mu=self.mu,
            collision=self.collision,
            empty=self.empty,
            mu_levels=np.asarray(self.mu_levels),
        )

    @classmethod
    def load(cls, path: str | Path) -> GraspLabels:
        """Read a file written by :meth:`save`.

        Raises:
            ValueError: the file is not a labels file of this format version.
        """
        with np.load(Path(path), allow_pickle=False) as z:
            keys = {"format_version", "grasps", "scores", "object_ids", "mu", "collision", "empty"}
            missing = keys - set(z.files)
            if missing:
                raise ValueError(f"{path}: not a GraspLabels file (missing {sorted(missing)})")
            version = int(z["format_version"])
            if version != LABELS_FORMAT_VERSION:
                raise ValueError(
                    f"{path}: labels format version {version}, expected {LABELS_FORMAT_VERSION}"
                )
            grasps = GraspBatch(z["grasps"], z["scores"], z["object_ids"])
            levels = (
                tuple(z["mu_levels"].tolist()) if "mu_levels" in z.files else LabelConfig.mu_levels
            )
            return cls(grasps, z["mu"], z["collision"], z["empty"], levels)


def label_scene(
    geometry: SceneGeometry,
    cfg: LabelConfig | None = None,
    rng: np.random.Generator | None = None,
) -> GraspLabels:
    """Sample and label grasp candidates on every object of a scene (module docstring).

    Args:
        geometry: The scene's true geometry.
        cfg: Label parameters (default :class:`LabelConfig`).
        rng: Randomness of the point and view sampling (default: seeded with ``cfg.seed``).

    Returns:
        The labels; candidates are ordered by object, then depth, then (grasp point, view),
        then angle.
    """
    cfg = cfg or LabelConfig()
    rng = rng if rng is not None else np.random.default_rng(cfg.seed)
    grasps, mu = scene_candidates(geometry, cfg, rng)
    parts = geometry._collision_parts(cfg.collision_spacing, cfg.table_margin, cfg.collision_seed)
    collision = SceneCollider(parts, geometry.table_z, cfg.spec)(grasps)
    empty = empty_on_objects(
        parts, grasps, cfg.spec, cfg.empty_min_points, _mesh_index(geometry, grasps)
    )
    return GraspLabels(grasps, mu, collision, empty, cfg.mu_levels)


def _mesh_index(geometry: SceneGeometry, grasps: GraspBatch) -> IntArray:
    """Index into ``geometry.meshes`` of each grasp's object id."""
    ids = np.asarray(geometry.object_ids, dtype=np.int64)
    if len(ids) == 0:
        return np.full(len(grasps), -1, dtype=np.int64)
    by_id = np.argsort(ids)
    return by_id[np.searchsorted(ids[by_id], grasps.object_ids)]


def _label_job(args: tuple[SceneGeometry, LabelConfig, np.random.SeedSequence]) -> GraspLabels:
    geometry, cfg, seq = args
    return label_scene(geometry, cfg, np.random.default_rng(seq))


def label_scenes(
    geometries: Sequence[SceneGeometry],
    cfg: LabelConfig | None = None,
    workers: int = 1,
) -> list[GraspLabels]:
    """Label several scenes, in parallel processes when ``workers > 1``.

    Scene i uses its own generator spawned from ``cfg.seed``, so the result does not depend on
    ``workers``.

    Args:
        geometries: The scenes.
        cfg: Label parameters.
        workers: Processes (1 = in this process; capped at the CPU count).

    Returns:
        One :class:`GraspLabels` per scene, in order.
    """
    cfg = cfg or LabelConfig()
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    seqs = np.random.SeedSequence(cfg.seed).spawn(len(geometries))
    jobs = [(g, cfg, s) for g, s in zip(geometries, seqs, strict=True)]
    workers = min(workers, len(jobs), os.cpu_count() or 1)
    if workers <= 1:
        return [_label_job(j) for j in jobs]
    # Spawned, not forked (ncd_bench.process_pool): _label_job and its arguments are pickled.
    with spawn_pool(workers) as pool:
        return list(pool.map(_label_job, jobs))


# --- evaluation of arbitrary grasps ----------------------------------------------------------


@dataclass(frozen=True, eq=False)
class GraspEvaluation:
    """Ground-truth scores of arbitrary grasps (GraspNet-style, for AP_mu).

    Attributes:
        mu: ``(M,)`` float32 smallest passing friction level; 0 when no level passes or the
            fingers find no contacts (collision and emptiness are separate flags).
        collision: ``(M,)`` bool, exact ``C(P, G) > 0`` on the scene's collision points.
        empty: ``(M,)`` bool, no object between the fingers (fewer than ``empty_min_points``
            points of any one object in the closing region).
        object_ids: ``(M,)`` the object between the fingers (most points), -1 when empty.
        contact_width: ``(M,)`` distance between the two contacts [m], 0 without contacts.
    """

    mu: npt.NDArray[np.float32]
    collision: BoolArray
    empty: BoolArray
    object_ids: IntArray
    contact_width: FloatArray

    def __len__(self) -> int:
        return int(self.mu.shape[0])

    def force_closure_at(self, mu: float) -> BoolArray:
        """Force closure at friction ``mu`` (the needed level is at most ``mu``)."""
        return (self.mu > 0) & (self.mu <= mu + 1e-6)

    def success_at(self, mu: float) -> BoolArray:
        """GraspNet's success at friction ``mu``: force closure, no collision, not empty."""
        return self.force_closure_at(mu) & ~self.collision & ~self.empty


def evaluate_grasps(
    grasps: GraspBatch | npt.ArrayLike, geometry: SceneGeometry, cfg: LabelConfig | None = None
) -> GraspEvaluation:
    """Score arbitrary grasps against the true geometry (GraspNet's AP_mu ground truth).

    For each grasp: the object between the fingers is the one with most surface points in the
    closing region (none with ``cfg.empty_min_points`` = empty). The fingers close along the
    grasp's closing axis through its centre from their inner faces at ``-+w/2``: the left contact
    is the first surface of that object the left finger meets moving along ``+y`` (it must
    enter the object there), the right one likewise from ``+w/2`` along ``-y``. Those contacts
    get the min-mu force-closure score of :func:`force_closure_mu`. For the labels of
    :func:`label_scene` this finds the same contacts and scores.

    Args:
        grasps: The grasps to score (e.g. a detector's output), a batch or an ``(M, 9)`` array.
        geometry: The scene's true geometry.
        cfg: Only the collision/empty/friction parameters are used.

    Returns:
        A :class:`GraspEvaluation`.
    """
    cfg = cfg or LabelConfig()
    grasps = as_grasp_batch(grasps)
    m = len(grasps)
    parts = geometry._collision_parts(cfg.collision_spacing, cfg.table_margin, cfg.collision_seed)
    collision = SceneCollider(parts, geometry.table_z, cfg.spec)(grasps)
    counts = object_closing_counts(parts, grasps, cfg.spec)
    best = np.argmax(counts, axis=1) if counts.shape[1] else np.zeros(m, np.int64)
    empty = counts.max(axis=1, initial=0) < cfg.empty_min_points
    ids = np.asarray(geometry.object_ids, dtype=np.int64)
    object_ids = np.where(empty, -1, ids[best] if len(ids) else -1)
    mu = np.zeros(m, dtype=np.float32)
    width = np.zeros(m)
    r = grasps.rotations() if m else np.zeros((0, 3, 3))
    for k, mesh in enumerate(geometry.meshes):
        sel = np.flatnonzero(~empty & (best == k))
        if len(sel) == 0:
            continue
        mu[sel], width[sel] = _closing_contacts(mesh, grasps[sel], r[sel], cfg)
    return GraspEvaluation(mu, collision, empty, object_ids.astype(np.int64), width)


def _closing_contacts(
    mesh: trimesh.Trimesh, grasps: GraspBatch, r: FloatArray, cfg: LabelConfig
) -> tuple[npt.NDArray[np.float32], FloatArray]:
    """Min-mu and contact distance of grasps closing on one mesh (see :func:`evaluate_grasps`)."""
    m = len(grasps)
    x, y, z = r[:, :, 0], r[:, :, 1], r[:, :, 2]
    half = grasps.widths / 2
    arrays = MeshArrays.of(mesh)
    reach = float(half.max()) if m else 0.0
    hits = slice_line_hits(arrays, grasps.centers, x, y, z, np.array([[1.0, 0.0]]), reach)
    inside = np.abs(hits.t) < half[hits.plane]  # between the fingers' inner faces
    hits = LineHits(*(a[inside] for a in hits))
    order, t, starts, ends = sorted_hits(hits, m, hits.plane)
    face = hits.face[order]
    have = ends - starts >= 2
    mu = np.zeros(m, dtype=np.float32)
    width = np.zeros(m)
    g = np.flatnonzero(have)
    first, last = starts[g], ends[g] - 1
    n_left, n_right = arrays.normals[face[first]], arrays.normals[face[last]]
    yy = y[g]
    # Each finger must meet the object from outside: entering along +y (left), -y (right).
    ok = (np.einsum("ij,ij->i", n_left, yy) < 0) & (np.einsum("ij,ij->i", n_right, yy) > 0)
    g, n_left, n_right, yy = g[ok], n_left[ok], n_right[ok], yy[ok]
    mu[g] = force_closure_mu(n_left, n_right, yy, cfg.mu_levels)
    width[g] = t[last[ok]] - t[first[ok]]
    return mu, width
