"""Scenes captured with the wrist camera, in folders (``ncd-bench scene``, ``ncd-bench scenes``).

:func:`capture_scene` generates one scene and writes ``scene.json`` and its observation
(``camera.json``, ``depth.npy``, ``depth.png``, ``rgb.png``, ``points.npy``) to a folder.
:func:`capture_scenes` does that for every scene of a task's protocol, scene ``i`` in
``OUT/scene_<i>/``, with an index ``OUT/scenes.jsonl`` (a line per scene as it is written) and
the task in ``OUT/task.json``. It resumes: scenes already in the index are skipped, so a cut-off
run goes on where it stopped; a folder holding another task's scenes is refused.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ncd_bench.assets import ObjectAsset
from ncd_bench.config import TaskConfig
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.runner import run_identity
from ncd_bench.scene import generate_scene, load_task_assets
from ncd_bench.wrist_camera import WristCamera

#: The files :func:`capture_scene` writes.
SCENE_FILES = ("scene.json", "camera.json", "depth.npy", "depth.png", "rgb.png", "points.npy")


def capture_scene(
    task: TaskConfig,
    seed: int,
    out: Path,
    backend: str = "auto",
    pool: Sequence[ObjectAsset] | None = None,
) -> dict[str, Any]:
    """Generate ``task``'s scene for ``seed``, capture it (rendering ``backend``) and write
    :data:`SCENE_FILES` to ``out``; returns what ``scenes.jsonl`` records of it (the seed, the
    objects, the point count, the times it took, the backend used)."""
    t0 = time.perf_counter()
    scene = generate_scene(task, seed, pool)
    t1 = time.perf_counter()
    with WristCamera(scene, backend=backend) as camera:
        obs = camera.capture(np.random.default_rng([seed, 1]))
        render_backend = camera.renderer.backend
    t2 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    scene.save_json(out / "scene.json")
    obs.save(out)
    return {
        "seed": seed,
        "objects": [o.name for o in scene.objects],
        "object_set": scene.objects[0].object_set,
        "points": len(obs.cloud),
        "scene_s": t1 - t0,
        "capture_s": t2 - t1,
        "render_backend": render_backend,
    }


@dataclass(frozen=True)
class CapturedScenes:
    """What :func:`capture_scenes` did: ``scenes`` of the task are in ``out``, ``captured`` of
    them by this call (the others were there already)."""

    task: str
    object_set: str
    scenes: int
    captured: int
    out: Path


def capture_scenes(
    task: TaskConfig,
    out: Path,
    scenes: int | None = None,
    backend: str = "auto",
    progress: bool = False,
) -> CapturedScenes:
    """Capture the first ``scenes`` scenes of ``task``'s protocol (default
    ``protocol.scenes``; scene ``i`` has the seed ``protocol.scene_seed(i)``) into ``out``,
    resuming what is there.

    Raises:
        NcdBenchError: ``out`` holds scenes of another task config (``task.json`` differs: the
            task with ``auto`` resolved, without its description and scene count, so more scenes
            extend a folder).
    """
    from tqdm import tqdm

    n = scenes if scenes is not None else task.protocol.scenes
    pool = load_task_assets(task, progress=progress)
    index_path, task_path = out / "scenes.jsonl", out / "task.json"
    out.mkdir(parents=True, exist_ok=True)
    identity = run_identity(task, pool[0].object_set)
    done = set()
    if index_path.exists():  # resume: skip scenes already written, of this task only
        if task_path.is_file() and json.loads(task_path.read_text()) != identity:
            raise NcdBenchError(
                f"{out} holds scenes of another task config ({task_path}); use another folder"
            )
        done = {json.loads(line)["seed"] for line in index_path.read_text().splitlines() if line}
    task_path.write_text(json.dumps(identity, indent=1))
    captured = 0
    with index_path.open("a") as index:
        for i in tqdm(range(n), desc=f"{task.name} scenes", disable=not progress):
            seed = task.protocol.scene_seed(i)
            if seed in done:
                continue
            info = capture_scene(task, seed, out / f"scene_{i:03d}", backend, pool)
            index.write(json.dumps(info) + "\n")
            index.flush()
            captured += 1
    return CapturedScenes(task.name, pool[0].object_set, n, captured, out)
