"""AP_mu evaluation and the label-oracle policy on small tasks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ncd_bench.config import load_task
from ncd_bench.evaluation import evaluate_ap_task
from ncd_bench.labels import evaluate_grasps
from ncd_bench.policies import make_policy, plan_context
from ncd_bench.scene import generate_scene
from ncd_bench.wrist_camera import WristCamera


def test_eval_ap_writes_the_table_and_scores_in_range(tmp_path: Path) -> None:
    task = load_task("smoke")
    task = task.replace(
        objects=type(task.objects)(set="procedural", count=3, novel=("ball_small", "mug"))
    )
    report = evaluate_ap_task(task, ["antipodal", "random"], tmp_path, scenes=1, progress=False)
    assert (tmp_path / "ap.md").read_text().startswith("# AP_mu")
    saved = json.loads((tmp_path / "ap.json").read_text())
    assert saved["policies"].keys() == {"antipodal", "random"}
    assert saved["privileged"] == [] and "(privileged)" not in (tmp_path / "ap.md").read_text()
    for per_mode in report["policies"].values():
        for per_split in per_mode.values():
            for res in per_split.values():
                assert 0.0 <= res["ap"] <= 1.0
    # The classical baseline beats random grasps.
    a = report["policies"]["antipodal"]["paper"]
    r = report["policies"]["random"]["paper"]
    split = next(iter(a))
    assert a[split]["ap"] >= r[split]["ap"]


def test_oracle_grasps_are_ground_truth_good() -> None:
    task = load_task("smoke")
    scene = generate_scene(task, 0)
    with WristCamera(scene, rgb=False) as camera:
        obs = camera.capture(np.random.default_rng(0))
    oracle = make_policy("label-oracle")
    # the context the runners build: the oracle, privileged, is handed the scene
    grasps = oracle.plan(obs, plan_context(oracle, scene, np.random.default_rng(1)))
    assert len(grasps) >= 20
    # What it claims: every grasp it returns is label-good on the true geometry, scored anew
    # here: force closure at mu <= mu_max (0.6), not empty, and free by the exact check.
    geometry = scene.geometry()
    truth = evaluate_grasps(grasps, geometry)
    assert oracle.mu_max == 0.6
    assert truth.force_closure_at(oracle.mu_max).all(), truth.mu
    assert not truth.empty.any()
    assert not geometry.collides(grasps).any()
    # ranked best first: the lowest friction needed, then the most vertical approach
    assert np.all(np.diff(grasps.scores) <= 0)
    vertical = -grasps.approaches[:, 2]
    np.testing.assert_allclose(grasps.scores, 1.1 - truth.mu + 0.2 * vertical, atol=1e-5)


def test_a_scene_without_predictions_scores_zero() -> None:
    from ncd_bench.config import load_task
    from ncd_bench.evaluation import _scene_ap
    from ncd_bench.grasp import GraspBatch
    from ncd_bench.label_config import LabelConfig
    from ncd_bench.scene import generate_scene

    task = load_task("smoke")
    scene = generate_scene(task, 0)
    names = [o.name for o in scene.objects]
    empty = GraspBatch.from_array(np.zeros((0, 9)))
    out = _scene_ap(empty, scene.geometry(), names, task, LabelConfig())
    for per_split in out.values():
        for res in per_split.values():
            assert res.ap == 0.0


def test_split_depth_counts_the_split_objects() -> None:
    import pytest

    from ncd_bench.evaluation import split_depth

    assert split_depth(5, 5, "paper") == 25 and split_depth(1, 5, "paper") == 5
    assert split_depth(5, 5, "graspnet") == 50 and split_depth(1, 5, "graspnet") == 10
    with pytest.raises(ValueError, match="a split has"):
        split_depth(0, 5, "paper")


def test_a_split_of_one_object_is_not_asked_for_the_whole_scene_depth() -> None:
    # Five label-good grasps on every object (what 5 x N_objects asks for): each object's AP is
    # high, so the AP of a split holding one of them must be too. With the whole scene's depth
    # (15 here) a one-object split counted 10 grasps that were never asked of it as misses.
    from ncd_bench import metrics
    from ncd_bench.evaluation import _scene_ap
    from ncd_bench.label_config import LabelConfig

    task = load_task("smoke")
    scene = generate_scene(task, 0)
    names = [o.name for o in scene.objects]
    task = task.replace(objects=type(task.objects)(set="procedural", count=3, novel=(names[0],)))
    oracle = make_policy("label-oracle")
    with WristCamera(scene, rgb=False) as camera:
        obs = camera.capture(np.random.default_rng(0))
    grasps = oracle.plan(obs, plan_context(oracle, scene, np.random.default_rng(1)))
    grasps = metrics.rank_for_ap(grasps, len(grasps))
    on = evaluate_grasps(grasps, scene.geometry()).object_ids
    grasps = grasps[np.concatenate([np.flatnonzero(on == i)[:5] for i in range(len(names))])]
    out = _scene_ap(grasps, scene.geometry(), names, task, LabelConfig())["paper"]
    assert set(out) == {"all", "seen", "novel"}
    assert out["all"].k_max == 5 * len(names) and out["novel"].k_max == 5
    assert out["novel"].ap >= 0.8 and out["seen"].ap >= 0.8, (out["novel"].ap, out["seen"].ap)
