"""The point-cloud backbone: a dense voxel 3D U-Net in plain PyTorch.

The paper uses a sparse ResUNet18 (MinkowskiEngine), which does not install on a CPU-only
machine. We keep its role (per-point features with a large receptive field, and a scene feature
field the NCD reads) with a small **dense** 3D U-Net over a fixed workspace grid:

* the cloud is scattered into a ``48 x 48 x 32`` grid of 1 cm voxels (the task's workspace plus a
  margin, :class:`GridSpec`), eight channels per voxel: occupancy, the mean offset of the points
  from the voxel centre (sub-voxel position), their mean outward normal, and the height;
* a 1 cm stem, then encoder levels at 2, 4 and 8 cm and a decoder back to 2 cm (skip
  connections, GroupNorm, ReLU). The outputs are two feature fields: ``fine`` (the 1 cm stem,
  16 channels) and ``coarse`` (the 2 cm decoder, 32 channels, receptive field ~0.3 m);
* a field is read anywhere by trilinear interpolation (:func:`sample_field`), so per-point
  features and the NCD's latent ``z`` at any point of a grasp come from the same fields.

A dense grid this size costs about 2 GMAC per scene, tens of milliseconds on two CPU cores, and
needs no compiled extension; the workspace is small and fixed, so the grid's sparsity matters
little. Points outside the grid are ignored by the backbone (their features read as zero).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["GridSpec", "VoxelUNet", "sample_field", "voxelize"]

#: Channels of a voxel's input feature (occupancy, offset 3, normal 3, height).
INPUT_CHANNELS = 8


@dataclass(frozen=True)
class GridSpec:
    """The workspace voxel grid.

    Attributes:
        origin: World position of the grid's lower corner [m] (table top at z = 0).
        voxel: Edge of a voxel [m].
        shape: Voxels along x, y, z (x and y divisible by 8, z by 8: three stride-2 levels).
    """

    origin: tuple[float, float, float] = (-0.24, -0.24, -0.02)
    voxel: float = 0.01
    shape: tuple[int, int, int] = (48, 48, 32)

    def __post_init__(self) -> None:
        if self.voxel <= 0:
            raise ValueError(f"GridSpec.voxel must be > 0, got {self.voxel}")
        if any(s <= 0 or s % 8 for s in self.shape):
            raise ValueError(f"GridSpec.shape must be positive multiples of 8, got {self.shape}")

    @property
    def extent(self) -> tuple[float, float, float]:
        """Size of the grid along x, y, z [m]."""
        return tuple(s * self.voxel for s in self.shape)  # type: ignore[return-value]

    def normalized(self, points: torch.Tensor) -> torch.Tensor:
        """Points ``(..., 3)`` in the grid's ``[-1, 1]^3`` frame (edges of the outer voxels)."""
        origin = points.new_tensor(self.origin)
        extent = points.new_tensor(self.extent)
        return 2.0 * (points - origin) / extent - 1.0


