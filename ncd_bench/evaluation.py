"""AP_mu in simulation: the GraspNet-1Billion protocol on our scenes (paper Table I).

For each scene of a task: capture the fused observation, let the policy rank its grasps, keep the
top k after NMS (3 cm / 30 deg), and score each kept grasp analytically against the ground-truth
meshes (:func:`ncd_bench.labels.evaluate_grasps`: force closure at friction mu, collision with the
whole scene, empty). Precision@k averaged over k = 1..k and mu in {0.2, ..., 1.2} gives AP; also
AP_0.8 and AP_0.4. ``k`` is the paper's ``N_objects x 5`` and GraspNet's 50, both reported.
Splits (``seen`` / ``novel``, from the task's ``objects.novel``) rank only the grasps that land on
objects of that split, to a depth scaled to the split's objects in the scene
(:func:`split_depth`), so that a split's AP is the AP the scene would get if it held only those
objects (GraspNet's splits are whole scenes of one split; ours mix them).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ncd_bench import metrics
from ncd_bench.config import TaskConfig, load_task
from ncd_bench.label_config import LabelConfig
from ncd_bench.labels import evaluate_grasps
from ncd_bench.policy_api import is_privileged, make_policy, plan_context
from ncd_bench.scene import generate_scene, load_task_assets, resolve_object_set
from ncd_bench.wrist_camera import WristCamera

K_MODES = ("paper", "graspnet")


def split_depth(n_split_objects: int, n_objects: int, mode: str) -> int:
    """Ranking depth for the grasps on ``n_split_objects`` of a scene's ``n_objects``.

    The paper's ``5 x N_objects`` counts the split's objects; GraspNet's fixed 50 is scaled by
    the split's share of the objects (at least 1). Why: with the whole scene's depth, a split of
    one object in five was asked for 25 grasps after NMS on that one object, more than NMS
    leaves on it, so its AP counted grasps that could not exist as misses (novel AP 13-22 for
    every method, the exact-check baseline included, before this depth).
    """
    if not 1 <= n_split_objects <= n_objects:
        raise ValueError(f"a split has 1..{n_objects} objects of the scene, got {n_split_objects}")
    if mode == "paper":
        return metrics.k_for(n_split_objects, "paper")
    return max(1, round(metrics.k_for(n_objects, mode) * n_split_objects / n_objects))


def _scene_ap(
    grasps, geometry, names, task: TaskConfig, cfg: LabelConfig
) -> dict[str, dict[str, metrics.APResult]]:
    """``{k_mode: {split: APResult}}`` for one scene's ranked grasps."""
    split_of = [task.objects.split_of(n) for n in names]
    splits = ["all", *sorted(set(split_of))] if len(set(split_of)) > 1 else sorted(set(split_of))
    # NMS over everything, best first, and the labels of the kept grasps: once per scene, the
    # same for every split and depth (no prediction: nothing to rank, AP 0)
    ranked = metrics.rank_for_ap(grasps, max(len(grasps), 1))
    ev = evaluate_grasps(ranked, geometry, cfg) if len(ranked) else None
    out: dict[str, dict[str, metrics.APResult]] = {}
    for mode in K_MODES:
        per_split: dict[str, metrics.APResult] = {}
        for split in splits:
            n_split = len(names) if split == "all" else split_of.count(split)
            k = split_depth(n_split, len(names), mode)
            if ev is not None:
                on_split = np.array(
                    [split == "all" or (i >= 0 and split_of[i] == split) for i in ev.object_ids],
                    dtype=bool,
                )
                keep = np.flatnonzero(on_split)[:k]
                success = metrics.success_from_friction(
                    ev.mu[keep], collided=ev.collision[keep] | ev.empty[keep]
                )
            else:
                success = np.zeros((len(metrics.FRICTION_COEFFICIENTS), 0), dtype=bool)
            per_split[split] = metrics.evaluate_ap(success, k)
        out[mode] = per_split
    return out


def evaluate_ap_task(
    task: TaskConfig | str,
    policies: Sequence[str],
    out: Path,
    scenes: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """AP_mu of every policy over the task's scenes; writes ``ap.json`` and ``ap.md``."""
    from tqdm import tqdm

    task = load_task(task) if isinstance(task, str) else task
    n_scenes = scenes if scenes is not None else task.protocol.scenes
    pool = load_task_assets(task, progress=progress)
    cfg = LabelConfig()
    results: dict[str, dict[str, dict[str, list[metrics.APResult]]]] = {}
    privileged: set[str] = set()
    for name in policies:
        policy = make_policy(name)
        if is_privileged(policy):
            privileged.add(name)
        per_mode: dict[str, dict[str, list[metrics.APResult]]] = {m: {} for m in K_MODES}
        for i in tqdm(range(n_scenes), desc=f"AP {name}", disable=not progress):
            seed = task.protocol.scene_seed(i)
            scene = generate_scene(task, seed, pool)
            with WristCamera(scene, rgb=False) as camera:
                obs = camera.capture(np.random.default_rng([seed, 0, 0]))
            grasps = policy.plan(
                obs, plan_context(policy, scene, np.random.default_rng([seed, 0, 1]))
            )
            geometry = scene.geometry()
            names = [o.name for o in scene.objects]
            for mode, per_split in _scene_ap(grasps, geometry, names, task, cfg).items():
                for split, res in per_split.items():
                    per_mode[mode].setdefault(split, []).append(res)
        results[name] = per_mode
    summary = {
        name: {
            mode: {
                split: metrics.aggregate_ap(rs, split)[split].to_dict()
                for split, rs in per_split.items()
            }
            for mode, per_split in per_mode.items()
        }
        for name, per_mode in results.items()
    }
    report = {
        "task": task.name,
        "object_set": resolve_object_set(task),
        "scenes": n_scenes,
        "novel_objects": list(task.objects.novel),
        "k": {"paper": "5 x objects per scene", "graspnet": 50},
        # the policies handed the simulated scene (ground truth), marked in ap.md
        "privileged": sorted(privileged),
        "policies": summary,
    }
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "ap.json").write_text(json.dumps(report, indent=2))
    lines = [f"# AP_mu on {task.name} ({report['object_set']} objects, {n_scenes} scenes)", ""]
    for mode in K_MODES:
        rows = {
            metrics.method_label(name, name in privileged): {
                split: metrics.aggregate_ap(rs, split)[split]
                for split, rs in per_mode[mode].items()
            }
            for name, per_mode in results.items()
        }
        k_text = "k = 5 x objects (the paper's variant)" if mode == "paper" else "k = 50 (GraspNet)"
        lines += [f"## {k_text}", "", metrics.ap_table_markdown(rows), ""]
    if privileged:
        lines += [metrics.PRIVILEGED_NOTE, ""]
    (out / "ap.md").write_text("\n".join(lines))
    return report
