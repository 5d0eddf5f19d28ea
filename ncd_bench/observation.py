"""What a policy sees: the captured depth views, the cameras and the fused cloud.

:class:`Observation` is the input of every policy (:mod:`ncd_bench.policy_api`); the simulated
wrist camera makes one (:class:`ncd_bench.wrist_camera.WristCamera`), a remote detector rebuilds one
from a request (:mod:`ncd_bench.remote`). It is plain data and imports no MuJoCo.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import imageio.v3 as iio
import numpy as np

from ncd_bench.camera_model import CameraIntrinsics, colorize_depth
from ncd_bench.fusion import PointCloud

__all__ = ["Observation", "View", "off_table_indices"]


@dataclass(frozen=True)
class View:
    """One captured view: z-depth [m] (0 = no return), RGB, camera pose, arm configuration."""

    depth: np.ndarray  # (H, W) float32
    rgb: np.ndarray | None  # (H, W, 3) uint8
    T_world_camera: np.ndarray  # (4, 4), OpenCV convention (z forward, y down)
    arm_q: np.ndarray  # (6,)


@dataclass(frozen=True)
class Observation:
    """What a policy sees: the depth views, the cameras, and the fused cloud with normals."""

    views: tuple[View, ...]
    intrinsics: CameraIntrinsics
    cloud: PointCloud

    def camera_dict(self) -> dict[str, Any]:
        """The content of ``camera.json``: intrinsics and per-view extrinsics."""
        return {
            "intrinsics": self.intrinsics.to_dict(),
            "convention": "T_world_camera, OpenCV camera frame (x right, y down, z forward)",
            "views": [
                {"T_world_camera": v.T_world_camera.tolist(), "arm_q": v.arm_q.tolist()}
                for v in self.views
            ],
        }

    def save(self, out_dir: Path) -> None:
        """Write ``camera.json``, ``depth.npy`` (V, H, W), ``depth.png``, ``rgb.png``,
        ``points.npy`` and ``normals.npy`` to ``out_dir``."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "camera.json").write_text(json.dumps(self.camera_dict(), indent=2))
        depths = np.stack([v.depth for v in self.views]).astype(np.float32)
        np.save(out / "depth.npy", depths)
        iio.imwrite(out / "depth.png", _tile([colorize_depth(d, self.intrinsics) for d in depths]))
        if all(v.rgb is not None for v in self.views):
            iio.imwrite(out / "rgb.png", _tile([v.rgb for v in self.views]))  # type: ignore[misc]
        np.save(out / "points.npy", self.cloud.points.astype(np.float32))
        np.save(out / "normals.npy", self.cloud.normals.astype(np.float32))


def off_table_indices(
    observation: Observation, table_z: float, clearance: float = 0.005
) -> np.ndarray:
    """Indices of cloud points that are not the table top."""
    pts, nrm = observation.cloud.points, observation.cloud.normals
    table = (pts[:, 2] < table_z + clearance) & (nrm[:, 2] > 0.8)
    return np.nonzero(~table & (pts[:, 2] > table_z + 0.002))[0]


def _tile(images: list[np.ndarray]) -> np.ndarray:
    """Images side by side in rows of at most 2."""
    cols = min(2, len(images))
    rows = math.ceil(len(images) / cols)
    h, w = images[0].shape[:2]
    grid = np.zeros((rows * h, cols * w, 3), dtype=np.uint8)
    for i, img in enumerate(images):
        r, c = divmod(i, cols)
        grid[r * h : (r + 1) * h, c * w : (c + 1) * w] = img
    return grid
