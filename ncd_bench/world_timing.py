"""Figures of the simulated world (printed by ``ncd-bench time-world`` and ``bench/bench_world.py``).

Goals (issue 2): scene generation + settling <= 1 s wall median; one 640x480 depth render
<= 25 ms; capture + fusion of all views <= 1 s; and the asset import time, first (cold cache)
against cached. Medians over repeated runs, because the machine is shared and noisy.
"""

from __future__ import annotations

import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ncd_bench import assets as asset_lib
from ncd_bench.config import load_task
from ncd_bench.robot import WRIST_CAMERA_NAME
from ncd_bench.scene import generate_scene, load_task_assets
from ncd_bench.wrist_camera import WristCamera

#: Where the third-party YCB folder sits beside a checkout (used only when present).
SHARED_YCB = Path(__file__).resolve().parents[2] / "shared" / "assets" / "ycb"


def _median_ms(samples: list[float]) -> float:
    return 1000.0 * statistics.median(samples)


def _import_times(ycb_dir: Path | None) -> dict[str, Any]:
    """Cold and warm import times in a throw-away cache."""
    out: dict[str, Any] = {}
    old = os.environ.get("NCD_BENCH_CACHE")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["NCD_BENCH_CACHE"] = tmp
        try:
            t0 = time.perf_counter()
            objs = asset_lib.load_object_set(
                "procedural", workers=os.cpu_count() or 1, progress=False
            )
            t1 = time.perf_counter()
            asset_lib.load_object_set("procedural", progress=False)
            t2 = time.perf_counter()
            out["procedural"] = {"objects": len(objs), "cold_s": t1 - t0, "cached_s": t2 - t1}
            if ycb_dir is not None and ycb_dir.is_dir():
                ids = ["005_tomato_soup_can", "011_banana", "025_mug"]
                t0 = time.perf_counter()
                asset_lib.import_ycb(ycb_dir, ids, workers=os.cpu_count() or 1, progress=False)
                t1 = time.perf_counter()
                asset_lib.import_ycb(ycb_dir, ids, progress=False)
                t2 = time.perf_counter()
                out["ycb_3_objects"] = {"objects": 3, "cold_s": t1 - t0, "cached_s": t2 - t1}
        finally:
            if old is None:
                os.environ.pop("NCD_BENCH_CACHE", None)
            else:
                os.environ["NCD_BENCH_CACHE"] = old
    return out


def run_world_timing(
    task_name: str = "real_robot_table", n_scenes: int = 5, out: Path | None = None
) -> dict:
    """Measure and print the world's figures as a Markdown table; optionally save JSON."""
    task = load_task(task_name)
    pool = load_task_assets(task, progress=True)
    scene_s, render_s, capture_s, points = [], [], [], []
    backend = "?"
    for i in range(n_scenes):
        seed = task.protocol.scene_seed(i)
        t0 = time.perf_counter()
        scene = generate_scene(task, seed, pool)
        scene_s.append(time.perf_counter() - t0)
        with WristCamera(scene, rgb=False) as camera:
            backend = camera.renderer.backend
            camera.renderer.render_depth(scene.data, WRIST_CAMERA_NAME)  # warm-up
            for _ in range(5):
                t0 = time.perf_counter()
                camera.renderer.render_depth(scene.data, WRIST_CAMERA_NAME)
                render_s.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            obs = camera.capture(np.random.default_rng(seed))
            capture_s.append(time.perf_counter() - t0)
            points.append(len(obs.cloud))
    imports = _import_times(SHARED_YCB)
    figures = {
        "task": task.name,
        "object_set": pool[0].object_set,
        "scenes": n_scenes,
        "render_backend": backend,
        "views": task.camera.views,
        "fusion": task.camera.fusion,
        "scene_generation_median_s": statistics.median(scene_s),
        "depth_render_640x480_median_ms": _median_ms(render_s),
        "capture_and_fusion_median_s": statistics.median(capture_s),
        "fused_points_median": int(statistics.median(points)),
        "asset_import": imports,
        "cpu_count": os.cpu_count(),
    }
    rows = [
        (
            "scene generation + settling (median)",
            f"{figures['scene_generation_median_s']:.2f} s",
            "<= 1 s",
        ),
        (
            "one 640x480 depth render (median)",
            f"{figures['depth_render_640x480_median_ms']:.1f} ms",
            "<= 25 ms",
        ),
        (
            f"capture + fusion of {task.camera.views} views (median)",
            f"{figures['capture_and_fusion_median_s']:.2f} s",
            "<= 1 s",
        ),
    ]
    for name, t in imports.items():
        rows.append(
            (f"asset import {name}, first run ({t['objects']} objects)", f"{t['cold_s']:.1f} s", "")
        )
        rows.append((f"asset import {name}, cached", f"{t['cached_s']:.2f} s", ""))
    print(
        f"\nWorld figures: task {task.name}, {pool[0].object_set} objects, {n_scenes} scenes, "
        f"render backend {backend}, {os.cpu_count()} cores\n"
    )
    print("| figure | measured | goal |\n|---|---|---|")
    for row in rows:
        print(f"| {row[0]} | {row[1]} | {row[2]} |")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "figures.json").write_text(json.dumps(figures, indent=2))
    return figures