def voxelize(points: torch.Tensor, normals: torch.Tensor, grid: GridSpec) -> torch.Tensor:
    """Scatter a cloud into the grid: ``(1, INPUT_CHANNELS, X, Y, Z)`` input features.

    Args:
        points: ``(N, 3)`` world points [m].
        normals: ``(N, 3)`` outward unit normals.
        grid: the grid.
    """
    sx, sy, sz = grid.shape
    rel = (points - points.new_tensor(grid.origin)) / grid.voxel
    cell = torch.floor(rel).long()
    inside = ((cell >= 0) & (cell < cell.new_tensor(grid.shape))).all(dim=1)
    cell, rel, nrm = cell[inside], rel[inside], normals[inside]
    flat = (cell[:, 0] * sy + cell[:, 1]) * sz + cell[:, 2]
    n_cells = sx * sy * sz
    offset = rel - cell.to(rel.dtype) - 0.5  # in [-0.5, 0.5)
    feats = torch.cat([torch.ones_like(offset[:, :1]), offset, nrm], dim=1)
    acc = feats.new_zeros((n_cells, feats.shape[1]))
    acc.index_add_(0, flat, feats)
    count = acc[:, :1]
    mean = acc[:, 1:] / count.clamp(min=1.0)
    occupied = (count > 0).to(feats.dtype)
    height = (torch.arange(sz, dtype=feats.dtype) + 0.5) / sz
    height = height.repeat(sx * sy)[:, None] * occupied
    vox = torch.cat([occupied, mean, height], dim=1)  # (cells, 8)
    return vox.T.reshape(1, INPUT_CHANNELS, sx, sy, sz)


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` that calls oneDNN directly on CPU.

    PyTorch's CPU dispatch picks its slow reference kernel (``slow_conv3d``) for many 3D shapes
    (e.g. equal input and output channels): 3-15x slower than oneDNN here, which it does use
    for other shapes. Same weights and results (to float round-off), autograd included.
    """

    def _conv_forward(
        self, input: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None
    ) -> torch.Tensor:
        if (
            input.is_cuda
            or not torch.backends.mkldnn.is_available()
            or self.padding_mode != "zeros"
        ):
            return super()._conv_forward(input, weight, bias)
        x = input.contiguous(memory_format=torch.channels_last_3d)
        return torch.ops.aten.mkldnn_convolution(
            x, weight, bias, list(self.padding), list(self.stride), list(self.dilation), self.groups
        )


def _block(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    groups = 4 if c_out % 4 == 0 else 1
    return nn.Sequential(
        Conv3d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        nn.GroupNorm(groups, c_out),
        nn.ReLU(inplace=True),
    )


def _down(c_in: int, c_out: int) -> nn.Sequential:
    groups = 4 if c_out % 4 == 0 else 1
    return nn.Sequential(
        Conv3d(c_in, c_out, 2, stride=2, bias=False),
        nn.GroupNorm(groups, c_out),
        nn.ReLU(inplace=True),
    )


class VoxelUNet(nn.Module):
    """Dense 3D U-Net: voxel features -> ``fine`` (1 cm) and ``coarse`` (2 cm) feature fields.

    Args:
        fine_channels: Channels of the 1 cm stem (the ``fine`` field).
        channels: Channels of the 2, 4 and 8 cm levels.
        out_channels: Channels of the ``coarse`` field (the decoder output at 2 cm).
        light_decoder: Each decoder level first mixes the upsampled and the skip features down
            to its output channels with a 1x1x1 convolution, then runs its 3x3x3 block on those
            (instead of the 3x3x3 block over the concatenation): about 1.15 of the U-Net's 1.8 GMAC.
    """

    def __init__(
        self,
        fine_channels: int = 16,
        channels: tuple[int, int, int] = (32, 64, 96),
        out_channels: int = 32,
        light_decoder: bool = False,
    ) -> None:
        super().__init__()
        c1, c2, c3 = channels
        self.fine_channels = fine_channels
        self.out_channels = out_channels
        # Each level halves the resolution with a 2x2x2 stride-2 convolution (no overlap: an
        # eighth of a 3x3x3's work).
        # No normalization at 1 cm: GroupNorm over the largest tensor costs more than the
        # convolution there.
        self.stem = nn.Sequential(
            Conv3d(INPUT_CHANNELS, fine_channels, 3, padding=1), nn.ReLU(inplace=True)
        )
        self.down1 = nn.Sequential(_down(fine_channels, c1), _block(c1, c1))  # 2 cm
        self.down2 = nn.Sequential(_down(c1, c2), _block(c2, c2))  # 4 cm
        self.down3 = nn.Sequential(_down(c2, c3), _block(c3, c3))  # 8 cm
        if light_decoder:
            self.up2 = nn.Sequential(Conv3d(c3 + c2, c2, 1, bias=False), _block(c2, c2))
            self.up1 = nn.Sequential(
                Conv3d(c2 + c1, out_channels, 1, bias=False), _block(out_channels, out_channels)
            )
        else:
            self.up2 = _block(c3 + c2, c2)
            self.up1 = _block(c2 + c1, out_channels)

    def forward(self, voxels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, 8, X, Y, Z)`` -> ``fine (B, Cf, X, Y, Z)``, ``coarse (B, Co, X/2, Y/2, Z/2)``."""
        fine = self.stem(voxels)
        e1 = self.down1(fine)
        e2 = self.down2(e1)
        e3 = self.down3(e2)
        d2 = self.up2(torch.cat([F.interpolate(e3, size=e2.shape[2:], mode="nearest"), e2], 1))
        d1 = self.up1(torch.cat([F.interpolate(d2, size=e1.shape[2:], mode="nearest"), e1], 1))
        return fine, d1


def sample_field(field: torch.Tensor, points: torch.Tensor, grid: GridSpec) -> torch.Tensor:
    """Trilinear features of a ``(1, C, X, Y, Z)`` field at ``(..., 3)`` world points.

    Returns ``(..., C)``; zero outside the grid. Differentiable w.r.t. the field and the points.
    """
    shape = points.shape[:-1]
    q = grid.normalized(points.reshape(1, -1, 1, 1, 3).to(field.dtype))
    # grid_sample's last coordinate indexes the first spatial axis: (x, y, z) -> (z, y, x).
    out = F.grid_sample(field, q.flip(-1), mode="bilinear", align_corners=False)
    return out.reshape(field.shape[1], -1).T.reshape(*shape, field.shape[1])
