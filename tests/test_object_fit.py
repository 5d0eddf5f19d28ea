"""Which objects fit the gripper: single-object drops lifted by physics, resumable, checked input."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from ncd_bench.assets.procedural import procedural_names
from ncd_bench.config import load_task
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.object_fit import SEED_BASE, measure_object_fit, single_object_task
from ncd_bench.runner import SceneJob, run_scene
from ncd_bench.scene import generate_scene


def test_single_object_task_has_one_named_object_and_its_own_seeds() -> None:
    task = single_object_task(load_task("real_robot_table"), "block_wood", drops=4, attempts=2)
    assert task.objects.names == ("block_wood",)
    assert task.objects.count == 1 and task.objects.novel == ()
    assert (task.protocol.scenes, task.protocol.attempts_per_scene) == (4, 2)
    assert task.protocol.seed == SEED_BASE


def _fit_block(out: Path, attempts: int = 2) -> dict:
    """One drop of block_wood, label-oracle only (the default)."""
    return measure_object_fit(
        "real_robot_table", out, names=["block_wood"], drops=1, attempts=attempts, progress=False
    )


def test_a_block_fits_and_is_measured_resumably(tmp_path: Path) -> None:
    result = _fit_block(tmp_path)
    assert result["objects"]["block_wood"]["lifted"] == 1
    assert result["objects"]["block_wood"]["lifted_by"] == {"label-oracle": 1}
    assert result["fit"] == ["block_wood"] and result["unfit"] == []
    assert "| block_wood |" in (tmp_path / "object_fit.md").read_text()
    # Resume: every drop is on disk, so a second call runs nothing and gives the same result.
    lines = (tmp_path / "drops.jsonl").read_text().splitlines()
    assert _fit_block(tmp_path)["objects"] == json.loads(json.dumps(result["objects"]))
    assert (tmp_path / "drops.jsonl").read_text().splitlines() == lines


def test_drops_of_another_attempt_count_are_not_mixed_in(tmp_path: Path) -> None:
    _fit_block(tmp_path, attempts=1)
    with pytest.raises(NcdBenchError, match="another task or attempt count"):
        _fit_block(tmp_path, attempts=2)


def test_a_sugar_box_lying_flat_has_no_grasp_that_fits_the_stroke() -> None:
    # Drop 1 lands on its 89 x 175 mm face, 38 mm tall: wider than the 85 mm stroke from above,
    # and no finger gets below it; the label oracle (true meshes) finds no grasp. On its side
    # (drop 0) it is lifted.
    task = single_object_task(load_task("real_robot_table"), "box_sugar", drops=2, attempts=1)
    flat = generate_scene(task, task.protocol.seed + 1)
    pose = next(iter(flat.object_poses().values()))
    assert int(np.argmax(np.abs(pose[2, :3]))) == 1  # the box's 38 mm axis is vertical
    outcomes = [
        run_scene(SceneJob(task=task, policy="label-oracle", scene_index=i))[0]["outcome"]
        for i in (0, 1)
    ]
    assert outcomes == ["success", "no_grasp"]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"drops": 0}, "drops and attempts"),
        ({"min_rate": 1.5}, "min_rate"),
        ({"policies": ["nope"]}, "nope"),
        ({"names": ["no_such_object"]}, "no_such_object"),
    ],
)
def test_bad_input_is_a_clear_error(tmp_path: Path, kwargs: dict, message: str) -> None:
    with pytest.raises(NcdBenchError, match=message):
        measure_object_fit("real_robot_table", tmp_path, progress=False, **kwargs)


def test_benchmark_and_training_piles_share_placement_robot_and_camera() -> None:
    # The training scenes and the YCB variant must look like the benchmark's; only the object
    # pool differs, and the training piles keep the two placement checks that came after the
    # shipped weights' data off (they do not change a pile's look, only which piles are kept).
    bench, train = load_task("real_robot_table"), load_task("train_scenes")
    ycb = load_task("real_robot_table_ycb")
    checks_off = {"redraw_start_contacts": False, "settle_check_time": 0.0}
    assert train.placement == dataclasses.replace(bench.placement, **checks_off)
    for section in ("placement", "robot", "camera"):
        assert getattr(bench, section) == getattr(ycb, section), section
    for section in ("robot", "camera"):
        assert getattr(bench, section) == getattr(train, section), section
    assert bench.protocol == ycb.protocol
    assert ycb.objects.set == "ycb" and set(ycb.objects.novel) == set(ycb.objects.names or ())
    assert bench.objects.set == "procedural" and train.objects.names is None
    assert set(bench.objects.names or ()) < set(procedural_names())
    assert bench.objects.novel == train.objects.novel
