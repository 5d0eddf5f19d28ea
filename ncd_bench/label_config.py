"""The parameters of the analytic grasp labels: :class:`LabelConfig` (GraspNet's grid, the 2F-85).

One frozen dataclass read by every step of the labels (:mod:`ncd_bench.labels`): the candidate
grid (:mod:`ncd_bench.label_candidates`), the friction levels (:mod:`ncd_bench.force_closure`)
and the collision points and emptiness threshold (:mod:`ncd_bench.scene_geometry`,
:mod:`ncd_bench.scene_collision`). It imports no mesh library, so configs (datagen, the models)
can name it without loading the geometry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from ncd_bench.collision import DEFAULT_EMPTY_MIN_POINTS
from ncd_bench.gripper import DEPTH_RANGE, MAX_WIDTH, ROBOTIQ_2F85, GripperSpec

__all__ = ["LabelConfig"]


@dataclass(frozen=True)
class LabelConfig:
    """Parameters of the analytic labels (defaults: GraspNet's grid, the 2F-85 gripper).

    Attributes:
        point_spacing: Farthest-point spacing of the grasp points on each object [m].
        max_points_per_object: Cap on grasp points per object (None = no cap).
        num_views: Approach views on the Fibonacci sphere (GraspNet: 300).
        max_view_angle: Largest angle between a view direction and the surface normal [rad].
        views_per_point: Views drawn per grasp point among the admissible ones (None = all).
        max_approach_z: Views whose approach vector points up more than this (world z
            component) are skipped: they come from below the table top.
        num_angles: In-plane angles over ``[0, pi)`` (GraspNet: 12).
        depths: Grasp depths ``d`` [m] (fingertips ``d`` beyond the contact plane).
        inset_range: Depths ``s`` below the grasp point searched for the contact plane [m].
        inset_step: Step of that search [m].
        palm_clearance: The contact plane is at most ``finger_length - d - palm_clearance``
            below the grasp point, so the palm face stays this far above it [m].
        mu_levels: Friction coefficients tested, ascending (GraspNet's AP_mu levels).
        width_margin: Added to the contact distance to get the opening ``w`` [m].
        min_width: Smallest accepted opening [m].
        max_width: Largest accepted opening [m] (the 2F-85 stroke).
        collision_spacing: Spacing of
            :meth:`~ncd_bench.scene_geometry.SceneGeometry.collision_points` [m].
        table_margin: Table points are laid out this far around the objects [m].
        empty_min_points: Fewer object points than this between the fingers = empty.
        spec: Gripper dimensions of the GSR.
        seed: Seed of :func:`~ncd_bench.labels.label_scene` when no generator is passed.
        collision_seed: Seed of the collision point sampling (kept apart from ``seed`` so the
            ground-truth cloud does not change with the candidate sampling).
    """

    point_spacing: float = 0.008
    max_points_per_object: int | None = None
    num_views: int = 300
    max_view_angle: float = math.radians(60.0)
    views_per_point: int | None = 6
    max_approach_z: float = 0.5
    num_angles: int = 12
    depths: tuple[float, ...] = (0.01, 0.02, 0.03, 0.04)
    inset_range: tuple[float, float] = (0.005, 0.045)
    inset_step: float = 0.005
    palm_clearance: float = 0.005
    mu_levels: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
    width_margin: float = 0.01
    min_width: float = 0.0
    max_width: float = MAX_WIDTH
    collision_spacing: float = 0.003
    table_margin: float = 0.25
    empty_min_points: int = DEFAULT_EMPTY_MIN_POINTS
    spec: GripperSpec = field(default=ROBOTIQ_2F85)
    seed: int = 0
    collision_seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "depths", tuple(float(d) for d in self.depths))
        object.__setattr__(self, "mu_levels", tuple(float(m) for m in self.mu_levels))
        _require(self.point_spacing > 0, "point_spacing", "must be > 0")
        _require(
            self.max_points_per_object is None or self.max_points_per_object >= 1,
            "max_points_per_object",
            "must be None or >= 1",
        )
        _require(self.num_views >= 1, "num_views", "must be >= 1")
        _require(0 < self.max_view_angle <= math.pi, "max_view_angle", "must be in (0, pi]")
        _require(
            self.views_per_point is None or self.views_per_point >= 1,
            "views_per_point",
            "must be None or >= 1",
        )
        _require(-1 <= self.max_approach_z <= 1, "max_approach_z", "must be in [-1, 1]")
        _require(self.num_angles >= 1, "num_angles", "must be >= 1")
        _require(
            len(self.depths) >= 1 and all(d > 0 for d in self.depths),
            "depths",
            "must be a non-empty tuple of positive depths",
        )
        lo, hi = DEPTH_RANGE
        _require(
            all(d <= self.spec.finger_length for d in self.depths),
            "depths",
            f"must not exceed the finger length {self.spec.finger_length} (GraspNet: {lo}-{hi})",
        )
        lo_s, hi_s = (float(v) for v in self.inset_range)
        object.__setattr__(self, "inset_range", (lo_s, hi_s))
        _require(0 <= lo_s <= hi_s, "inset_range", "must be (lo, hi) with 0 <= lo <= hi")
        _require(
            all(lo_s + d <= self.spec.finger_length - self.palm_clearance for d in self.depths),
            "inset_range",
            "leaves no room: need inset_range[0] + depth + palm_clearance <= finger_length",
        )
        _require(self.inset_step > 0, "inset_step", "must be > 0")
        _require(self.palm_clearance >= 0, "palm_clearance", "must be >= 0")

        mu = np.asarray(self.mu_levels)
        _require(
            len(mu) >= 1 and bool(np.all(mu > 0)) and bool(np.all(np.diff(mu) > 0)),
            "mu_levels",
            "must be positive and strictly ascending",
        )
        _require(self.width_margin >= 0, "width_margin", "must be >= 0")
        _require(
            0 <= self.min_width < self.max_width,
            "min_width/max_width",
            "need 0 <= min_width < max_width",
        )
        _require(self.collision_spacing > 0, "collision_spacing", "must be > 0")
        _require(self.table_margin >= 0, "table_margin", "must be >= 0")
        _require(self.empty_min_points >= 1, "empty_min_points", "must be >= 1")

    def insets(self) -> npt.NDArray[np.float64]:
        """The searched contact-plane depths below the grasp point [m], ascending."""
        lo, hi = self.inset_range
        n = int(math.floor((hi - lo) / self.inset_step + 1e-9)) + 1
        return lo + self.inset_step * np.arange(n)


def _require(ok: bool, name: str, message: str) -> None:
    if not ok:
        raise ValueError(f"LabelConfig.{name} {message}")
