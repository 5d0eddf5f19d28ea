"""Training targets of the detector heads, from one datagen shard (:mod:`ncd_bench.datagen`).

The analytic labels are a cloud of candidates ``(x, v, phi, w, d)`` with a min-mu, a collision
and an emptiness flag, each attached to its *grasp point* (where its approach axis enters the
object). For a seed ``p`` (an observed point), the labels whose grasp point lies within
``radius`` (1 cm) of ``p`` give its targets:

* a label's **quality** is ``q = (1.4 - mu) / 1.2`` for a good label (force closure at some
  mu <= 1.2, collision-free, not empty): 1 at mu = 0.2, 1/6 at mu = 1.2; 0 for any other label
  (GSNet's ``1.1 - mu`` shifted so that every good grasp scores above every bad one);
* **view target** ``(300,)``: the best quality among the seed's labels of each view (the view
  nearest to minus the approach), with a mask of the views that have labels. Views without
  labels are not trained (the labels sample 4 admissible views per grasp point);
* **teacher view**: one labelled view per seed, drawn with weights ``q_view + 0.1`` (mostly
  good views, some bad ones), at which the operation head is trained (GSNet trains its
  operation head at the ground-truth view too);
* **operation targets** ``(12 angles, 4 depths)`` at the teacher view: the best quality of the
  bin's labels (angle ``phi mod pi`` to the nearest of 12, depth to the nearest of 4), its width
  and its centre offset ``t = (x - p) . v``, with masks: ``score_mask`` where the bin has a label,
  ``good_mask`` where its best label is good (widths and offsets are trained only there).

**Graspness**: the shard's per-point value over :data:`GRASPNESS_SCALE`, clipped to 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from ncd_bench.label_candidates import fibonacci_views
from ncd_bench.label_config import LabelConfig
from ncd_bench.models.detector import DetectorConfig, view_index

__all__ = [
    "GRASPNESS_SCALE",
    "SceneTargets",
    "SeedTargets",
    "label_quality",
    "trial_corrected_quality",
]

#: Graspness values of the data rarely exceed this; targets are ``min(g / scale, 1)``.
GRASPNESS_SCALE = 0.2
#: Largest friction level of the labels (quality 1/6 there); one source: LabelConfig.
_MU_MAX = LabelConfig.mu_levels[-1]


def label_quality(
    mu: npt.NDArray[np.floating], collision: npt.NDArray[np.integer], empty: npt.NDArray[np.integer]
) -> npt.NDArray[np.float32]:
    """``(1.4 - mu) / 1.2`` for good labels, 0 otherwise (module docstring)."""
    good = (mu > 0) & (collision == 0) & (empty == 0)
    return np.where(good, (_MU_MAX + 0.2 - mu) / _MU_MAX, 0.0).astype(np.float32)


def trial_corrected_quality(
    quality: npt.NDArray[np.float32], arrays: dict[str, np.ndarray]
) -> npt.NDArray[np.float32]:
    """``quality`` with each reachable physics trial's outcome (1 lifted, 0 not) in place of
    the analytic value of the candidate it executed.

    Raises:
        ValueError: the shard has no physics trials (``DatagenConfig.physics_trials``).
    """
    if "trial_index" not in arrays:
        raise ValueError(
            "loss.trial_quality needs shards with physics trials (DatagenConfig.physics_trials)"
        )
    out = np.array(quality, dtype=np.float32)
    reached = arrays["trial_reachable"].astype(bool)
    out[arrays["trial_index"][reached]] = arrays["trial_lifted"][reached].astype(np.float32)
    return out


@dataclass(frozen=True)
class SeedTargets:
    """Targets of ``S`` seeds (module docstring); arrays are float32 / bool / int64."""

    seed_index: npt.NDArray[np.int64]  # (S,) index into the scene's points
    view_target: npt.NDArray[np.float32]  # (S, V)
    view_mask: npt.NDArray[np.bool_]  # (S, V)
    teacher_view: npt.NDArray[np.int64]  # (S,)
    score: npt.NDArray[np.float32]  # (S, A, D)
    score_mask: npt.NDArray[np.bool_]
    width: npt.NDArray[np.float32]
    offset: npt.NDArray[np.float32]
    good_mask: npt.NDArray[np.bool_]


class SceneTargets:
    """Label lookups of one scene, built once per shard (the KD-tree, bins, qualities).

    Args:
        arrays: a shard's arrays (:func:`ncd_bench.shards.load_shard`).
        cfg: the detector's views, angles and depths.
        radius: labels within this of a seed count for it [m].
        trial_quality: take the physics trials' outcomes as the quality of the candidates
            they executed (:func:`trial_corrected_quality`).
    """

    def __init__(
        self,
        arrays: dict[str, np.ndarray],
        cfg: DetectorConfig,
        radius: float = 0.01,
        trial_quality: bool = False,
    ) -> None:
        self.cfg = cfg
        self.radius = radius
        g = arrays["label_grasps"].astype(np.float64)
        self.views = fibonacci_views(cfg.num_views)
        self.view = view_index(self.views, g[:, 3:6])
        step = math.pi / cfg.num_angles
        self.angle = (
            np.rint(np.remainder(g[:, 6], math.pi) / step).astype(np.int64) % cfg.num_angles
        )
        depths = np.asarray(cfg.depths)
        self.depth = np.argmin(np.abs(g[:, 8:9] - depths[None, :]), axis=1)
        self.quality = label_quality(
            arrays["label_mu"], arrays["label_collision"], arrays["label_empty"]
        )
        if trial_quality:
            self.quality = trial_corrected_quality(self.quality, arrays)
        self.width = g[:, 7].astype(np.float32)
        self.centers = g[:, 0:3]
        self.approach = g[:, 3:6]
        gp = arrays["label_grasp_points"].astype(np.float64)
        self.tree = cKDTree(gp) if len(gp) else None

    def seeds(
        self, points: np.ndarray, seed_index: npt.NDArray[np.int64], rng: np.random.Generator
    ) -> SeedTargets:
        """Targets of the seeds ``points[seed_index]``; ``rng`` draws the teacher views."""
        cfg = self.cfg
        s, nv, na, nd = len(seed_index), cfg.num_views, cfg.num_angles, len(cfg.depths)
        seeds = points[seed_index].astype(np.float64)
        if self.tree is None:
            near = [np.zeros(0, dtype=np.int64)] * s
        else:
            near = self.tree.query_ball_point(seeds, self.radius)
        counts = np.array([len(n) for n in near], dtype=np.int64)
        seed_of = np.repeat(np.arange(s), counts)
        lab = (
            np.concatenate([np.asarray(n, dtype=np.int64) for n in near])
            if counts.sum()
            else (np.zeros(0, dtype=np.int64))
        )
        q = self.quality[lab]
        # views: best quality per (seed, view)
        view_target = np.zeros((s, nv), dtype=np.float32)
        view_mask = np.zeros((s, nv), dtype=bool)
        flat_v = seed_of * nv + self.view[lab]
        np.maximum.at(view_target.reshape(-1), flat_v, q)
        view_mask.reshape(-1)[flat_v] = True
        # teacher view per seed: weights q + 0.1 over labelled views (the seed's own point
        # gives no label when none is near: a random view, fully masked below).
        weights = np.where(view_mask, view_target + 0.1, 0.0)
        total = weights.sum(axis=1, keepdims=True)
        probs = np.where(total > 0, weights / np.maximum(total, 1e-12), 1.0 / nv)
        cum = np.cumsum(probs, axis=1)
        teacher = (cum < rng.random((s, 1)) * cum[:, -1:]).sum(axis=1).clip(0, nv - 1)
        # operation targets at the teacher view
        at = self.view[lab] == teacher[seed_of]
        lab_t, seed_t, q_t = lab[at], seed_of[at], q[at]
        bin_flat = (seed_t * na + self.angle[lab_t]) * nd + self.depth[lab_t]
        score = np.zeros(s * na * nd, dtype=np.float32)
        np.maximum.at(score, bin_flat, q_t)
        score_mask = np.zeros(s * na * nd, dtype=bool)
        score_mask[bin_flat] = True
        # width / offset of the best label of each bin: sort by quality so the last write wins
        order = np.argsort(q_t, kind="stable")
        width = np.zeros(s * na * nd, dtype=np.float32)
        offset = np.zeros(s * na * nd, dtype=np.float32)
        width[bin_flat[order]] = self.width[lab_t[order]]
        t = np.einsum("ij,ij->i", self.centers[lab_t] - seeds[seed_t], self.approach[lab_t]).astype(
            np.float32
        )
        offset[bin_flat[order]] = t[order]
        shape = (s, na, nd)
        return SeedTargets(
            seed_index=np.asarray(seed_index, dtype=np.int64),
            view_target=view_target,
            view_mask=view_mask,
            teacher_view=teacher.astype(np.int64),
            score=score.reshape(shape),
            score_mask=score_mask.reshape(shape),
            width=width.reshape(shape),
            offset=offset.reshape(shape),
            good_mask=(score > 0).reshape(shape),
        )
