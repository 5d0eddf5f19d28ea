"""The whole learned model (paper Fig. 1): backbone, detector heads and NCD, and inference.

:class:`NCDGraspNet` holds the three parts; :meth:`NCDGraspNet.plan` is the inference of eq. 7::

    fused cloud -> backbone fields -> graspness -> seeds (FPS) -> best views -> cylinder
    grouping -> operation head (s_grasp, w, t per angle x depth) -> top bins per seed
    -> NCD f(z, G) -> s_total = s_grasp * f -> NMS -> ranked GraspBatch

With ``use_ncd=False`` the same network ranks by ``s_grasp`` alone: the ``grasp-only`` baseline.

Weights are saved with their complete :class:`ModelConfig` (every key) and its hash
(:func:`save_model`, format :data:`WEIGHTS_FORMAT`); loading (:func:`load_model`) rebuilds the
model from the stored config and refuses a file of another format (``bench/upgrade_weights.py``
upgrades older ones), one whose config does not match the one asked for, or whose hash does not
match its own config.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ncd_bench.collision import COLLISION_REGIONS, PointIndex
from ncd_bench.config import differing_keys, from_dict
from ncd_bench.exceptions import ConfigError, NcdBenchError
from ncd_bench.grasp import GraspBatch
from ncd_bench.gripper import FINGER_WIDTH, MAX_WIDTH
from ncd_bench.io_utils import atomic_path
from ncd_bench.labels import LabelConfig
from ncd_bench.models.backbone import GridSpec, VoxelUNet, voxelize
from ncd_bench.models.detector import DetectorConfig, GraspHeads, farthest_point_sampling
from ncd_bench.models.ncd import NeuralCollisionDetector, decoder_precision

__all__ = [
    "InferenceConfig",
    "ModelConfig",
    "NCDGraspNet",
    "PlanResult",
    "config_hash",
    "init_from",
    "load_model",
    "save_model",
]

#: Version of the weight-file layout. 2: the detector config names its cylinder sampling and
#: whether the operation head runs per angle frame. 3: the stored config holds every key of
#: :class:`ModelConfig` (formats 1 and 2 left out the keys added later at the values of before
#: them). :func:`load_model` loads this format only; ``bench/upgrade_weights.py`` upgrades a
#: file of format 1 or 2, with the values those files were trained with.
WEIGHTS_FORMAT = 3
#: Largest growth [m] of ``ModelConfig.ncd_evidence``; shrinking is bounded by half the finger
#: width (the fingers' boxes vanish there, ``collision.grown_gsr``).
MAX_EVIDENCE_GROW = 0.01
MIN_EVIDENCE_GROW = -FINGER_WIDTH / 2


@dataclass(frozen=True)
class InferenceConfig:
    """Parameters of :meth:`NCDGraspNet.plan` (not part of the weights' identity).

    Attributes:
        num_points: Observed points fed to the network (uniform random subsample).
        num_seeds: Farthest-point-sampled seeds.
        objectness_threshold: Seeds need an objectness probability above this.
        graspness_threshold: ...and a graspness above this (normalized units, see targets).
        min_candidates: When fewer points pass both thresholds, the this many object points of
            highest graspness are the candidates instead.
        views_per_seed: Best views kept per seed.
        bins_per_view: Best (angle, depth) bins kept per view.
        max_approach_z: Views whose approach points up more than this are skipped (from below
            the table); the labels never contain them.
        max_view_angle: Largest angle between a view and the seed's observed normal [rad] (the
            labels' admissible cone).
        nms_translation: NMS distance [m].
        nms_rotation_deg: NMS angle [deg].
        refine_steps: ``ncd-refine`` gradient steps (0: off); see :meth:`NCDGraspNet.refine`.
        refine_top: Grasps refined (the best by s_grasp x f).
        refine_step: Length of one step in (x, w) [m].
        refine_max_shift: Largest total change of (x, w) [m].
        ncd_bf16: Run the NCD decoder in bfloat16 where the CPU supports it natively
            (:func:`~ncd_bench.models.ncd.decoder_precision`; 2-3x faster, decisions within a
            fraction of a percent of float32: ``bench/bench_ncd.py``). Off by default.
    """

    num_points: int = 8192
    num_seeds: int = 256
    objectness_threshold: float = 0.5
    graspness_threshold: float = 0.1
    min_candidates: int = 128
    views_per_seed: int = 1
    bins_per_view: int = 4
    # the labels' admissible views (one source: LabelConfig)
    max_approach_z: float = LabelConfig.max_approach_z
    max_view_angle: float = LabelConfig.max_view_angle
    nms_translation: float = 0.03
    nms_rotation_deg: float = 30.0
    refine_steps: int = 0
    refine_top: int = 64
    refine_step: float = 0.001
    refine_max_shift: float = 0.008
    ncd_bf16: bool = False


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of :class:`NCDGraspNet` (its hash identifies a weight file).

    Attributes:
        grid: The workspace voxel grid of the backbone.
        fine_channels: Channels of the backbone's 1 cm field.
        channels: Channels of its 2, 4 and 8 cm levels.
        coarse_channels: Channels of its 2 cm output field.
        light_decoder: The backbone's decoder mixes each skip connection with a 1x1x1
            convolution before its 3x3x3 block (:class:`~ncd_bench.models.backbone.VoxelUNet`).
        detector: Sizes of the grasp heads.
        ncd_frequencies: Positional-encoding frequencies of the NCD (paper: 8).
        ncd_hidden: Hidden layers of the NCD decoder (paper: 360, 512, 512, 256).
        ncd_region: The collision region NCD learns (:data:`~ncd_bench.collision.CollisionRegion`):
            the paper's GSR (``"gsr"``), or the GSR and the 2F-85's palm housing (``"body"``,
            with keypoints in the housing too). Training labels follow it.
        ncd_evidence: GSR growths [m] of NCD's observed-cloud evidence (an extension:
            :func:`~ncd_bench.models.ncd.observed_evidence`); empty (the paper's NCD): none.
        ncd_evidence_points: The evidence counts a uniform subsample of at most this many
            points of the fused cloud: counts scale with the cloud's density, so inference
            must count at the density of the training clouds (``DatagenConfig.max_points``).
    """

    grid: GridSpec = field(default_factory=GridSpec)
    fine_channels: int = 16
    channels: tuple[int, int, int] = (32, 64, 96)
    coarse_channels: int = 32
    light_decoder: bool = False
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    ncd_frequencies: int = 8
    ncd_hidden: tuple[int, ...] = (360, 512, 512, 256)
    ncd_region: str = "gsr"
    ncd_evidence: tuple[float, ...] = ()
    ncd_evidence_points: int = 20_000

    def __post_init__(self) -> None:
        if self.ncd_region not in COLLISION_REGIONS:
            raise ConfigError(
                f"model.ncd_region: must be one of {COLLISION_REGIONS}, got {self.ncd_region!r}"
            )
        bad = [g for g in self.ncd_evidence if not MIN_EVIDENCE_GROW < g <= MAX_EVIDENCE_GROW]
        if bad:  # NaN too
            raise ConfigError(
                f"model.ncd_evidence: growths must be in ({MIN_EVIDENCE_GROW}, "
                f"{MAX_EVIDENCE_GROW}] m, got {bad}"
            )
        if self.ncd_evidence_points < 1:
            raise ConfigError("model.ncd_evidence_points: must be >= 1")
        if self.ncd_evidence and self.ncd_region != "gsr":
            raise ConfigError("model.ncd_evidence: counts the paper's GSR; use ncd_region: gsr")

    def to_dict(self) -> dict[str, Any]:
        """Plain data (lists for tuples), every key (what a weight file stores)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys or wrong types raise ``ConfigError``."""
        return from_dict(cls, data, "model")


def config_hash(cfg: ModelConfig) -> str:
    """SHA-256 (16 hex digits) of the config's canonical JSON."""
    return _dict_hash(cfg.to_dict())


def _dict_hash(data: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


@dataclass
class PlanResult:
    """Ranked grasps of one scene and what led to them (for figures and diagnostics).

    Attributes:
        grasps: Ranked grasps after NMS, ``scores`` = s_total (or s_grasp without NCD).
        candidates: Every candidate before NMS, ``scores`` = s_total.
        s_grasp: ``(C,)`` detector scores of the candidates.
        f: ``(C,)`` NCD collision-free probabilities of the candidates (NaN without NCD).
        points: ``(N, 3)`` the points the network saw.
        objectness: ``(N,)`` probabilities.
        graspness: ``(N,)`` predicted graspness.
        timings: Seconds per stage.
    """

    grasps: GraspBatch
    candidates: GraspBatch
    s_grasp: np.ndarray
    f: np.ndarray
    points: np.ndarray
    objectness: np.ndarray
    graspness: np.ndarray
    timings: dict[str, float]


class NCDGraspNet(nn.Module):
    """Backbone + GSNet-style heads + Neural Collision Detection."""

    def __init__(self, cfg: ModelConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or ModelConfig()
        self.backbone = VoxelUNet(
            cfg.fine_channels, cfg.channels, cfg.coarse_channels, cfg.light_decoder
        )
        field_channels = cfg.fine_channels + cfg.coarse_channels
        self.heads = GraspHeads(cfg.detector, cfg.grid, field_channels)
        self.ncd = NeuralCollisionDetector(
            cfg.grid,
            field_channels,
            cfg.ncd_frequencies,
            cfg.ncd_hidden,
            cfg.ncd_region,
            cfg.ncd_evidence,
        )

    def fields(self, points: torch.Tensor, normals: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The scene's feature fields (the latent of the whole scene, computed once)."""
        return self.backbone(voxelize(points, normals, self.cfg.grid))

    @torch.no_grad()
    def plan(
        self,
        points: np.ndarray,
        normals: np.ndarray,
        use_ncd: bool = True,
        cfg: InferenceConfig | None = None,
        rng: np.random.Generator | None = None,
    ) -> PlanResult:
        """Ranked grasps for an observed cloud (module docstring).

        Args:
            points, normals: ``(N, 3)`` fused cloud and outward normals, world frame.
            use_ncd: multiply by the NCD's ``f`` (the ``ncd`` policy) or not (``grasp-only``).
            cfg: inference parameters.
            rng: draws the point subsample (a fixed seed when None, so results repeat).
        """
        cfg = cfg or InferenceConfig()
        rng = rng if rng is not None else np.random.default_rng(0)
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        nrm = np.asarray(normals, dtype=np.float32).reshape(-1, 3)
        if len(pts) > cfg.num_points:
            keep = np.sort(rng.choice(len(pts), cfg.num_points, replace=False))
            pts, nrm = pts[keep], nrm[keep]
        p, n = torch.from_numpy(pts), torch.from_numpy(nrm)
        empty = GraspBatch.from_array(np.zeros((0, 9)))
        if len(pts) == 0:
            z = np.zeros(0)
            return PlanResult(empty, empty, z, z, pts, z, z, timings)
        fields = self.fields(p, n)
        t1 = time.perf_counter()
        timings["backbone"] = t1 - t0
        feats = self.heads.point_features(fields, p, n)
        obj_logit, gness = self.heads.point_scores(feats)
        obj = torch.sigmoid(obj_logit)
        is_obj = obj > cfg.objectness_threshold
        cand = torch.nonzero(is_obj & (gness > cfg.graspness_threshold)).squeeze(1)
        if len(cand) < cfg.min_candidates:
            # Few confident points (a hard scene, small objects): the most graspable object
            # points instead, so that a scene with objects always gets seeds.
            ranked = torch.where(is_obj, gness, torch.full_like(gness, -math.inf))
            k = min(cfg.min_candidates, int(is_obj.sum()))
            cand = torch.topk(ranked, k).indices
        if len(cand) == 0:
            z = np.zeros(0)
            return PlanResult(empty, empty, z, z, pts, obj.numpy(), gness.numpy(), timings)
        start = int(torch.argmax(gness[cand]))
        seeds_idx = cand[farthest_point_sampling(p[cand], cfg.num_seeds, start)]
        seeds, seed_feat = p[seeds_idx], feats[seeds_idx]
        # views: admissible ones only (from above, within the cone around the seed's normal)
        vs = self.heads.view_scores(seed_feat)
        views = self.heads.views
        ok = (-views[None, :, 2] <= cfg.max_approach_z) & (
            n[seeds_idx] @ views.T >= math.cos(cfg.max_view_angle)
        )
        vs = torch.where(ok, vs, torch.full_like(vs, -math.inf))
        k = min(cfg.views_per_seed, vs.shape[1])
        top_v, top_i = torch.topk(vs, k, dim=1)
        valid = torch.isfinite(top_v).reshape(-1)
        seed_rep = torch.arange(len(seeds)).repeat_interleave(k)[valid]
        approach = -views[top_i.reshape(-1)[valid]]
        t2 = time.perf_counter()
        timings["seeds_views"] = t2 - t1
        if len(seed_rep) == 0:
            z = np.zeros(0)
            return PlanResult(empty, empty, z, z, pts, obj.numpy(), gness.numpy(), timings)
        score, width, offset = self.heads.operate(
            p, n, seeds[seed_rep], approach, seed_feat[seed_rep]
        )
        g = self.heads.grasps(seeds[seed_rep], approach, width.clamp(0.0, MAX_WIDTH), offset)
        flat_s = score.reshape(len(seed_rep), -1)
        # An opening beyond the stroke is no grasp the 2F-85 can make (the labels never hold
        # one): the net extrapolates there, for objects wider than the gripper.
        flat_s = torch.where(
            width.reshape(len(seed_rep), -1) > MAX_WIDTH, torch.full_like(flat_s, -1.0), flat_s
        )
        b = min(cfg.bins_per_view, flat_s.shape[1])
        top_s, top_b = torch.topk(flat_s, b, dim=1)
        cand_g = torch.gather(
            g.reshape(len(seed_rep), -1, 9), 1, top_b[..., None].expand(-1, -1, 9)
        )
        cand_g = cand_g.reshape(-1, 9)
        s_grasp = top_s.reshape(-1).clamp(0.0, 1.0)
        t3 = time.perf_counter()
        timings["operation"] = t3 - t2
        if use_ncd:
            cloud = self.evidence_cloud(points, rng) if self.cfg.ncd_evidence else None
            with decoder_precision(cfg.ncd_bf16):
                f = torch.sigmoid(self.ncd(fields, cand_g, cloud))
            if cfg.refine_steps > 0:
                cand_g, f = self.refine(fields, cand_g, f * s_grasp, cfg, cloud)
                timings["refine"] = time.perf_counter() - t3
            s_total = s_grasp * f
            f_np = f.numpy().astype(np.float64)
        else:
            s_total = s_grasp
            f_np = np.full(len(cand_g), np.nan)
        t4 = time.perf_counter()
        timings["ncd"] = t4 - t3
        candidates = GraspBatch.from_array(
            cand_g.numpy().astype(np.float64), scores=s_total.numpy()
        )
        ranked = candidates.sort_by_score().nms(cfg.nms_translation, cfg.nms_rotation_deg)
        timings["nms"] = time.perf_counter() - t4
        timings["total"] = time.perf_counter() - t0
        return PlanResult(
            ranked,
            candidates,
            s_grasp.numpy().astype(np.float64),
            f_np,
            pts,
            obj.numpy(),
            gness.numpy(),
            timings,
        )

    def evidence_cloud(
        self, points: np.ndarray, rng: np.random.Generator | None = None
    ) -> PointIndex:
        """The cloud the evidence counts: the fused cloud (not the network's subsample), cut to
        ``ncd_evidence_points`` as the training shards were (``DatagenConfig.max_points``;
        ``rng``: the subsample's draw, a fixed seed when None)."""
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        if len(pts) > self.cfg.ncd_evidence_points:
            rng = rng if rng is not None else np.random.default_rng(0)
            keep = rng.choice(len(pts), self.cfg.ncd_evidence_points, replace=False)
            pts = pts[np.sort(keep)]
        return PointIndex(pts)

    def refine(
        self,
        fields: tuple[torch.Tensor, ...],
        grasps: torch.Tensor,
        scores: torch.Tensor,
        cfg: InferenceConfig,
        cloud: PointIndex | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``ncd-refine``: gradient steps on the best grasps through the differentiable NCD.

        The relaxed problem of eq. 5: the ``refine_top`` best grasps (by ``scores``) move their
        centre x and width w (approach, angle and depth stay: they are the detector's discrete
        choices) to maximize ``log f(z, G)``, by normalized gradient steps of ``refine_step``
        metres, at most ``refine_max_shift`` in all, and the width stays within the stroke.

        Returns the grasps (refined rows replaced) and their new ``f``. ``cloud``: the observed
        cloud of an NCD with evidence (counted again at every step, without a gradient).
        """
        k = min(cfg.refine_top, len(grasps))
        top = torch.topk(scores, k).indices
        g0 = grasps[top].detach()
        delta = torch.zeros((k, 4), dtype=g0.dtype)  # dx, dy, dz, dw
        for _ in range(cfg.refine_steps):
            with torch.enable_grad():
                d = delta.clone().requires_grad_(True)
                g = torch.cat(
                    [g0[:, :3] + d[:, :3], g0[:, 3:7], g0[:, 7:8] + d[:, 3:], g0[:, 8:]], 1
                )
                loss = -torch.nn.functional.logsigmoid(self.ncd(fields, g, cloud)).sum()
                (grad,) = torch.autograd.grad(loss, d)
            step = grad / grad.norm(dim=1, keepdim=True).clamp(min=1e-12)
            delta = delta - cfg.refine_step * step
            shift = delta.norm(dim=1, keepdim=True)
            delta = delta * (cfg.refine_max_shift / shift.clamp(min=cfg.refine_max_shift))
        g = torch.cat(
            [g0[:, :3] + delta[:, :3], g0[:, 3:7], g0[:, 7:8] + delta[:, 3:], g0[:, 8:]], 1
        )
        g[:, 7] = g[:, 7].clamp(0.0, MAX_WIDTH)
        out = grasps.clone()
        out[top] = g
        return out, torch.sigmoid(self.ncd(fields, out, cloud))


def save_model(path: str | Path, model: NCDGraspNet, meta: dict[str, Any] | None = None) -> None:
    """Write weights (float32), config, config hash and ``meta`` to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {
        "format": WEIGHTS_FORMAT,
        "config": model.cfg.to_dict(),
        "config_hash": config_hash(model.cfg),
        "state_dict": {k: v.detach().float().cpu() for k, v in model.state_dict().items()},
        "meta": meta or {},
    }
    with atomic_path(path) as tmp:
        torch.save(blob, tmp)


def init_from(model: NCDGraspNet, source: NCDGraspNet) -> None:
    """Copy ``source``'s weights into ``model`` (a training stage's ``init``).

    The configs must be equal, except that a paper-NCD ``source`` may start a wider NCD: a
    ``"body"`` one (housing keypoints) or one with observed-cloud evidence
    (``ncd_evidence``). The NCD decoder's first layer then gets zero weights for the new inputs
    (appended after the old ones), so the new model starts out computing exactly ``source``'s
    ``f`` and learns what they add.

    Raises:
        NcdBenchError: the architectures differ otherwise.
    """
    src, dst = source.cfg, model.cfg
    want = dataclasses.replace(dst, ncd_region=src.ncd_region, ncd_evidence=src.ncd_evidence)
    widen_region = (src.ncd_region, dst.ncd_region) == ("gsr", "body")
    add_evidence = not src.ncd_evidence and bool(dst.ncd_evidence)
    same = dst == src
    ok = want == src and (
        same
        or (widen_region and dst.ncd_evidence == src.ncd_evidence)
        or (add_evidence and dst.ncd_region == src.ncd_region)
    )
    if not ok:
        raise NcdBenchError(
            f"init weights have config {config_hash(src)}, but this stage trains "
            f"{config_hash(dst)}; only a paper-GSR NCD can start a body one, and only an NCD "
            "without evidence one with it"
        )
    state = source.state_dict()
    if not same:
        key = "ncd.mlp.0.weight"
        old = state[key]
        new = torch.zeros_like(model.state_dict()[key])
        new[:, : old.shape[1]] = old
        state = {**state, key: new}
    model.load_state_dict(state)


def load_model(
    path: str | Path, expected: ModelConfig | None = None, device: str = "cpu"
) -> tuple[NCDGraspNet, dict[str, Any]]:
    """Load :func:`save_model` weights; returns the model (eval mode) and the file's meta.

    Raises:
        NcdBenchError: missing file, another format than :data:`WEIGHTS_FORMAT` (the message
            names the upgrade), a hash that does not match the stored config, a stored config
            that is not complete, or one that differs from ``expected``.
    """
    path = Path(path)
    if not path.is_file():
        raise NcdBenchError(f"model weights not found: {path} (run `make train` to make them)")
    try:
        blob = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:  # not a torch file, truncated, or pickled arbitrary objects
        raise NcdBenchError(
            f"{path}: not an ncd-bench weight file ({type(exc).__name__})"
        ) from None
    if not isinstance(blob, dict) or "config" not in blob:
        raise NcdBenchError(f"{path}: not an ncd-bench weight file (no config)")
    fmt = blob.get("format")
    if isinstance(fmt, int) and fmt > WEIGHTS_FORMAT:
        raise NcdBenchError(
            f"{path}: weight file format {fmt}, but this version of ncd-bench loads format "
            f"{WEIGHTS_FORMAT} only (the file is of a newer ncd-bench: update ncd-bench)"
        )
    if fmt != WEIGHTS_FORMAT:
        raise NcdBenchError(
            f"{path}: weight file format {fmt}, but this version of ncd-bench loads format "
            f"{WEIGHTS_FORMAT} only; upgrade the file (formats 1 and 2) with "
            f"`python bench/upgrade_weights.py {path} UPGRADED.pt` (bench/ of the ncd-bench "
            "source tree; see CHANGELOG.md), or retrain (make train)"
        )
    stored = blob["config"]
    got = _dict_hash(stored)
    if got != blob.get("config_hash"):
        raise NcdBenchError(
            f"{path}: config hash {blob.get('config_hash')} does not match its config ({got})"
        )
    cfg = ModelConfig.from_dict(stored)
    if cfg.to_dict() != stored:  # a key left out would take today's default, not the trained one
        differ = differing_keys(stored, cfg.to_dict())
        raise NcdBenchError(
            f"{path}: its config is not complete ({', '.join(differ[:6])} missing or not as "
            f"save_model writes them): not a format-{WEIGHTS_FORMAT} weight file"
        )
    got = config_hash(cfg)
    if expected is not None and config_hash(expected) != got:
        raise NcdBenchError(
            f"{path}: weights were trained with model config {got}, but config "
            f"{config_hash(expected)} was asked for; retrain (make train) or use matching weights"
        )
    model = NCDGraspNet(cfg)
    try:
        model.load_state_dict(blob["state_dict"])
    except (RuntimeError, KeyError) as exc:  # layer shapes of another code version
        first = str(exc).strip().splitlines()[-1].strip()
        raise NcdBenchError(
            f"{path}: its tensors do not fit this version's network for its config ({first}); "
            "retrain (make train) or use weights of this version"
        ) from None
    model.to(device).eval()
    return model, dict(blob.get("meta", {}))
