"""The paper's grasp regularizers (Section III-C, eqs. 8-15), differentiable in torch.

Three per-grasp terms and their weighted sum (eq. 15)::

    L_reg = alpha * (L_ffc + L_sym) + beta * L_sa

* :func:`ffc_loss`, eq. 11, frictional force closure: both contact normals must lie inside the
  friction cone around the grasp axis, ``cos(n_i, +-(p1 - p2)) >= c_f = cos(atan(mu))`` (eq. 10).
* :func:`symmetry_loss`, eq. 12: the two contacts are equally far from the object centroid.
* :func:`surface_alignment_loss`, eq. 14: the contacts lie (nearly) on the object surface,
  measured with a signed distance function (SDF, positive outside, negative inside).

Every function returns one value per grasp, shape ``(M,)``; the paper's ``1/N sum`` over grasps is
the caller's ``.mean()``. :func:`regularization` evaluates all of them from a raw ``(M, 9)`` grasp
tensor (the layout of :class:`~ncd_bench.grasp.GraspBatch`) and :func:`regularizer_metrics` reports
them per grasp, as NumPy arrays, for a :class:`~ncd_bench.grasp.GraspBatch`.

Conventions (decisions the paper leaves open; each is documented where it is made):

* **Contacts** ``p_left, p_right`` come from eq. 13 through
  :func:`~ncd_bench.grasp.contact_points_torch`. By default (``cfg.contacts = "pad"``) they are
  ``R (0, -+w/2, 0) + x``: the pad centres, because our grasp centre already sits midway between
  the pads. ``"eq13"`` uses the paper's ``d_det = h + d`` literally, which puts them ``h`` beyond
  the fingertips (see :mod:`ncd_bench.grasp`). ``u1`` is the left (-y) contact, ``u2`` the right.
* **Normals are outward** (the paper's wording, and what :class:`~ncd_bench.fusion.PointCloud`
  stores). With outward normals a squeezing, antipodal contact has ``n(u1)`` pointing *away*
  from ``u2``, i.e. along ``p(u1) - p(u2)``, which is exactly eqs. 8-9 as printed. Inward normals
  (``convention="inward"``) are negated first; sign-ambiguous normals (``"unoriented"``) use
  ``|cos|``.
* **Contact normals of a predicted grasp** are the normals of the nearest surface samples to
  each contact point (:meth:`PointCloudSDF.query`), *detached*: a nearest-neighbour lookup is
  piecewise constant, so its derivative is zero almost everywhere anyway. The FFC gradient
  therefore rotates the grasp axis (v, phi) into the friction cones of the surface it touches;
  moving the contacts onto the surface is left to ``L_sa``.
* **Eq. 14** is ambiguous as printed; see :func:`surface_alignment_loss`. The default
  (``cfg.sa_mode = "band"``) reads its first hinge as a penetration hinge ``ReLU(-SDF - d1)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, NamedTuple, Protocol

import numpy as np
import numpy.typing as npt
import torch
from scipy.spatial import cKDTree

from ncd_bench.grasp import GRASP_ARRAY_LEN, GraspBatch, contact_points_torch
from ncd_bench.gripper import GSR_HEIGHT

if TYPE_CHECKING:
    import trimesh

__all__ = [
    "MeshSDF",
    "NormalConvention",
    "PointCloudSDF",
    "RegularizerConfig",
    "SDFLike",
    "SurfaceAlignmentMode",
    "SurfaceQuery",
    "c_f_from_mu",
    "contact_points",
    "ffc_cosines",
    "ffc_loss",
    "grasp_centroids",
    "regularization",
    "regularizer_metrics",
    "surface_alignment_loss",
    "symmetry_loss",
]

NormalConvention = Literal["outward", "inward", "unoriented"]
SurfaceAlignmentMode = Literal["band", "literal"]
ContactMode = Literal["pad", "eq13"]

# Below this length a vector counts as zero in cosines and norms: the clamp keeps the value and
# the gradient finite (sqrt'(0) is infinite) for degenerate grasps with w = 0 or p = C.
_EPS = 1e-12
# Default budget of one distance block in the nearest-neighbour search (float64 elements):
# 2^22 * 8 B = 32 MiB, small enough for laptops and the CI, big enough to amortize the loop.
_CHUNK_ELEMS = 1 << 22


@dataclass(frozen=True)
class RegularizerConfig:
    """Weights and thresholds of eqs. 10-15; the defaults are the paper's (Section IV-A2).

    Attributes:
        c_f: friction-cone cosine of eq. 11 (the paper's 0.953; see :func:`c_f_from_mu`).
        d1: eq. 14's first threshold [m]; in the default ``"band"`` mode the tolerated
            penetration depth.
        d2: eq. 14's second threshold [m]: the tolerated gap between contact and surface.
        delta1: weight of the first (penetration) hinge of eq. 14.
        delta2: weight of the second (detachment) hinge of eq. 14.
        alpha: weight of ``L_ffc + L_sym`` in eq. 15.
        beta: weight of ``L_sa`` in eq. 15.
        use_ffc: include ``L_ffc`` in ``L_reg``.
        use_sym: include ``L_sym`` in ``L_reg``.
        use_sa: include ``L_sa`` in ``L_reg``.
        sa_mode: reading of eq. 14, ``"band"`` (default) or ``"literal"``; see
            :func:`surface_alignment_loss`.
        normal_convention: orientation of the supplied normals; see :func:`ffc_cosines`.
        contacts: ``"pad"`` (pad centres, default) or ``"eq13"`` (``d_det = h + d``); see
            :func:`contact_points`.
    """

    c_f: float = 0.953
    d1: float = 0.02
    d2: float = 0.01
    delta1: float = 1.0
    delta2: float = 1.0
    alpha: float = 0.1
    beta: float = 0.05
    use_ffc: bool = True
    use_sym: bool = True
    use_sa: bool = True
    sa_mode: SurfaceAlignmentMode = "band"
    normal_convention: NormalConvention = "outward"
    contacts: ContactMode = "pad"

    def __post_init__(self) -> None:
        if not -1.0 <= self.c_f <= 1.0:
            raise ValueError(f"c_f is a cosine and must lie in [-1, 1], got {self.c_f}")
        if self.sa_mode not in ("band", "literal"):
            raise ValueError(f"sa_mode must be 'band' or 'literal', got {self.sa_mode!r}")
        if self.normal_convention not in ("outward", "inward", "unoriented"):
            raise ValueError(f"unknown normal_convention {self.normal_convention!r}")
        if self.contacts not in ("pad", "eq13"):
            raise ValueError(f"contacts must be 'pad' or 'eq13', got {self.contacts!r}")


def c_f_from_mu(mu: float) -> float:
    """Friction-cone cosine of eq. 10, ``c_f = cos(atan(mu))`` (= ``1 / sqrt(1 + mu^2)``).

    Note that the paper's ``c_f = 0.953`` corresponds to ``mu ~ 0.318``, not exactly to the
    ``mu = 0.3`` its Fig. 3 singles out (``c_f_from_mu(0.3) ~ 0.958``).

    Args:
        mu: Coulomb friction coefficient, ``>= 0``.

    Returns:
        The cosine of the friction-cone half angle.
    """
    if mu < 0:
        raise ValueError(f"friction coefficient must be non-negative, got {mu}")
    return math.cos(math.atan(mu))


# --- elementary differentiable pieces --------------------------------------------------------


def _safe_norm(a: torch.Tensor) -> torch.Tensor:
    """Euclidean norm over the last axis whose gradient stays finite at 0."""
    return torch.sqrt(torch.clamp((a * a).sum(dim=-1), min=_EPS * _EPS))


def _cosine(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Cosine similarity over the last axis; 0 (not NaN) when either vector is ~0."""
    return (a * b).sum(dim=-1) / (_safe_norm(a) * _safe_norm(b))


def ffc_cosines(
    p1: torch.Tensor,
    p2: torch.Tensor,
    n1: torch.Tensor,
    n2: torch.Tensor,
    convention: NormalConvention = "outward",
) -> tuple[torch.Tensor, torch.Tensor]:
    """The two cosines of eqs. 8-9: ``cos(n(u1), p(u1) - p(u2))`` and ``cos(n(u2), p(u2) - p(u1))``.

    Sign convention: with *outward* normals (the paper's), a contact pair squeezing an object
    across two parallel faces has ``n(u1)`` pointing away from ``u2``, i.e. along
    ``p(u1) - p(u2)``, so both cosines are +1. Eqs. 8-9 are used as printed for outward normals;
    ``"inward"`` normals are negated first, and ``"unoriented"`` normals (known only up to sign,
    e.g. raw PCA normals) use ``|cos|``, which accepts either orientation of each normal.

    Args:
        p1: ``(..., 3)`` contact points u1 (the left, -y finger).
        p2: ``(..., 3)`` contact points u2 (the right, +y finger).
        n1: ``(..., 3)`` surface normals at u1 (need not be unit length).
        n2: ``(..., 3)`` surface normals at u2.
        convention: orientation of ``n1, n2``.

    Returns:
        ``(cos1, cos2)``, each ``(...)``.
    """
    if convention == "inward":
        n1, n2 = -n1, -n2
    elif convention not in ("outward", "unoriented"):
        raise ValueError(f"unknown normal convention {convention!r}")
    axis = p1 - p2
    cos1 = _cosine(n1, axis)
    cos2 = _cosine(n2, -axis)
    if convention == "unoriented":
        cos1, cos2 = cos1.abs(), cos2.abs()
    return cos1, cos2


def ffc_loss(
    p1: torch.Tensor,
    p2: torch.Tensor,
    n1: torch.Tensor,
    n2: torch.Tensor,
    c_f: float = 0.953,
    convention: NormalConvention = "outward",
) -> torch.Tensor:
    """Frictional force-closure loss, eq. 11, per grasp.

    ``L_ffc = ReLU(c_f - cos(n(u1), p(u1) - p(u2))) + ReLU(c_f - cos(n(u2), p(u2) - p(u1)))``;
    zero exactly when eqs. 8-9 hold (non-strictly). See :func:`ffc_cosines` for the sign
    convention: with outward normals, a box squeezed across parallel faces gives 0.

    Args:
        p1: ``(M, 3)`` contact points u1.
        p2: ``(M, 3)`` contact points u2.
        n1: ``(M, 3)`` normals at u1.
        n2: ``(M, 3)`` normals at u2.
        c_f: friction-cone cosine (eq. 10).
        convention: orientation of the normals.

    Returns:
        ``(M,)`` losses in ``[0, 2 (1 + c_f)]``.
    """
    cos1, cos2 = ffc_cosines(p1, p2, n1, n2, convention)
    return torch.relu(c_f - cos1) + torch.relu(c_f - cos2)


def symmetry_loss(
    p_left: torch.Tensor, p_right: torch.Tensor, centroid: torch.Tensor
) -> torch.Tensor:
    """Symmetry loss, eq. 12, per grasp: ``| ||p_left - C|| - ||p_right - C|| |``.

    Eq. 12 averages this over the N grasps of object k; here it is returned per grasp so that
    grasps of different objects (different ``C``) can share one batch, and the mean over grasps
    is the paper's ``1/N sum``.

    Args:
        p_left: ``(M, 3)`` left contacts (eq. 13).
        p_right: ``(M, 3)`` right contacts.
        centroid: object centroid(s) ``C``, ``(3,)`` or ``(M, 3)``.

    Returns:
        ``(M,)`` losses [m].
    """
    c = centroid.to(p_left.dtype)
    return torch.abs(_safe_norm(p_left - c) - _safe_norm(p_right - c))


def surface_alignment_loss(
    sdf_u1: torch.Tensor,
    sdf_u2: torch.Tensor,
    cfg: RegularizerConfig | None = None,
    mode: SurfaceAlignmentMode | None = None,
) -> torch.Tensor:
    """Surface-alignment loss, eq. 14, per grasp, from the SDF (positive outside) at the contacts.

    Eq. 14 as printed is::

        delta1 (ReLU(d1 - SDF(u1)) + ReLU(d1 - SDF(u2))) + delta2 (ReLU(SDF(u1) - d2) + ...)

    Taken literally (``mode="literal"``) with the paper's ``d1 = 0.02 > d2 = 0.01``, the two hinges
    of one contact can never vanish together: for ``d2 <= s <= d1`` their sum is the constant
    ``d1 - d2``, and outside that interval it grows. With ``delta1 = delta2 = delta`` the literal
    loss is therefore ``2 delta (d1 - d2)`` plus a hinge band that is zero on ``[d2, d1]`` =
    1-2 cm *outside* the surface: its gradient at ``SDF = 0`` pushes contacts outward, which
    contradicts the text ("ensures that the contact points remain on the object's surface",
    "prevents excessive penetration or detachment"). No sign convention rescues it: with SDF
    positive inside it would demand >= 2 cm penetration, and with an unsigned distance it would
    penalize being *closer* than 2 cm.

    The default (``mode="band"``) reads the first hinge as the penetration term the text
    describes, i.e. a dropped minus sign, ``ReLU(-SDF - d1)``::

        delta1 (ReLU(-SDF(u1) - d1) + ReLU(-SDF(u2) - d1))          # penetration deeper than d1
      + delta2 (ReLU(SDF(u1) - d2) + ReLU(SDF(u2) - d2))            # gap wider than d2

    which is zero on the band ``-d1 <= SDF <= d2`` (up to 2 cm into, 1 cm off the surface), so
    both hinges can be zero, a contact exactly on the surface costs nothing, and ``delta1``,
    ``delta2`` weight penetration and detachment separately, as the text says.

    Args:
        sdf_u1: ``(M,)`` signed distances at u1 [m], positive outside the object.
        sdf_u2: ``(M,)`` signed distances at u2.
        cfg: thresholds and weights (paper defaults if None).
        mode: ``"band"`` or ``"literal"``; None takes ``cfg.sa_mode``.

    Returns:
        ``(M,)`` losses.
    """
    cfg = cfg or RegularizerConfig()
    mode = mode or cfg.sa_mode
    s = torch.stack([sdf_u1, sdf_u2])
    if mode == "band":
        inner = torch.relu(-s - cfg.d1)
    elif mode == "literal":
        inner = torch.relu(cfg.d1 - s)
    else:
        raise ValueError(f"mode must be 'band' or 'literal', got {mode!r}")
    outer = torch.relu(s - cfg.d2)
    return cfg.delta1 * inner.sum(dim=0) + cfg.delta2 * outer.sum(dim=0)


# --- signed distance functions ---------------------------------------------------------------


class SurfaceQuery(NamedTuple):
    """Result of an SDF query at ``(..., 3)`` points."""

    #: ``(...)`` signed distances [m], positive outside; differentiable w.r.t. the points.
    sdf: torch.Tensor
    #: ``(..., 3)`` unit outward normals of the nearest surface sample(s); detached.
    normals: torch.Tensor


class SDFLike(Protocol):
    """Anything :func:`regularization` can query for distances and normals."""

    def query(self, points: torch.Tensor) -> SurfaceQuery:
        """Signed distances and outward normals at ``(..., 3)`` points."""
        ...


def _knn_indices(
    queries: torch.Tensor, points: torch.Tensor, k: int, chunk_elems: int
) -> torch.Tensor:
    """Indices ``(Q, k)`` of the k nearest ``points`` to each query, brute force in blocks.

    Both query and point sets are cut into blocks so that one distance block holds at most
    ``chunk_elems`` entries, whatever N is; a running top-k merges the point blocks.
    """
    q_total, n_total = queries.shape[0], points.shape[0]
    p_block = max(1, min(n_total, chunk_elems))
    q_block = max(1, chunk_elems // p_block)
    out = []
    with torch.no_grad():
        for qs in range(0, q_total, q_block):
            qc = queries[qs : qs + q_block]
            best_d: torch.Tensor | None = None
            best_i: torch.Tensor | None = None
            for ps in range(0, n_total, p_block):
                pc = points[ps : ps + p_block]
                # cdist uses the matmul expansion for big blocks: fast, and exact enough in
                # float64 (errors ~1e-8 m against sample spacings of ~1e-3 m) to rank neighbours.
                dist = torch.cdist(qc, pc)
                if k == 1:  # min is several times cheaper than topk
                    d, i = dist.min(dim=1, keepdim=True)
                else:
                    d, i = torch.topk(dist, min(k, pc.shape[0]), dim=1, largest=False)
                i = i + ps
                if best_d is not None and best_i is not None:
                    d = torch.cat([best_d, d], dim=1)
                    i = torch.cat([best_i, i], dim=1)
                    d, sel = torch.topk(d, min(k, d.shape[1]), dim=1, largest=False)
                    i = torch.gather(i, 1, sel)
                best_d, best_i = d, i
            assert best_i is not None  # n_total >= 1 is checked by the caller
            out.append(best_i)
    if not out:
        return torch.zeros((0, min(k, n_total)), dtype=torch.int64, device=queries.device)
    return torch.cat(out)


class PointCloudSDF:
    """Signed distance to an oriented point cloud: the plane through the nearest point(s).

    ``SDF(q) = mean_j n_j . (q - p_j)`` over the ``k`` nearest points ``p_j`` (outward normals
    ``n_j``), i.e. the signed distance to the tangent plane of the nearest observed surface
    point. It is exact for planar patches, accurate within a few sample spacings of a smooth
    surface, and a lower bound on the distance to the nearest sample (``|n . d| <= |d|``)
    further away. It is differentiable w.r.t. the query (gradient ``mean_j n_j``); the
    neighbour search itself (blocked brute force, ``O(Q N)``, in float64 under ``no_grad``) is
    piecewise constant and carries no gradient.

    Args:
        points: ``(N, 3)`` surface points (world frame), N >= 1.
        normals: ``(N, 3)`` outward normals (normalized here).
        k: neighbours averaged per query (1 = nearest point only; larger smooths noise).
        chunk_elems: size bound of one distance block in the search (memory, not results).
        search: ``"brute"`` (blocked torch search, runs on the queries' device) or ``"kdtree"``
            (SciPy's cKDTree on the CPU, built once: much faster for many queries on a CPU,
            e.g. the regularizers of a training step). Same neighbours up to distance ties.
    """

    def __init__(
        self,
        points: npt.ArrayLike | torch.Tensor,
        normals: npt.ArrayLike | torch.Tensor,
        k: int = 1,
        chunk_elems: int = _CHUNK_ELEMS,
        search: Literal["brute", "kdtree"] = "brute",
    ) -> None:
        pts = torch.as_tensor(np.asarray(points, dtype=np.float64)).reshape(-1, 3)
        nrm = torch.as_tensor(np.asarray(normals, dtype=np.float64)).reshape(-1, 3)
        if pts.shape != nrm.shape:
            raise ValueError(f"points {tuple(pts.shape)} and normals {tuple(nrm.shape)} differ")
        if pts.shape[0] == 0:
            raise ValueError("PointCloudSDF needs at least one point")
        if not (torch.isfinite(pts).all() and torch.isfinite(nrm).all()):
            raise ValueError("points/normals contain NaN/inf")
        length = torch.linalg.vector_norm(nrm, dim=1, keepdim=True)
        if (length <= _EPS).any():
            raise ValueError("normals must be non-zero")
        if k < 1 or chunk_elems < 1:
            raise ValueError(f"k and chunk_elems must be positive, got {k}, {chunk_elems}")
        if search not in ("brute", "kdtree"):
            raise ValueError(f"search must be 'brute' or 'kdtree', got {search!r}")
        self.points = pts
        self.normals = nrm / length
        self.k = int(k)
        self.chunk_elems = int(chunk_elems)
        self._tree = cKDTree(pts.numpy()) if search == "kdtree" else None

    @classmethod
    def from_cloud(cls, cloud: object, k: int = 1) -> PointCloudSDF:
        """Build from anything with ``points`` and outward ``normals`` (a ``fusion.PointCloud``)."""
        return cls(cloud.points, cloud.normals, k=k)  # type: ignore[attr-defined]

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def nearest(self, points: torch.Tensor) -> torch.Tensor:
        """Indices ``(..., k)`` of the nearest cloud points to ``(..., 3)`` queries."""
        # The search runs on the queries' device (a GPU during training) in float64.
        q = points.detach().reshape(-1, 3).to(torch.float64)
        if self._tree is not None:
            k = min(self.k, len(self))
            _, found = self._tree.query(q.cpu().numpy(), k=k)
            idx = torch.as_tensor(np.asarray(found, dtype=np.int64).reshape(-1, k), device=q.device)
            return idx.reshape(*points.shape[:-1], k)
        idx = _knn_indices(q, self.points.to(q.device), self.k, self.chunk_elems)
        return idx.reshape(*points.shape[:-1], idx.shape[-1])

    def query(self, points: torch.Tensor) -> SurfaceQuery:
        """Signed distances (differentiable) and outward normals (detached) at ``(..., 3)``."""
        idx = self.nearest(points)
        dtype, device = points.dtype, points.device
        p = self.points.to(device=device, dtype=dtype)[idx]  # (..., k, 3)
        n = self.normals.to(device=device, dtype=dtype)[idx]
        sdf = ((points.unsqueeze(-2) - p) * n).sum(dim=-1).mean(dim=-1)
        normal = n.mean(dim=-2)
        normal = normal / _safe_norm(normal).unsqueeze(-1)
        return SurfaceQuery(sdf, normal.detach())

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        """Signed distances at ``(..., 3)`` points; see :meth:`query`."""
        return self.query(points).sdf


class MeshSDF:
    """Signed distance to a triangle mesh: exact (trimesh) and a differentiable approximation.

    * :meth:`exact` / :meth:`exact_query`: NumPy, non-differentiable, exact distance to the mesh
      via ``trimesh.proximity`` (sign from the inside test, so the mesh should be watertight).
      trimesh reports *positive inside*; the sign is flipped here to the SDF convention used
      throughout this module (positive outside).
    * :meth:`query` / ``__call__``: torch, differentiable, a :class:`PointCloudSDF` over
      ``n_samples`` area-uniform surface samples carrying their faces' outward normals.

    Args:
        mesh: the object mesh in the frame of the queries (world frame for grasps).
        n_samples: surface samples of the differentiable approximation (50k gives ~1 mm spacing
            on a 10 cm object).
        seed: seed of the surface sampling, so results are reproducible.
        k: neighbours averaged by the approximation.
    """

    def __init__(
        self, mesh: trimesh.Trimesh, n_samples: int = 50_000, seed: int = 0, k: int = 1
    ) -> None:
        import trimesh

        if n_samples < 1:
            raise ValueError(f"n_samples must be positive, got {n_samples}")
        self.mesh = mesh
        pts, face = trimesh.sample.sample_surface(mesh, int(n_samples), seed=seed)
        normals = np.asarray(mesh.face_normals)[face]
        # An inside-out (negatively wound) watertight mesh has inward face normals; flip them so
        # the approximation keeps the positive-outside convention of exact().
        if mesh.is_watertight and mesh.volume < 0:
            normals = -normals
        self._flip = bool(mesh.is_watertight and mesh.volume < 0)
        self.samples = PointCloudSDF(pts, normals, k=k)

    def exact(self, points: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Exact signed distances ``(...)`` [m], positive outside, at ``(..., 3)`` points."""
        import trimesh

        q = np.asarray(points, dtype=np.float64)
        flat = q.reshape(-1, 3)
        if flat.shape[0] == 0:
            return np.zeros(q.shape[:-1])
        # trimesh: positive inside the mesh; this module: positive outside.
        d = -np.asarray(trimesh.proximity.signed_distance(self.mesh, flat), dtype=np.float64)
        return d.reshape(q.shape[:-1])

    def exact_query(
        self, points: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Exact signed distances and the outward normal of the closest triangle.

        Returns:
            ``(sdf, normals)``: ``(...)`` and ``(..., 3)`` float64. At an edge or vertex the
            closest triangle, and so the normal, is one of the incident faces.
        """
        import trimesh

        q = np.asarray(points, dtype=np.float64)
        flat = q.reshape(-1, 3)
        if flat.shape[0] == 0:
            return np.zeros(q.shape[:-1]), np.zeros(q.shape)
        _, _, tri = trimesh.proximity.closest_point(self.mesh, flat)
        normals = np.asarray(self.mesh.face_normals)[tri] * (-1.0 if self._flip else 1.0)
        return self.exact(q), normals.reshape(q.shape)

    def query(self, points: torch.Tensor) -> SurfaceQuery:
        """Differentiable approximation; see :class:`PointCloudSDF`."""
        return self.samples.query(points)

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        """Differentiable approximate signed distances at ``(..., 3)`` points."""
        return self.samples.query(points).sdf


# --- the full regularizer --------------------------------------------------------------------


def contact_points(
    grasps: torch.Tensor, mode: ContactMode = "pad"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Left/right contacts (eq. 13) of an ``(M, 9)`` grasp tensor ``(x, v, phi, w, d)``.

    Args:
        grasps: ``(M, 9)`` grasps, the :class:`~ncd_bench.grasp.GraspBatch` row layout.
        mode: ``"pad"``: ``R (0, -+w/2, 0) + x``, the pad centres (our grasp centre already sits
            between the pads); ``"eq13"``: ``R (h + d, -+w/2, 0) + x`` with ``h = GSR_HEIGHT``,
            the paper's ``d_det`` verbatim.

    Returns:
        ``(p_left, p_right)``, each ``(M, 3)``, differentiable w.r.t. ``grasps``.
    """
    if grasps.ndim != 2 or grasps.shape[1] != GRASP_ARRAY_LEN:
        raise ValueError(
            f"grasps must have shape (M, {GRASP_ARRAY_LEN}), got {tuple(grasps.shape)}"
        )
    if mode == "pad":
        offset: float | torch.Tensor = 0.0
    elif mode == "eq13":
        offset = grasps[:, 8] + GSR_HEIGHT
    else:
        raise ValueError(f"contact mode must be 'pad' or 'eq13', got {mode!r}")
    return contact_points_torch(grasps[:, 0:3], grasps[:, 3:6], grasps[:, 6], grasps[:, 7], offset)


def _terms(
    grasps: torch.Tensor,
    sdf: SDFLike | None,
    centroids: torch.Tensor | None,
    normals: tuple[torch.Tensor, torch.Tensor] | None,
    sdf_values: tuple[torch.Tensor, torch.Tensor] | None,
    cfg: RegularizerConfig,
    need: tuple[bool, bool, bool],
) -> dict[str, torch.Tensor]:
    """All three terms plus their inputs; a term not in ``need`` and lacking inputs is NaN."""
    need_ffc, need_sym, need_sa = need
    p1, p2 = contact_points(grasps, cfg.contacts)
    m, dtype, device = grasps.shape[0], grasps.dtype, grasps.device
    nan = torch.full((m,), float("nan"), dtype=dtype, device=device)
    out: dict[str, torch.Tensor] = {}

    # One SDF query serves both the normals (FFC) and the distances (SA).
    q: SurfaceQuery | None = None
    if sdf is not None and (normals is None or sdf_values is None):
        q = sdf.query(torch.stack([p1, p2]))
    if normals is not None:
        n1, n2 = (n.to(device=device, dtype=dtype) for n in normals)
    elif q is not None:
        n1, n2 = q.normals[0], q.normals[1]
    else:
        n1 = n2 = None
    if sdf_values is not None:
        s1, s2 = (s.to(device=device, dtype=dtype) for s in sdf_values)
    elif q is not None:
        s1, s2 = q.sdf[0], q.sdf[1]
    else:
        s1 = s2 = None

    if n1 is not None and n2 is not None:
        cos1, cos2 = ffc_cosines(p1, p2, n1, n2, cfg.normal_convention)
        out["cos_left"], out["cos_right"] = cos1, cos2
        out["ffc"] = torch.relu(cfg.c_f - cos1) + torch.relu(cfg.c_f - cos2)
    elif need_ffc:
        raise ValueError("L_ffc needs contact normals: pass sdf= or normals=")
    else:
        out["ffc"] = out["cos_left"] = out["cos_right"] = nan

    if centroids is not None:
        c = torch.as_tensor(centroids, dtype=dtype, device=device)
        if c.shape not in ((3,), (m, 3)):
            raise ValueError(f"centroids must have shape (3,) or ({m}, 3), got {tuple(c.shape)}")
        out["sym"] = symmetry_loss(p1, p2, c)
    elif need_sym:
        raise ValueError("L_sym needs object centroids: pass centroids=")
    else:
        out["sym"] = nan

    if s1 is not None and s2 is not None:
        out["sdf_left"], out["sdf_right"] = s1, s2
        out["sa"] = surface_alignment_loss(s1, s2, cfg)
    elif need_sa:
        raise ValueError("L_sa needs signed distances: pass sdf= or sdf_values=")
    else:
        out["sa"] = out["sdf_left"] = out["sdf_right"] = nan

    zero = torch.zeros((m,), dtype=dtype, device=device)
    ffc = out["ffc"] if cfg.use_ffc else zero
    sym = out["sym"] if cfg.use_sym else zero
    sa = out["sa"] if cfg.use_sa else zero
    out["reg"] = cfg.alpha * (ffc + sym) + cfg.beta * sa
    return out


def regularization(
    grasps: torch.Tensor,
    sdf: SDFLike | None = None,
    centroids: torch.Tensor | None = None,
    cfg: RegularizerConfig | None = None,
    normals: tuple[torch.Tensor, torch.Tensor] | None = None,
    sdf_values: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> dict[str, torch.Tensor]:
    """Per-grasp regularizers and ``L_reg = alpha (L_ffc + L_sym) + beta L_sa`` (eq. 15).

    Contacts come from :func:`contact_points` (``cfg.contacts``). Contact normals and signed
    distances come from one ``sdf.query`` at the contacts: the normals of the nearest surface
    samples (detached, see the module docstring) and the differentiable plane distances.
    Explicit ``normals`` / ``sdf_values`` override the query (e.g. ground-truth normals).

    Terms switched off in ``cfg`` are returned as zeros and need no inputs; an enabled term
    whose inputs are missing raises.

    Args:
        grasps: ``(M, 9)`` grasps ``(x, v, phi, w, d)`` (GraspBatch layout), typically a network
            output with ``requires_grad``.
        sdf: an :class:`SDFLike` of the scene or target object (:class:`PointCloudSDF` of the
            observed cloud, or :class:`MeshSDF`).
        centroids: object centroid ``C`` of each grasp, ``(3,)`` or ``(M, 3)``
            (see :func:`grasp_centroids`).
        cfg: weights, thresholds and switches (paper defaults if None).
        normals: optional ``(n_left, n_right)``, each ``(M, 3)``, in ``cfg.normal_convention``.
        sdf_values: optional ``(sdf_left, sdf_right)``, each ``(M,)``, positive outside.

    Returns:
        ``{"ffc", "sym", "sa", "reg"}``, each ``(M,)``; the training loss is ``["reg"].mean()``.

    Raises:
        ValueError: on a wrong grasp/centroid shape or a missing input of an enabled term.
    """
    cfg = cfg or RegularizerConfig()
    if not (cfg.use_ffc or cfg.use_sa):
        sdf = None  # nothing needs it: skip the neighbour search
    out = _terms(
        grasps, sdf, centroids, normals, sdf_values, cfg, (cfg.use_ffc, cfg.use_sym, cfg.use_sa)
    )
    zero = torch.zeros_like(out["reg"])
    return {
        "ffc": out["ffc"] if cfg.use_ffc else zero,
        "sym": out["sym"] if cfg.use_sym else zero,
        "sa": out["sa"] if cfg.use_sa else zero,
        "reg": out["reg"],
    }


def grasp_centroids(
    grasps: GraspBatch,
    centroids: npt.ArrayLike | Mapping[int, npt.ArrayLike],
) -> npt.NDArray[np.float64]:
    """The object centroid ``C`` of each grasp, ``(M, 3)``.

    Args:
        grasps: the grasps.
        centroids: ``(3,)`` (one object), ``(M, 3)`` (per grasp), or a mapping from object id to
            centroid. With a mapping, a grasp uses its ``object_ids`` entry; a grasp whose id is
            not in the mapping (e.g. -1, unassigned) uses the centroid nearest to its centre.

    Returns:
        ``(M, 3)`` float64 centroids.
    """
    m = len(grasps)
    if isinstance(centroids, Mapping):
        if not centroids:
            raise ValueError("centroid mapping is empty")
        ids = list(centroids)
        table = np.stack([np.asarray(centroids[i], dtype=np.float64).reshape(3) for i in ids])
        lookup = {int(i): j for j, i in enumerate(ids)}
        rows = np.array([lookup.get(int(i), -1) for i in grasps.object_ids], dtype=np.int64)
        missing = rows < 0
        if missing.any():
            d = np.linalg.norm(grasps.centers[missing, None, :] - table[None], axis=-1)
            rows[missing] = np.argmin(d, axis=1)
        return table[rows] if m else np.zeros((0, 3))
    c = np.asarray(centroids, dtype=np.float64)
    if c.shape == (3,):
        return np.broadcast_to(c, (m, 3)).copy()
    if c.shape == (m, 3):
        return c.copy()
    raise ValueError(f"centroids must be (3,), ({m}, 3) or a mapping, got shape {c.shape}")


def regularizer_metrics(
    grasps: GraspBatch,
    sdf: SDFLike | None = None,
    centroids: npt.ArrayLike | Mapping[int, npt.ArrayLike] | None = None,
    cfg: RegularizerConfig | None = None,
    exact: bool = True,
) -> dict[str, npt.NDArray[np.generic]]:
    """The regularizers as per-grasp diagnostics (NumPy, no gradients).

    Unlike :func:`regularization`, every term is computed whatever the ``use_*`` switches (they
    only shape ``"reg"``), and a term whose inputs are missing is NaN instead of an error.

    Args:
        grasps: the grasps to score.
        sdf: scene/object SDF. For a :class:`MeshSDF` with ``exact=True`` the exact mesh
            distances and closest-face normals are used instead of the sampled approximation.
        centroids: see :func:`grasp_centroids`.
        cfg: weights, thresholds and switches (paper defaults if None).
        exact: prefer exact mesh queries where ``sdf`` offers them.

    Returns:
        ``(M,)`` arrays: ``"ffc"``, ``"sym"``, ``"sa"``, ``"reg"`` (eq. 15), the cosines
        ``"cos_left"``, ``"cos_right"`` of eqs. 8-9, ``"sdf_left"``, ``"sdf_right"`` [m], and
        the bool ``"ffc_ok"`` (both eqs. 8-9 hold, non-strictly, at ``c_f``).
    """
    cfg = cfg or RegularizerConfig()
    g = torch.as_tensor(grasps.to_array(), dtype=torch.float64)
    c = None if centroids is None else torch.as_tensor(grasp_centroids(grasps, centroids))
    normals = sdf_values = None
    query_sdf = sdf
    if exact and isinstance(sdf, MeshSDF) and len(grasps):
        with torch.no_grad():
            p1, p2 = contact_points(g, cfg.contacts)
        s, n = sdf.exact_query(torch.stack([p1, p2]).numpy())
        normals = (torch.as_tensor(n[0]), torch.as_tensor(n[1]))
        sdf_values = (torch.as_tensor(s[0]), torch.as_tensor(s[1]))
        query_sdf = None
    with torch.no_grad():
        out = _terms(g, query_sdf, c, normals, sdf_values, cfg, (False, False, False))
    res: dict[str, npt.NDArray[np.generic]] = {k: v.numpy().copy() for k, v in out.items()}
    res["ffc_ok"] = (res["cos_left"] >= cfg.c_f) & (res["cos_right"] >= cfg.c_f)
    return res
