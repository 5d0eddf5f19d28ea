"""The GSNet-style grasp detector heads (paper Section III-A, after Wang et al.'s GSNet).

From the backbone's feature fields to grasps, in four steps:

1. **Point head**: per observed point, objectness (on an object, not the table) and graspness
   (how many good grasps approach the object there, :mod:`ncd_bench.datagen`).
2. **Seeds**: farthest-point sampling among the graspable points (objectness and high graspness).
3. **View head**: per seed, a score for each of the 300 approach views (Fibonacci sphere,
   :func:`ncd_bench.label_candidates.fibonacci_views`; the approach is minus the view direction).
4. **Cylinder grouping + operation head**: for a seed and a view, the cloud points in a cylinder
   along the approach (radius 5 cm, 2 cm above to 4 cm below the seed, GSNet's sizes) in the
   view's frame go through a small PointNet. The grouped points are a uniform random subset of
   the cylinder (GSNet's cylinder query), not the seed's nearest neighbours: 64 nearest points
   of an 8k-point cloud span only ~2.5 cm, less than the gripper's stroke, so the head could not
   see an object's far side; the local feature, fused with the seed's backbone
   feature, gives for each of 12 in-plane angles x 4 depths the grasp score ``s_grasp``, the
   width ``w`` and the offset ``t`` of the grasp centre below the seed along the approach
   (``x = seed + t v``; the labels' centre lies on that axis, see ``label_grasp_points``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ncd_bench.exceptions import ConfigError
from ncd_bench.grasp import rotations_torch
from ncd_bench.gripper import MAX_WIDTH
from ncd_bench.label_candidates import fibonacci_views
from ncd_bench.label_config import LabelConfig
from ncd_bench.models.backbone import GridSpec, sample_field

__all__ = ["DetectorConfig", "GraspHeads", "farthest_point_sampling", "mlp"]

#: Ways to pick the grouped points of a cylinder (:class:`DetectorConfig`).
CYLINDER_SAMPLING = ("uniform", "nearest")
#: Seeds per chunk of the per-angle PointNet (cache-sized activations).
_SEEDS_PER_CHUNK = 8
#: Seeds per group of the cylinder query (each group tests the points near it only).
_SEEDS_PER_GROUP = 64
#: Seed of the fixed per-point keys that pick a cylinder's uniform subset (deterministic).
_GROUPING_SEED = 0

#: Scale of the offset t and the width w in the network's outputs [m] (outputs in ~[0, 1]).
OFFSET_SCALE = 0.05
WIDTH_SCALE = MAX_WIDTH


@dataclass(frozen=True)
class DetectorConfig:
    """Sizes of the detector heads (defaults: GSNet's grid of views, angles and depths).

    Attributes:
        num_views: Approach views on the Fibonacci sphere.
        num_angles: In-plane angles over ``[0, pi)``.
        depths: Grasp depths [m].
        point_channels: Channels of the per-point feature.
        cylinder_radius: Radius of the grouping cylinder [m].
        cylinder_height: ``(above, below)`` the seed along the approach [m].
        cylinder_samples: Points grouped per cylinder.
        cylinder_sampling: ``uniform``: a fixed pseudo-random subset of the points inside the
            cylinder (GSNet); ``nearest``: the seed's nearest points that lie inside (the first
            weights' grouping, kept so that format-1 weight files load and behave as trained).
        angle_frames: Run the operation head once per in-plane angle, on the cylinder seen in
            that angle's gripper frame (closing axis = local y), with weights shared across
            angles; each pass gives the angle's 4 depths. False: one pass over the
            ``phi = 0`` frame gives all 12 x 4 bins (the first weights, format 1).
        local_channels: Channels of the cylinder PointNet's output.
        local_hidden: Channels of the cylinder PointNet's first layer.
        op_hidden: Width of the operation head's two hidden layers.
    """

    # the labels' grid (one source: LabelConfig)
    num_views: int = LabelConfig.num_views
    num_angles: int = LabelConfig.num_angles
    depths: tuple[float, ...] = LabelConfig.depths
    point_channels: int = 64
    cylinder_radius: float = 0.05
    cylinder_height: tuple[float, float] = (0.02, 0.04)
    cylinder_samples: int = 64
    cylinder_sampling: str = "uniform"
    angle_frames: bool = True
    local_channels: int = 128
    local_hidden: int = 64
    op_hidden: int = 256

    def __post_init__(self) -> None:
        if self.cylinder_sampling not in CYLINDER_SAMPLING:
            raise ConfigError(
                f"detector.cylinder_sampling: {self.cylinder_sampling!r} is not one of "
                f"{', '.join(CYLINDER_SAMPLING)}"
            )

    @property
    def num_bins(self) -> int:
        """Operation-head bins per (seed, view): angles x depths."""
        return self.num_angles * len(self.depths)


def mlp(sizes: tuple[int, ...], last_relu: bool = False) -> nn.Sequential:
    """Linear + ReLU layers of the given sizes (no ReLU after the last unless asked)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or last_relu:
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def farthest_point_sampling(points: torch.Tensor, k: int, start: int = 0) -> torch.Tensor:
    """Indices of ``k`` farthest-point-sampled points of ``(N, 3)`` (deterministic from
    ``start``); all indices when ``N <= k``."""
    n = points.shape[0]
    if n <= k:
        return torch.arange(n)
    # NumPy: k sequential steps of a few small array operations, where torch's per-call
    # overhead would dominate.
    pts = points.detach().cpu().numpy().astype(np.float32, copy=False)
    chosen = np.empty(k, dtype=np.int64)
    dist = np.full(n, np.inf, dtype=np.float32)
    idx = start
    for i in range(k):
        chosen[i] = idx
        d = pts - pts[idx]
        np.minimum(dist, np.einsum("ij,ij->i", d, d), out=dist)
        idx = int(np.argmax(dist))
    return torch.from_numpy(chosen)


class GraspHeads(nn.Module):
    """Point head, view head, cylinder grouping and operation head (module docstring)."""

    def __init__(self, cfg: DetectorConfig, grid: GridSpec, field_channels: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.grid = grid
        c = cfg.point_channels
        # per point: fields at the point, its normal and height
        self.point_mlp = mlp((field_channels + 4, c, c), last_relu=True)
        self.point_head = mlp((c, 32, 2))  # objectness logit, graspness
        self.view_head = mlp((c, 128, cfg.num_views))
        self.local_mlp = mlp((6, cfg.local_hidden, cfg.local_channels), last_relu=True)
        hidden = (cfg.op_hidden, cfg.op_hidden)
        if cfg.angle_frames:
            # + the world's up axis in the angle's frame: the table's side of the gripper
            self.op_head = mlp((cfg.local_channels + c + 3, *hidden, 3 * len(cfg.depths)))
        else:
            self.op_head = mlp((cfg.local_channels + c, *hidden, 3 * cfg.num_bins))
        views = torch.as_tensor(fibonacci_views(cfg.num_views), dtype=torch.float32)
        self.register_buffer("views", views, persistent=False)
        self.register_buffer(
            "angles",
            torch.arange(cfg.num_angles, dtype=torch.float32) * (math.pi / cfg.num_angles),
            persistent=False,
        )
        self.register_buffer(
            "depths", torch.tensor(cfg.depths, dtype=torch.float32), persistent=False
        )

    # --- per point --------------------------------------------------------------------------

    def point_features(
        self, fields: tuple[torch.Tensor, ...], points: torch.Tensor, normals: torch.Tensor
    ) -> torch.Tensor:
        """``(N, point_channels)`` features of the observed points."""
        f = torch.cat([sample_field(fld, points, self.grid) for fld in fields], dim=1)
        height = (points[:, 2:3] - self.grid.origin[2]) / self.grid.extent[2]
        return self.point_mlp(torch.cat([f, normals, height], dim=1))

    def point_scores(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Objectness logits ``(N,)`` and graspness ``(N,)`` (regression, ~[0, 1])."""
        out = self.point_head(features)
        return out[:, 0], out[:, 1]

    def view_scores(self, seed_features: torch.Tensor) -> torch.Tensor:
        """``(S, num_views)`` view scores (regression of the best grasp quality per view)."""
        return self.view_head(seed_features)

    # --- cylinder grouping and operation head -----------------------------------------------

    def operate(
        self,
        points: torch.Tensor,
        normals: torch.Tensor,
        seeds: torch.Tensor,
        approach: torch.Tensor,
        seed_features: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Cylinder grouping + operation head at ``S`` seeds and their approach vectors.

        Args:
            points, normals: ``(N, 3)`` observed cloud.
            seeds: ``(S, 3)`` seed points.
            approach: ``(S, 3)`` unit approach vectors (the cylinders' axes).
            seed_features: ``(S, point_channels)``.

        Returns:
            Scores, widths [m] and offsets [m], each ``(S, num_angles, num_depths)``.
        """
        cfg = self.cfg
        rot = rotations_torch(approach, torch.zeros_like(approach[:, 0]))  # (S, 3, 3)
        local, n_local, inside = self._cylinder(points, normals, seeds, rot)
        na, nd = cfg.num_angles, len(cfg.depths)
        if not cfg.angle_frames:
            feats = self.local_mlp(torch.cat([local, n_local], dim=-1))
            # ReLU features are >= 0: zeroing the outside points keeps them out of the max.
            feats = (feats * inside[..., None].to(feats.dtype)).max(dim=1).values
            out = self.op_head(torch.cat([feats, seed_features], dim=1))
            s, w, t = out.view(-1, 3, na, nd).unbind(1)
            return s, w * WIDTH_SCALE, t * OFFSET_SCALE
        # The frame of angle phi turns the phi = 0 frame about the approach (x): a vector's
        # coordinates (a, b, c) there are (a, cos b + sin c, -sin b + cos c) in phi's frame.
        # That turn is linear, so it folds into the first layer's weights, one set per angle,
        # and the (S, k, A, 6) turned points never exist.
        cos, sin = torch.cos(self.angles), torch.sin(self.angles)  # (A,)
        first, _, second, _ = self.local_mlp
        w = first.weight  # (H, 6): local xyz, normal xyz

        def turned(c0: torch.Tensor, c1: torch.Tensor, c2: torch.Tensor) -> list[torch.Tensor]:
            return [
                c0.expand(na, *c0.shape),
                cos[:, None] * c1 - sin[:, None] * c2,
                sin[:, None] * c1 + cos[:, None] * c2,
            ]

        w_a = torch.stack(turned(*w[:, :3].T) + turned(*w[:, 3:].T), dim=-1)  # (A, H, 6)
        # Outside picks repeat the first pick (inside whenever any point is): a repeat leaves
        # the max alone, and no (S, k, A, C) mask is needed.
        local = torch.where(inside[..., None], local, local[:, :1])
        n_local = torch.where(inside[..., None], n_local, n_local[:, :1])
        inside = inside[:, :1].expand_as(inside)
        s_, k = local.shape[:2]
        # One product for all angles, the bias as a column of ones (no broadcast copy of the
        # bias into the big output): (S k, A H), laid out as (S, k, A, H).
        ones = local.new_ones(s_, k, 1)
        x = torch.cat([local, n_local, ones], dim=-1)  # (S, k, 7)
        w1 = torch.cat([w_a, first.bias.expand(na, -1)[..., None]], dim=-1)  # (A, H, 7)
        w1 = w1.reshape(-1, 7).T
        w2 = second.weight.T
        any_outside = not bool(inside.all())
        pooled = []
        # A few seeds at a time keep the (seeds, k, A, C) activations in cache (about 2x
        # faster on a CPU than one big product).
        for i in range(0, s_, _SEEDS_PER_CHUNK):
            xi = x[i : i + _SEEDS_PER_CHUNK]
            h = torch.relu_(xi.reshape(-1, 7) @ w1).view(-1, w1.shape[1] // na)
            # The second layer's bias and ReLU commute with the max over points (the bias is
            # the same for every point, ReLU is monotone): both act after the max.
            f = (h @ w2).view(len(xi), k, na, -1)  # (c, k, A, C)
            if any_outside:  # every pick outside: zero features, as in the ReLU max
                f = f.masked_fill(~inside[i : i + len(xi), :, None, None], -math.inf)
            pooled.append(torch.amax(f, dim=1))
        feats = torch.relu_(torch.cat(pooled) + second.bias)  # (S, A, C)
        # world z in each angle's frame (the inverse turn of the weights'): (S, A, 3)
        z_a, z_b, z_c = rot[:, None, 2, :].unbind(-1)  # row 2 of R: world z in the phi = 0 frame
        up = torch.stack([z_a.expand(-1, na), cos * z_b + sin * z_c, cos * z_c - sin * z_b], -1)
        seed_f = seed_features[:, None, :].expand(-1, na, -1)
        out = self.op_head(torch.cat([feats, seed_f, up], dim=-1))  # (S, A, 3 D)
        s, w, t = out.view(-1, na, 3, nd).unbind(2)
        return s, w * WIDTH_SCALE, t * OFFSET_SCALE

    def _cylinder(
        self, points: torch.Tensor, normals: torch.Tensor, seeds: torch.Tensor, rot: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The grouped points of each seed's cylinder in its ``phi = 0`` frame (scaled by the
        radius), their normals there, and which picks lie inside (``(S, k, 3)`` x 2, ``(S, k)``).
        """
        cfg = self.cfg
        above, below = cfg.cylinder_height
        k = min(cfg.cylinder_samples, points.shape[0])
        with torch.no_grad():
            if cfg.cylinder_sampling == "uniform":
                near = self._uniform_picks(points, seeds, rot[:, :, 0], k)
            else:
                near = torch.topk(torch.cdist(seeds, points), k, dim=1, largest=False).indices
        rel = points[near] - seeds[:, None, :]  # (S, k, 3)
        local = torch.einsum("sji,skj->ski", rot, rel)  # grasp frame, x along the approach
        n_local = torch.einsum("sji,skj->ski", rot, normals[near])
        # fewer than k points inside: the picks past them lie outside and are masked
        inside = _in_cylinder(local, cfg.cylinder_radius, above, below)
        return local / cfg.cylinder_radius, n_local, inside

    def _uniform_picks(
        self, points: torch.Tensor, seeds: torch.Tensor, approach: torch.Tensor, k: int
    ) -> torch.Tensor:
        """``(S, k)`` indices: each cylinder's ``k`` inside points of smallest fixed key.

        Every point gets one fixed pseudo-random key; each cylinder keeps the k inside points
        with the smallest keys: a uniform subset, the same on every call. Seeds go in compact
        groups (:func:`_seed_groups`) and a group tests only the points in its bounding box
        grown by the cylinder's reach, about a fifth of the cloud: the same picks as testing
        every point, at half the cost.
        """
        cfg = self.cfg
        above, below = cfg.cylinder_height
        # any inside point lies within this of its seed (+ a margin for round-off)
        reach = math.hypot(cfg.cylinder_radius, max(above, below)) * (1.0 + 1e-3)
        gen = torch.Generator().manual_seed(_GROUPING_SEED)
        keys = torch.rand(points.shape[0], generator=gen, dtype=points.dtype)
        norms2 = (points * points).sum(1)
        near = torch.empty((len(seeds), k), dtype=torch.long)
        for group in _seed_groups(seeds, _SEEDS_PER_GROUP):
            s, v = seeds[group], approach[group]
            lo, hi = s.min(0).values - reach, s.max(0).values + reach
            cand = torch.nonzero(((points >= lo) & (points <= hi)).all(1)).squeeze(1)
            if len(cand) < k:  # a sparse cloud: too few points to pick from; test them all
                cand = torch.arange(points.shape[0])
            pts = points[cand]
            # Height along the approach and squared distance from the axis of every (seed,
            # point) pair from two matrix products: no (S, N, 3) offsets.
            along = v @ pts.T - (v * s).sum(1, keepdim=True)  # (g, n)
            dist2 = (s * s).sum(1, keepdim=True) + norms2[cand][None, :] - 2.0 * s @ pts.T
            inside = (
                (along >= -above)
                & (along <= below)
                & (dist2 - along * along <= cfg.cylinder_radius**2)
            )
            rank = torch.where(inside, keys[cand][None, :], torch.full_like(along, 2.0))
            near[group] = cand[torch.topk(rank, k, dim=1, largest=False).indices]
        return near

    def grasps(
        self,
        seeds: torch.Tensor,
        approach: torch.Tensor,
        widths: torch.Tensor,
        offsets: torch.Tensor,
    ) -> torch.Tensor:
        """``(S, A, D, 9)`` grasps of every bin: ``x = seed + t v``, the bin's angle and depth."""
        s, a, d = widths.shape
        v = approach / approach.norm(dim=-1, keepdim=True)
        x = seeds[:, None, None, :] + offsets[..., None] * v[:, None, None, :]
        v = v[:, None, None, :].expand(s, a, d, 3)
        phi = self.angles.to(x.dtype)[None, :, None].expand(s, a, d)
        depth = self.depths.to(x.dtype)[None, None, :].expand(s, a, d)
        return torch.cat([x, v, phi[..., None], widths[..., None], depth[..., None]], dim=-1)


def _seed_groups(seeds: torch.Tensor, size: int) -> list[torch.Tensor]:
    """Indices of ``(S, 3)`` seeds in spatially compact groups of at most ``size`` (median
    splits along the widest axis, as a k-d tree builds its leaves)."""
    groups, todo = [], [torch.arange(len(seeds))]
    while todo:
        idx = todo.pop()
        if len(idx) <= size:
            groups.append(idx)
            continue
        p = seeds[idx]
        axis = int(torch.argmax(p.max(0).values - p.min(0).values))
        order = idx[torch.argsort(p[:, axis], stable=True)]
        todo += [order[len(idx) // 2 :], order[: len(idx) // 2]]
    return groups


def _in_cylinder(local: torch.Tensor, radius: float, above: float, below: float) -> torch.Tensor:
    """Which grasp-frame points ``(..., 3)`` lie in the grouping cylinder (x along the approach)."""
    x = local[..., 0]
    return (x >= -above) & (x <= below) & (local[..., 1:].norm(dim=-1) <= radius)


def view_index(views: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """Index of the view nearest to ``-approach`` for each ``(M, 3)`` approach."""
    return np.argmax(-approach @ views.T, axis=1)
