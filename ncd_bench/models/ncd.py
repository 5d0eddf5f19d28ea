"""Neural Collision Detection (paper Section III-B, eq. 6): ``f(z, G)`` in ``(0, 1)``.

``f`` is the probability that grasp ``G = (x, v, phi, w, d)`` is collision-free in the scene
encoded by ``z``. As in the paper, ``x``, ``v`` and ``phi`` go through a positional encoding with
8 frequencies, ``w`` and ``d`` enter raw, everything is concatenated with the scene latent and
decoded by an MLP with hidden layers ``(360, 512, 512, 256)`` and a sigmoid.

**The latent z (a documented deviation).** The paper feeds the "global features" of its sparse
ResUNet18. A single vector per scene cannot say *where* the free space is at millimetre scale,
and the paper's own backbone features are per-location anyway. Here ``z(G)`` is the backbone's
two feature fields (:mod:`ncd_bench.models.backbone`) read at :data:`NUM_KEYPOINTS` points of the
grasp's own Grasp Safety Region (the fingers, the palm, the approach path, the centre; see
:func:`gsr_keypoints`), so the decoder sees the scene exactly where the gripper would be. The
fields are computed once per scene; each grasp then costs only the interpolation and the MLP,
which keeps ``f`` cheap and differentiable in ``G`` (the keypoints move with ``G``).

**Observed-cloud evidence (an extension, off in the paper's ``ncd``).** With ``evidence_grows``
the decoder also reads, per grasp, ``log(1 + n_k)`` and ``log(1 + c_k)`` with ``n_k`` the
observed points inside the grasp's GSR grown by ``g_k`` on every face and ``c_k`` those in its
closing region between the fingers (:func:`observed_evidence`, the exact counting of
:mod:`ncd_bench.collision` on the fused cloud at the training clouds' density, all growths and
both counts in one pass). The 1 cm fields blur the millimetres where the detector's candidates are decided
(a fingertip grazing its target); the counts carry them. They are a function of ``G`` but not
differentiable in it (``ncd-refine`` moves grasps through the other inputs only). Their decoder
weights start at zero when a stage starts from paper-NCD weights
(:func:`~ncd_bench.models.network.init_from`), so training starts from that ``f``.
"""

from __future__ import annotations

import contextlib
import logging
import math

import numpy as np
import torch
from torch import nn

from ncd_bench.collision import PointIndex, gsr_counts_grown
from ncd_bench.grasp import GRASP_ARRAY_LEN, GraspBatch, rotations_torch
from ncd_bench.gripper import (
    DEPTH_RANGE,
    FINGER_LENGTH,
    FINGER_WIDTH,
    GSR_BASE_DEPTH,
    MAX_WIDTH,
    PALM_HALF_Y,
    PALM_HALF_Z,
    PREGRASP_DISTANCE,
    ROBOTIQ_2F85,
)
from ncd_bench.models.backbone import GridSpec, sample_field

_log = logging.getLogger(__name__)

__all__ = [
    "NUM_KEYPOINTS",
    "NeuralCollisionDetector",
    "bf16_supported",
    "decoder_precision",
    "gsr_keypoints",
    "num_keypoints",
    "observed_evidence",
    "positional_encoding",
]


