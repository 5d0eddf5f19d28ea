"""The ground-truth geometry of a scene (:class:`SceneGeometry`) and its collision points.

The scene (:meth:`ncd_bench.scene.Scene.geometry`) hands the labels its object meshes in the
world frame and the table top; :meth:`SceneGeometry.collision_points` samples them densely
(voxel-thinned area samples of every object, a square grid of the table top around them) into
the complete point set on which the exact C(P, G) of the labels and of the NCD pairs is
evaluated (:mod:`ncd_bench.scene_collision`), never the partial observed cloud.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import trimesh

from ncd_bench.grasp import GraspBatch, as_grasp_batch
from ncd_bench.label_config import LabelConfig
from ncd_bench.scene_collision import CollisionParts, SceneCollider
from ncd_bench.table import TABLE_HALF_EXTENTS, TABLE_TOP_Z

__all__ = ["SceneGeometry", "sample_area"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class SceneGeometry:
    """Ground-truth geometry of a scene: object meshes in the world frame and the table top.

    Attributes:
        meshes: Watertight object meshes, world frame [m].
        object_ids: One id per mesh (the index in ``Scene.objects`` for
            :meth:`~ncd_bench.scene.Scene.geometry`).
        table_z: Height of the table top [m].
        table_half_extents: Half sizes of the table top in x and y, centred at the origin [m].
    """

    meshes: tuple[trimesh.Trimesh, ...]
    object_ids: tuple[int, ...]
    table_z: float = TABLE_TOP_Z
    table_half_extents: tuple[float, float] = TABLE_HALF_EXTENTS

    def __post_init__(self) -> None:
        meshes = tuple(self.meshes)
        ids = tuple(int(i) for i in self.object_ids)
        if len(meshes) != len(ids):
            raise ValueError(f"{len(meshes)} meshes but {len(ids)} object_ids")
        if len(set(ids)) != len(ids):
            raise ValueError(f"object_ids must be unique, got {ids}")
        for i, m in zip(ids, meshes, strict=True):
            if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
                raise ValueError(f"object {i}: need a non-empty trimesh.Trimesh, got {m!r}")
        hx, hy = (float(v) for v in self.table_half_extents)
        if hx <= 0 or hy <= 0:
            raise ValueError(f"table_half_extents must be positive, got {(hx, hy)}")
        object.__setattr__(self, "meshes", meshes)
        object.__setattr__(self, "object_ids", ids)
        object.__setattr__(self, "table_z", float(self.table_z))
        object.__setattr__(self, "table_half_extents", (hx, hy))

    def collision_points(
        self, spacing: float = 0.003, *, table_margin: float = 0.25, seed: int = 0
    ) -> FloatArray:
        """Dense surface samples of every object plus the table top, for the exact C(P, G).

        Args:
            spacing: Point spacing [m] (object surfaces: voxel-thinned area samples; table: a
                square grid).
            table_margin: The table grid covers the points of the table top within this
                distance (in x-y) of some object's footprint box [m]; a GSR reaches about 0.21 m
                from the object it grasps.
            seed: Seed of the surface sampling (the result is deterministic).

        Returns:
            ``(N, 3)`` float64 world points: object points first, then the table.
        """
        parts = self._collision_parts(spacing, table_margin, seed)
        return np.concatenate([*parts.objects, parts.table])

    def collides(
        self, grasps: GraspBatch | npt.ArrayLike, cfg: LabelConfig | None = None
    ) -> BoolArray:
        """The exact C(P, G) (paper eq. 2) of each grasp on this geometry, as the labels compute
        it: points at ``cfg``'s collision spacing on every object and the table top."""
        cfg = cfg or LabelConfig()
        grasps = as_grasp_batch(grasps)
        parts = self._collision_parts(cfg.collision_spacing, cfg.table_margin, cfg.collision_seed)
        return SceneCollider(parts, self.table_z, cfg.spec)(grasps)

    def _collision_parts(self, spacing: float, table_margin: float, seed: int) -> CollisionParts:
        if spacing <= 0:
            raise ValueError(f"spacing must be > 0, got {spacing}")
        if table_margin < 0:
            raise ValueError(f"table_margin must be >= 0, got {table_margin}")
        objects = []
        for oid, mesh in zip(self.object_ids, self.meshes, strict=True):
            # One stream per object id: an object's cloud does not change when others leave.
            rng = np.random.default_rng([seed, 1, oid & 0xFFFFFFFF])
            objects.append(rng.permutation(_surface_points(mesh, spacing, rng)))
        table = np.random.default_rng([seed, 0]).permutation(
            self._table_grid(spacing, table_margin)
        )
        return CollisionParts(tuple(objects), table)

    def _table_grid(self, spacing: float, margin: float) -> FloatArray:
        """Grid points of the table top within ``margin`` of some object footprint."""
        hx, hy = self.table_half_extents
        if not self.meshes:  # nothing on the table: no grasp can come near it
            return np.zeros((0, 3))
        lo = np.array([m.bounds[0, :2] for m in self.meshes]) - margin
        hi = np.array([m.bounds[1, :2] for m in self.meshes]) + margin
        x0, y0 = np.maximum(lo.min(axis=0), [-hx, -hy])
        x1, y1 = np.minimum(hi.max(axis=0), [hx, hy])
        # Grid lines on multiples of the spacing, so the grid does not depend on the objects.
        xs = spacing * np.arange(math.ceil(x0 / spacing), math.floor(x1 / spacing) + 1)
        ys = spacing * np.arange(math.ceil(y0 / spacing), math.floor(y1 / spacing) + 1)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        xy = np.column_stack([gx.ravel(), gy.ravel()])
        # Keep points whose box distance to some footprint is <= margin (a rounded union).
        keep = np.zeros(len(xy), dtype=bool)
        for a, b in zip(lo + margin, hi - margin, strict=True):
            gap = np.maximum(np.maximum(a - xy, xy - b), 0.0)
            keep |= np.einsum("ij,ij->i", gap, gap) <= margin**2
        xy = xy[keep]
        return np.column_stack([xy, np.full(len(xy), self.table_z)])


def _surface_points(mesh: trimesh.Trimesh, spacing: float, rng: np.random.Generator) -> FloatArray:
    """Near-uniform surface points about ``spacing`` apart: area samples, one per voxel."""
    n = max(64, math.ceil(3.0 * mesh.area / spacing**2))
    points, _ = sample_area(mesh, n, rng)
    keys = np.floor(points / spacing).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


def sample_area(
    mesh: trimesh.Trimesh, n: int, rng: np.random.Generator
) -> tuple[FloatArray, IntArray]:
    """``n`` points uniform by area on the mesh surface and the face each lies on."""
    area = np.asarray(mesh.area_faces, dtype=np.float64)
    faces = rng.choice(len(area), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    tri = np.asarray(mesh.triangles)[faces]
    points = (
        (1 - s)[:, None] * tri[:, 0]
        + (s * (1 - r2))[:, None] * tri[:, 1]
        + (s * r2)[:, None] * tri[:, 2]
    )
    return points, faces.astype(np.int64)
