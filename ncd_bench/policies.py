"""The classical grasp policies: ``random``, ``antipodal`` and ``label-oracle``.

* ``random`` (:class:`RandomPolicy`): random grasps at object points, a lower bound;
* ``antipodal`` (:class:`AntipodalPolicy`): antipodal sampling on the fused cloud, checked with
  the exact collision function (the classical baseline);
* ``label-oracle`` (:class:`LabelOraclePolicy`): the ground-truth labels of the true meshes,
  ranked; privileged (it reads :attr:`~ncd_bench.policy_api.PlanContext.scene`).

The policy interface, the privilege gate and the registry are :mod:`ncd_bench.policy_api`'s;
this module re-exports them (``PlanContext``, ``Policy``, ``WithheldScene``, ``is_privileged``,
``plan_context``, ``register_policy``, ``available_policies``, ``make_policy``,
``policy_identity``, ``DEPRECATED_NAMES``, ``ENTRY_POINT_GROUP``), so
``from ncd_bench.policies import make_policy, PlanContext`` keeps working; code in this package
imports them from :mod:`ncd_bench.policy_api`. The learned policies are
:mod:`ncd_bench.models.policy`'s, ``sim-oracle`` is :mod:`ncd_bench.sim_oracle`'s: all are
found by name through :data:`~ncd_bench.policy_api.BUILTIN_POLICIES`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.spatial import cKDTree

from ncd_bench.collision import empty_grasps, grasp_collides
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.grasp import GraspBatch, approach_angle_to_rotation
from ncd_bench.gripper import DEPTH_RANGE, MAX_WIDTH
from ncd_bench.labels import GraspLabels, LabelConfig, label_scene
from ncd_bench.observation import Observation, off_table_indices
from ncd_bench.policy_api import (
    BUILTIN_POLICIES,
    DEPRECATED_NAMES,
    ENTRY_POINT_GROUP,
    PlanContext,
    Policy,
    WithheldScene,
    available_policies,
    is_privileged,
    make_policy,
    plan_context,
    policy_identity,
    register_policy,
)


@dataclass
class RandomPolicy:
    """Random grasps at random object-surface points: random approach from above, random angle,
    full opening, medium depth. A lower bound, and a check that the pipeline runs."""

    name: str = "random"
    num_grasps: int = 50

    def plan(self, observation: Observation, context: PlanContext) -> GraspBatch:
        idx = off_table_indices(observation, context.table_z)
        if len(idx) == 0:
            return GraspBatch.from_array(np.zeros((0, 9)))
        rng = context.rng
        pick = rng.choice(idx, size=self.num_grasps)
        approach = rng.normal(size=(self.num_grasps, 3))
        approach[:, 2] = -np.abs(approach[:, 2]) - 0.5  # from above
        approach /= np.linalg.norm(approach, axis=1, keepdims=True)
        rows = np.column_stack(
            [
                observation.cloud.points[pick],
                approach,
                rng.uniform(-math.pi, math.pi, self.num_grasps),
                np.full(self.num_grasps, MAX_WIDTH - 0.005),
                np.full(self.num_grasps, 0.02),
            ]
        )
        return GraspBatch.from_array(rows, scores=rng.uniform(size=self.num_grasps))


@dataclass
class AntipodalPolicy:
    """The classical baseline: antipodal sampling on the fused cloud (GPD-style candidates).

    1. Seed points on the objects; the closing axis is the seed's inward normal.
    2. March along it through the cloud to the first point whose outward normal faces the
       opposite way (within ``antipodal_angle``): the second contact.
    3. Approach directions around the closing axis, from above (within ``max_tilt`` of
       straight down), at several depths.
    4. Keep grasps that the exact collision function C(P, G) passes on the observed cloud and
       that are not empty; rank by antipodality, verticality and depth.
    """

    name: str = "antipodal"
    num_seeds: int = 400
    num_approaches: int = 8
    depths: tuple[float, ...] = (0.015, 0.025, 0.035)
    antipodal_angle_deg: float = 25.0
    max_tilt_deg: float = 60.0
    march_step: float = 0.002
    line_radius: float = 0.003
    min_width: float = 0.008
    width_margin: float = 0.012  # opening beyond the contact distance (clears noise and curvature)
    min_depth: float = 0.005
    tip_clearance: float = 0.004  # fingertips stay this far above the table [m]

    def plan(self, observation: Observation, context: PlanContext) -> GraspBatch:
        pts = observation.cloud.points.astype(np.float64)
        nrm = observation.cloud.normals.astype(np.float64)
        idx = off_table_indices(observation, context.table_z)
        if len(idx) == 0:
            return GraspBatch.from_array(np.zeros((0, 9)))
        rng = context.rng
        seeds = rng.choice(idx, size=min(self.num_seeds, len(idx)), replace=False)
        tree = cKDTree(pts)
        p1, n1 = pts[seeds], nrm[seeds]
        closing = -n1
        # March along the closing axis; the first point with an opposite normal is contact 2.
        ts = np.arange(self.min_width, MAX_WIDTH, self.march_step)
        probe = p1[:, None, :] + ts[None, :, None] * closing[:, None, :]
        dist, near = tree.query(probe.reshape(-1, 3), distance_upper_bound=self.line_radius)
        near = near.reshape(len(seeds), len(ts))
        hit = np.isfinite(dist.reshape(len(seeds), len(ts)))
        cos_lim = math.cos(math.radians(self.antipodal_angle_deg))
        n2_all = np.where(hit[..., None], nrm[np.minimum(near, len(pts) - 1)], 0.0)
        opposite = hit & (np.einsum("sij,sj->si", n2_all, closing) > cos_lim)
        has = opposite.any(axis=1)
        if not has.any():
            return GraspBatch.from_array(np.zeros((0, 9)))
        first = np.argmax(opposite, axis=1)
        s = np.nonzero(has)[0]
        j2 = near[s, first[s]]
        p1, n1, p2, n2 = p1[s], n1[s], pts[j2], nrm[j2]
        axis = p2 - p1
        width = np.linalg.norm(axis, axis=1)
        y = axis / width[:, None]
        quality = np.minimum(np.einsum("ij,ij->i", -n1, y), np.einsum("ij,ij->i", n2, y))
        centers = 0.5 * (p1 + p2)
        grasps = self._candidates(centers, y, width + self.width_margin, quality, context.table_z)
        if len(grasps) == 0:
            return grasps
        free = ~grasp_collides(pts, grasps) & ~empty_grasps(pts, grasps)
        return grasps[free].sort_by_score().nms()

    def _candidates(
        self,
        centers: np.ndarray,
        y: np.ndarray,
        width: np.ndarray,
        quality: np.ndarray,
        table_z: float,
    ) -> GraspBatch:
        """Approach directions around each closing axis, from above, at several depths."""
        down = np.array([0.0, 0.0, -1.0])
        # The approach in the plane normal to y that is closest to straight down.
        a0 = down - np.einsum("ij,j->i", y, down)[:, None] * y
        norm = np.linalg.norm(a0, axis=1)
        ok = (norm > 1e-3) & (width <= MAX_WIDTH - 0.002)
        a0 = a0[ok] / norm[ok, None]
        y, centers, width, quality = y[ok], centers[ok], width[ok], quality[ok]
        b0 = np.cross(y, a0)
        max_tilt = math.radians(self.max_tilt_deg)
        thetas = np.linspace(-max_tilt, max_tilt, self.num_approaches)
        rows, scores = [], []
        for theta in thetas:
            approach = math.cos(theta) * a0 + math.sin(theta) * b0
            vertical = -approach[:, 2]
            keep = vertical > math.cos(max_tilt)
            if not keep.any():
                continue
            R = np.stack([approach[keep], y[keep], np.cross(approach[keep], y[keep])], axis=2)
            # Deepest depth that keeps the fingertips above the table: flat objects need
            # shallow grasps.
            height = centers[keep, 2] - table_z
            max_depth = (height - self.tip_clearance) / np.maximum(vertical[keep], 1e-3)
            for depth in self.depths:
                d = np.minimum(depth, max_depth)
                ok_d = d >= self.min_depth
                if not ok_d.any():
                    continue
                rows.append(
                    GraspBatch.from_rotations(
                        centers[keep][ok_d], R[ok_d], width[keep][ok_d], d[ok_d]
                    ).to_array()
                )
                depth_term = (d[ok_d] - DEPTH_RANGE[0]) / (DEPTH_RANGE[1] - DEPTH_RANGE[0])
                scores.append(
                    0.6 * quality[keep][ok_d] + 0.3 * vertical[keep][ok_d] + 0.1 * depth_term
                )
        if not rows:
            return GraspBatch.from_array(np.zeros((0, 9)))
        return GraspBatch.from_array(np.concatenate(rows), scores=np.concatenate(scores))


@dataclass
class LabelOraclePolicy:
    """Analytic ground-truth labels on the true meshes: a perfect detector of *label-good*
    grasps, not an upper bound (it lifts less than ``ncd``: the labels' force closure barely
    predicts a lift in this simulation, docs/generalization.md; ``sim-oracle`` tries these
    grasps in physics first).

    Privileged: it reads :attr:`PlanContext.scene`, labels the scene's current objects
    GraspNet-style (:mod:`ncd_bench.labels`) and ranks the collision-free, non-empty
    force-closure grasps by their friction score (lowest mu first) and verticality. Called
    ``oracle`` before (a deprecated alias, :data:`DEPRECATED_NAMES`).
    """

    # a class attribute, not a field: no init argument, and not part of policy_identity
    privileged: ClassVar[bool] = True
    name: str = "label-oracle"
    mu_max: float = 0.6
    point_spacing: float = 0.012
    views_per_point: int = 4
    #: Also return, after the label-good grasps, the collision-free non-empty ones without force
    #: closure at ``mu_max`` (ranked by verticality): candidates for ``sim-oracle``, which tries
    #: grasps in physics, where force closure barely predicts a lift.
    include_without_closure: bool = False
    #: When a scene gives no candidate at all, label it once more at half the point spacing
    #: (about four times the points) with every admissible view: a small or flat last object
    #: can fall between the default samples (``sim-oracle`` sets it).
    dense_retry: bool = False

    def plan(self, observation: Observation, context: PlanContext) -> GraspBatch:
        if context.scene is None:
            raise NcdBenchError(f"the {self.name} policy needs the scene (PlanContext.scene)")
        geometry = context.scene.geometry()  # a Scene's (ncd_bench.scene.Scene.geometry)
        if not geometry.meshes:
            return GraspBatch.from_array(np.zeros((0, 9)))
        cfg = LabelConfig(point_spacing=self.point_spacing, views_per_point=self.views_per_point)
        ranked = self._ranked(label_scene(geometry, cfg, context.rng))
        if len(ranked) or not self.dense_retry:
            return ranked
        dense = LabelConfig(point_spacing=self.point_spacing / 2, views_per_point=None)
        return self._ranked(label_scene(geometry, dense, context.rng))

    def _ranked(self, labels: GraspLabels) -> GraspBatch:
        """The label-good grasps by friction score and verticality (then, with
        ``include_without_closure``, the free non-empty others by verticality)."""
        good = labels.good(self.mu_max)
        grasps = labels.grasps[np.flatnonzero(good)]
        vertical = -grasps.approaches[:, 2]
        ranked = grasps.with_scores((1.1 - labels.mu[good]) + 0.2 * vertical).sort_by_score()
        ranked = ranked.nms() if len(ranked) else ranked
        if not self.include_without_closure:
            return ranked
        # free and not empty, but no force closure at mu_max: after every label-good grasp
        rest = ~good & ~labels.collision & ~labels.empty
        others = labels.grasps[np.flatnonzero(rest)]
        if len(others) == 0:
            return ranked
        others = others.with_scores(-1.0 - 0.2 * others.approaches[:, 2]).sort_by_score().nms()
        return GraspBatch.concatenate([ranked, others])


#: The class's name before it was renamed with its policy (``oracle``): part of that deprecated
#: alias, removed with it.
OraclePolicy = LabelOraclePolicy


__all__ = [
    "BUILTIN_POLICIES",
    "DEPRECATED_NAMES",
    "ENTRY_POINT_GROUP",
    "AntipodalPolicy",
    "LabelOraclePolicy",
    "PlanContext",
    "Policy",
    "RandomPolicy",
    "WithheldScene",
    "approach_angle_to_rotation",
    "available_policies",
    "is_privileged",
    "make_policy",
    "off_table_indices",
    "plan_context",
    "policy_identity",
    "register_policy",
]