def bf16_supported() -> bool:
    """Whether this CPU runs bfloat16 matrix products natively (AVX512-BF16 / AMX, via oneDNN)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def decoder_precision(bf16: bool) -> contextlib.AbstractContextManager:
    """A context for the NCD decoder: bfloat16 autocast when asked for and supported.

    The decoder's MLP is where NCD's time goes (100k grasps: ~2 s in float32 on 2 cores), and
    on CPUs with native bfloat16 it runs 2-3x faster in it. Where the CPU lacks it, this falls
    back to float32 and logs that it did.
    """
    if not bf16:
        return contextlib.nullcontext()
    if not bf16_supported():
        _log.warning("bfloat16 NCD asked for, but this CPU has no native bfloat16: float32")
        return contextlib.nullcontext()
    return torch.autocast("cpu", dtype=torch.bfloat16)


def positional_encoding(x: torch.Tensor, num_frequencies: int) -> torch.Tensor:
    """``gamma(x) = (x, sin(2^k pi x), cos(2^k pi x))_{k < L}`` per channel (NeRF's encoding).

    ``(..., C)`` -> ``(..., C (1 + 2 L))``; inputs are expected in about ``[-1, 1]``.
    """
    freqs = (2.0 ** torch.arange(num_frequencies, dtype=x.dtype, device=x.device)) * math.pi
    angles = x.unsqueeze(-1) * freqs  # (..., C, L)
    enc = torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1).flatten(-2)
    return torch.cat([x, enc], dim=-1)


def _keypoint_table(region: str) -> list[tuple[float, float, float, float]]:
    # Grasp-frame keypoints as (x relative to the fingertips d, y per half width, y offset, z):
    # the point is (d + dx, y_w * w / 2 + y_0, z).
    mid = FINGER_WIDTH / 2
    palm = -FINGER_LENGTH - GSR_BASE_DEPTH / 2
    approach = -FINGER_LENGTH - GSR_BASE_DEPTH
    rows = [
        (0.0, -1, -mid, 0.0),  # fingertips
        (0.0, 1, mid, 0.0),
        (-FINGER_LENGTH / 2, -1, -mid, 0.0),  # finger middles
        (-FINGER_LENGTH / 2, 1, mid, 0.0),
        (-FINGER_LENGTH, -1, -mid, 0.0),  # finger roots
        (-FINGER_LENGTH, 1, mid, 0.0),
        (palm, -1, -mid, 0.0),  # palm: both ends and the middle
        (palm, 0, 0.0, 0.0),
        (palm, 1, mid, 0.0),
        (approach - PREGRASP_DISTANCE / 3, 0, 0.0, 0.0),  # the path swept from the pre-grasp
        (approach - 2 * PREGRASP_DISTANCE / 3, 0, 0.0, 0.0),
    ]
    if region == "body":
        # The palm housing (gsr.housing_region), where a neighbour beside the finger
        # plane touches it: the four corners of a cross-section 2 cm behind the palm face and
        # the middles of the top and bottom faces 6 cm behind it, each well inside the box.
        near, far = -FINGER_LENGTH - 0.02, -FINGER_LENGTH - 0.06
        y, z = 0.7 * PALM_HALF_Y, 0.7 * PALM_HALF_Z
        rows += [(near, 0, sy * y, sz * z) for sy in (-1, 1) for sz in (-1, 1)]
        rows += [(far, 0, 0.0, sz * z) for sz in (-1, 1)]
    return rows


def num_keypoints(region: str = "gsr") -> int:
    """Keypoints of ``z(G)`` for NCD trained on collision ``region`` (``"gsr"`` or ``"body"``)."""
    return len(_keypoint_table(region)) + 1  # + the centre


#: Keypoints of the paper's GSR.
NUM_KEYPOINTS = num_keypoints("gsr")


def gsr_keypoints(grasps: torch.Tensor, region: str = "gsr") -> torch.Tensor:
    """World positions ``(M, K, 3)`` of the keypoints of ``(M, 9)`` grasps.

    The centre, then the fingertips, finger middles and roots (left, right, on the finger's
    mid-plane), three palm points and two points of the approach path; for ``region="body"``
    also six points of the palm housing. Differentiable in G.
    """
    x, v, phi, w, d = grasps[:, 0:3], grasps[:, 3:6], grasps[:, 6], grasps[:, 7], grasps[:, 8]
    rot = rotations_torch(v, phi)  # (M, 3, 3), columns: approach, closing, normal
    table = torch.tensor(_keypoint_table(region), dtype=grasps.dtype, device=grasps.device)
    gx = d[:, None] + table[None, :, 0]
    gy = table[None, :, 1] * (w[:, None] / 2) + table[None, :, 2]
    gz = table[None, :, 3].expand_as(gx)
    local = torch.stack([gx, gy, gz], dim=-1)  # (M, K - 1, 3)
    local = torch.cat([torch.zeros_like(local[:, :1]), local], dim=1)  # + the centre
    return x[:, None, :] + torch.einsum("mij,mkj->mki", rot, local)


def observed_evidence(
    cloud: PointIndex, grasps: torch.Tensor, grows: tuple[float, ...]
) -> torch.Tensor:
    """``(M, 2 len(grows))`` float32: per growth ``g_k`` [m] (< 0: shrunk), ``log(1 + n_k)``
    and ``log(1 + c_k)``, ``n_k`` the points of ``cloud`` in each grasp's GSR grown by ``g_k``
    on every face and ``c_k`` those in its closing region (exact counts of all growths in one
    pass, :func:`~ncd_bench.collision.gsr_counts_grown`)."""
    batch = GraspBatch.from_array(grasps.detach().cpu().double().numpy())
    c = gsr_counts_grown(cloud, batch, grows, ROBOTIQ_2F85)
    counts = np.stack([c.collisions, c.closing], axis=2).reshape(len(batch), -1)  # n_0, c_0, ...
    out = torch.from_numpy(np.log1p(counts).astype(np.float32))
    return out.to(grasps.device)


class NeuralCollisionDetector(nn.Module):
    """``f(z, G)``: collision-free probability of grasps in a scene (module docstring).

    Args:
        grid: The backbone's grid (normalizes ``x`` and reads the fields).
        field_channels: Channels of the fine + coarse fields (``z`` per keypoint).
        num_frequencies: Positional-encoding frequencies (the paper's 8).
        hidden: Hidden layer sizes (the paper's ``(360, 512, 512, 256)``).
        region: The collision region it is trained on (:data:`~ncd_bench.gsr.CollisionRegion`):
            ``"body"`` adds keypoints in the palm housing.
        evidence_grows: GSR growths [m] of the observed-cloud evidence (module docstring; empty:
            none, the paper's NCD). Its inputs come last.
    """

    def __init__(
        self,
        grid: GridSpec,
        field_channels: int,
        num_frequencies: int = 8,
        hidden: tuple[int, ...] = (360, 512, 512, 256),
        region: str = "gsr",
        evidence_grows: tuple[float, ...] = (),
    ) -> None:
        super().__init__()
        self.grid = grid
        self.num_frequencies = num_frequencies
        self.region = region
        self.evidence_grows = tuple(evidence_grows)
        enc = 7 * (1 + 2 * num_frequencies)  # x (3), v (3), phi (1)
        evidence = 2 * len(self.evidence_grows)  # GSR and closing-region counts per growth
        self.input_dim = enc + 2 + num_keypoints(region) * field_channels + evidence
        layers: list[nn.Module] = []
        width = self.input_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU(inplace=True)]
            width = h
        layers.append(nn.Linear(width, 1))
        self.mlp = nn.Sequential(*layers)

    def encode_grasps(self, grasps: torch.Tensor) -> torch.Tensor:
        """The grasp part of the input: ``gamma(x, v, phi)``, ``w``, ``d`` (normalized)."""
        x = self.grid.normalized(grasps[:, 0:3])
        v = grasps[:, 3:6]
        # phi and phi + pi give the same gripper volume: encode phi mod pi, in [-1, 1).
        phi = torch.remainder(grasps[:, 6:7], math.pi) / math.pi * 2 - 1
        w = grasps[:, 7:8] / MAX_WIDTH
        d = grasps[:, 8:9] / DEPTH_RANGE[1]
        return torch.cat(
            [positional_encoding(torch.cat([x, v, phi], 1), self.num_frequencies), w, d], dim=1
        )

    def latent(self, fields: tuple[torch.Tensor, ...], grasps: torch.Tensor) -> torch.Tensor:
        """``z(G)``: the feature fields read at the grasps' keypoints, ``(M, K * C)``."""
        keys = gsr_keypoints(grasps, self.region)
        feats = [sample_field(f, keys, self.grid) for f in fields]
        return torch.cat(feats, dim=-1).flatten(1)

    def forward(
        self,
        fields: tuple[torch.Tensor, ...],
        grasps: torch.Tensor,
        cloud: PointIndex | None = None,
    ) -> torch.Tensor:
        """Collision-free **logits** ``(M,)`` of ``(M, 9)`` grasps; ``f = sigmoid(logit)``.

        ``cloud``: the observed (fused) cloud, required when the detector reads evidence.
        """
        if grasps.ndim != 2 or grasps.shape[1] != GRASP_ARRAY_LEN:
            raise ValueError(f"grasps must be (M, {GRASP_ARRAY_LEN}), got {tuple(grasps.shape)}")
        if self.evidence_grows and cloud is None:
            raise ValueError("this NCD reads observed-cloud evidence: pass cloud (a PointIndex)")
        if grasps.shape[0] == 0:
            return grasps.new_zeros((0,))
        parts = [self.encode_grasps(grasps), self.latent(fields, grasps)]
        if self.evidence_grows:
            assert cloud is not None
            parts.append(observed_evidence(cloud, grasps, self.evidence_grows).to(grasps.dtype))
        return self.mlp(torch.cat(parts, dim=1)).squeeze(-1).float()
