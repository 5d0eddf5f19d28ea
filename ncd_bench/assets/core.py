"""Value types of the asset pipeline: :class:`DecompositionConfig` and :class:`ObjectAsset`."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import AssetError, ConfigError

__all__ = ["DecompositionConfig", "ObjectAsset", "PIPELINE_VERSION"]

#: Bumped whenever the processing changes what lands in the cache (repair, centring, hull
#: limiting, file format). It is part of every cache key, so old entries are simply not hit.
PIPELINE_VERSION = 1

_PREPROCESS_MODES = ("auto", "on", "off")


@dataclass(frozen=True)
class DecompositionConfig:
    """Parameters of the convex decomposition (CoACD) and of the hull post-processing.

    The defaults trade a little accuracy for speed, because the benchmark decomposes every object
    once per machine and MuJoCo's collision cost grows with the number of hulls:

    * ``threshold=0.08``: CoACD's concavity stop criterion (relative to the bounding-box
      diagonal). The paper's 0.05 gives ~1.5x more pieces for small gains on grasp-sized objects.
    * ``max_convex_hull=12``: merge pieces down to at most 12 hulls (MuJoCo's pairwise collision
      cost is per hull pair, and 12 hulls keep a 20-object scene fast).
    * ``max_hull_vertices=48``: every hull is reduced to at most 48 vertices (farthest-point
      subset, rescaled to the original hull volume); MuJoCo's convex collision cost grows with it.
    * ``preprocess_mode="off"``: our pipeline already makes every mesh watertight, and CoACD's
      manifold pre-processing remeshes at ``preprocess_resolution`` voxels, which thickens thin
      walls (a 5 mm mug wall at 30 voxels). Set ``"auto"`` for meshes you did not repair.
    * ``resolution=1000`` and ``mcts_*`` well below CoACD's defaults (2000 / 20 nodes / 150
      iterations / depth 3): several times faster; on the procedural mug the search with 10 nodes
      x 30 iterations even found a tighter 12-hull cover than 15 x 60 (union 1.26x vs 1.57x the
      mesh volume), so more search is not reliably better here.
    * ``seed=0``: CoACD's random seed, so that the same mesh gives the same hulls.
    * ``skip_if_convex=True``: a mesh whose volume is within ``convex_tolerance`` (2 %) of its
      convex hull's gets that one hull and no CoACD run (boxes, cans, balls: most of a set).
    """

    threshold: float = 0.08
    max_convex_hull: int = 12
    max_hull_vertices: int = 48
    preprocess_mode: str = "off"
    preprocess_resolution: int = 30
    resolution: int = 1000
    mcts_nodes: int = 10
    mcts_iterations: int = 30
    mcts_max_depth: int = 2
    pca: bool = False
    merge: bool = True
    seed: int = 0
    skip_if_convex: bool = True
    convex_tolerance: float = 0.02

    def __post_init__(self) -> None:
        # Validate eagerly: a bad value would otherwise surface as an opaque CoACD crash in a
        # worker process, minutes later.
        if not (0.0 < self.threshold <= 1.0):
            raise ConfigError(
                f"DecompositionConfig.threshold must be in (0, 1], got {self.threshold!r}"
            )
        if self.max_convex_hull == 0 or self.max_convex_hull < -1:
            raise ConfigError(
                "DecompositionConfig.max_convex_hull must be >= 1 or -1 (no limit), "
                f"got {self.max_convex_hull!r}"
            )
        if self.max_hull_vertices < 4:
            raise ConfigError(
                "DecompositionConfig.max_hull_vertices must be >= 4, "
                f"got {self.max_hull_vertices!r}"
            )
        if self.preprocess_mode not in _PREPROCESS_MODES:
            raise ConfigError(
                f"DecompositionConfig.preprocess_mode must be one of {_PREPROCESS_MODES}, "
                f"got {self.preprocess_mode!r}"
            )
        for name in (
            "preprocess_resolution",
            "resolution",
            "mcts_nodes",
            "mcts_iterations",
            "mcts_max_depth",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ConfigError(
                    f"DecompositionConfig.{name} must be a positive integer, got {value!r}"
                )
        if not (0.0 <= self.convex_tolerance < 1.0):
            raise ConfigError(
                "DecompositionConfig.convex_tolerance must be in [0, 1), "
                f"got {self.convex_tolerance!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (also what the cache key hashes)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DecompositionConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(
                f"unknown DecompositionConfig keys {unknown}; valid keys: {sorted(known)}"
            )
        return cls(**data)


@dataclass(frozen=True, eq=False)
class ObjectAsset:
    """A processed object, ready for a MuJoCo scene.

    All geometry is in metres in the *object frame*: the original mesh frame translated so that
    the centre of mass (uniform density) is at the origin; it is not rotated to principal axes,
    so ``inertia`` is a full 3x3 matrix (use MJCF ``fullinertia``).

    ``sha256`` identifies the source mesh content (file bytes, or the generated arrays for the
    procedural set); ``key`` is the cache key, which also covers scale, mass and the decomposition
    config. Equality compares every field (two loads of the same cache entry are equal).
    """

    name: str
    object_set: str
    mass: float  # kg
    inertia: np.ndarray  # (3, 3) kg m^2, about the centre of mass, object frame
    visual_mesh: Path  # watertight .obj
    hulls: tuple[Path, ...]  # convex pieces (.obj), each <= max_hull_vertices vertices
    extents: tuple[float, float, float]  # axis-aligned bounding-box size [m]
    sha256: str
    source: str
    volume: float = 0.0  # m^3, of the visual mesh
    repaired: str | None = None  # what the repair step did, None if the mesh was clean
    key: str = ""
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        inertia = np.asarray(self.inertia, dtype=np.float64)
        if inertia.shape != (3, 3):
            raise AssetError(
                f"{self.object_set}/{self.name}: inertia must be 3x3, got shape {inertia.shape}"
            )
        inertia.setflags(write=False)  # frozen means frozen, including the array
        object.__setattr__(self, "inertia", inertia)
        object.__setattr__(self, "visual_mesh", Path(self.visual_mesh))
        object.__setattr__(self, "hulls", tuple(Path(p) for p in self.hulls))
        object.__setattr__(self, "extents", tuple(float(x) for x in self.extents))
        object.__setattr__(self, "notes", tuple(self.notes))
        if not (math.isfinite(self.mass) and self.mass > 0):
            raise AssetError(
                f"{self.object_set}/{self.name}: mass must be positive, got {self.mass!r}"
            )

    @property
    def com(self) -> np.ndarray:
        """Centre of mass in the object frame: the origin, by construction."""
        return np.zeros(3)

    def to_dict(self, relative_to: Path | None = None) -> dict[str, Any]:
        """JSON-ready dict. Paths are absolute, or relative to ``relative_to`` when given."""

        def path(p: Path) -> str:
            if relative_to is None:
                return str(p)
            return Path(p).relative_to(relative_to).as_posix()

        return {
            "name": self.name,
            "object_set": self.object_set,
            "mass": float(self.mass),
            "inertia": np.asarray(self.inertia).tolist(),
            "visual_mesh": path(self.visual_mesh),
            "hulls": [path(p) for p in self.hulls],
            "extents": list(self.extents),
            "sha256": self.sha256,
            "source": self.source,
            "volume": float(self.volume),
            "repaired": self.repaired,
            "key": self.key,
            "notes": list(self.notes),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], base: Path | None = None) -> ObjectAsset:
        """Inverse of :meth:`to_dict`; relative paths are resolved against ``base``."""

        def path(p: str) -> Path:
            q = Path(p)
            return q if base is None or q.is_absolute() else Path(base) / q

        try:
            return cls(
                name=str(data["name"]),
                object_set=str(data["object_set"]),
                mass=float(data["mass"]),
                inertia=np.asarray(data["inertia"], dtype=np.float64),
                visual_mesh=path(data["visual_mesh"]),
                hulls=tuple(path(p) for p in data["hulls"]),
                extents=tuple(data["extents"]),
                sha256=str(data["sha256"]),
                source=str(data["source"]),
                volume=float(data.get("volume", 0.0)),
                repaired=data.get("repaired"),
                key=str(data.get("key", "")),
                notes=tuple(data.get("notes", ())),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise AssetError(f"malformed asset record ({exc!r}): {data!r}"[:500]) from exc

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ObjectAsset):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash((self.object_set, self.name, self.key))
