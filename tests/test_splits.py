"""Seed splits (protocol.split: dev / test) and per-object-split reporting of the benchmark."""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import pytest

from ncd_bench import datagen, object_fit
from ncd_bench.cli import main
from ncd_bench.config import TASKS_DIR, TEST_SEED_OFFSET, ProtocolConfig, TaskConfig, load_task
from ncd_bench.exceptions import ConfigError, NcdBenchError
from ncd_bench.executor import PHASES
from ncd_bench.metrics import wilson_interval
from ncd_bench.runner import REPORT_SPLITS, build_report, report_markdown, run_benchmark

SHIPPED = sorted(p.stem for p in TASKS_DIR.glob("*.yaml"))


def _results(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines() if line]


# --- seeds -----------------------------------------------------------------------------------


def test_dev_seeds_are_the_seeds_of_before_the_split() -> None:
    protocol = ProtocolConfig(seed=7)
    assert protocol.split == "dev"
    assert protocol.scene_seed(0) == 7
    assert [protocol.scene_seed(i) for i in range(5)] == [7, 8, 9, 10, 11]
    for name in SHIPPED:  # every shipped task benchmarks the dev split unless told otherwise
        assert load_task(name).protocol.split == "dev", name


def _seeds(protocol: ProtocolConfig) -> set[int]:
    return {protocol.scene_seed(i) for i in range(TEST_SEED_OFFSET)}


@pytest.mark.parametrize("name", SHIPPED)
def test_test_seeds_meet_no_dev_training_or_object_fit_seed(name: str) -> None:
    task = load_task(name)
    # the most scenes either split may hold
    dev = _seeds(replace(task.protocol, scenes=TEST_SEED_OFFSET))
    test = _seeds(replace(task.protocol, scenes=TEST_SEED_OFFSET, split="test"))
    assert len(test) == TEST_SEED_OFFSET and not dev & test
    assert min(test) == task.protocol.seed + TEST_SEED_OFFSET
    # datagen's training and held-out scenes and the object-fit drops all start above both
    held_out = [
        replace(task.protocol, seed=task.protocol.seed + s) for s in datagen.SPLITS.values()
    ]
    firsts = [datagen.scene_seed(task.replace(protocol=p), 0) for p in held_out]
    firsts.append(object_fit.SEED_BASE)
    assert max(dev | test) < min(firsts)


def test_a_split_holds_test_seed_offset_scenes() -> None:
    ProtocolConfig(scenes=TEST_SEED_OFFSET)
    with pytest.raises(ConfigError, match=rf"protocol\.scenes: must be <= {TEST_SEED_OFFSET}"):
        ProtocolConfig(scenes=TEST_SEED_OFFSET + 1)
    with pytest.raises(ConfigError, match="outside the dev split"):
        ProtocolConfig().scene_seed(TEST_SEED_OFFSET)
    with pytest.raises(ConfigError, match="outside the test split"):
        ProtocolConfig(split="test").scene_seed(-1)
    with pytest.raises(ConfigError, match="protocol.split: must be one of dev, test"):
        ProtocolConfig(split="tset")  # type: ignore[arg-type]


def test_a_scenes_override_cannot_reach_the_test_seeds(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="outside the dev split"):
        run_benchmark(
            "smoke", ["antipodal"], tmp_path / "run", scenes=TEST_SEED_OFFSET + 1, progress=False
        )
    assert not (tmp_path / "run").exists()  # refused before anything is written
    with pytest.raises(ConfigError, match="'tset' is not one of dev, test|must be one of dev"):
        run_benchmark("smoke", ["antipodal"], tmp_path / "run", split="tset", progress=False)


# --- a real run on the test split ------------------------------------------------------------


@pytest.fixture(scope="module")
def test_split_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("splits") / "test"
    argv = ["bench", "smoke", "--policy", "antipodal", "--out", str(out), "--scenes", "1"]
    assert main([*argv, "--split", "test"]) == 0
    return out


def test_split_test_runs_the_test_seeds_and_records_the_split(test_split_run: Path) -> None:
    task = load_task("smoke")
    records = _results(test_split_run)
    assert records and {r["seed"] for r in records} == {task.protocol.seed + TEST_SEED_OFFSET}
    manifest = json.loads((test_split_run / "run.json").read_text())
    assert manifest["task"]["protocol"]["split"] == "test"
    report = json.loads((test_split_run / "report.json").read_text())
    assert report["split"] == "test"
    assert (test_split_run / "report.md").read_text().splitlines()[0].endswith("(test split)")
    # smoke has no novel objects: every aimed attempt is seen
    per_split = report["policies"]["antipodal"]["per_split"]
    assert per_split["novel"]["attempts"] == 0
    assert sum(s["attempts"] for s in per_split.values()) == len(records)
    assert report["objects"]["novel"] == [] and len(report["objects"]["seen"]) >= 3


def test_resume_across_splits_is_refused(test_split_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    shutil.copytree(test_split_run, out)
    with pytest.raises(NcdBenchError, match=r"protocol\.split differ \(it holds test-split"):
        run_benchmark("smoke", ["antipodal"], out, resume=True, scenes=1, progress=False)
    # the same split resumes (nothing left to run)
    run_benchmark("smoke", ["antipodal"], out, resume=True, scenes=1, split="test", progress=False)


def test_a_run_json_of_before_the_split_is_refused(test_split_run: Path, tmp_path: Path) -> None:
    """0.1.0 read a run.json without ``protocol.split`` as a dev-seed run; such a file is of an
    older format now (its task identity left out later keys), and ``--resume`` refuses it."""
    out = tmp_path / "old"
    shutil.copytree(test_split_run, out)
    manifest = json.loads((out / "run.json").read_text())
    del manifest["task"]["protocol"]["split"]  # as written before protocol.split
    manifest["format"] = 2
    (out / "run.json").write_text(json.dumps(manifest))
    with pytest.raises(NcdBenchError, match=r"run\.json format 2, .* resumes format 3 only"):
        run_benchmark("smoke", ["antipodal"], out, resume=True, scenes=1, progress=False)
    # a run.json of this format without the key (edited by hand): another task, named
    manifest["format"] = 3
    (out / "run.json").write_text(json.dumps(manifest))
    with pytest.raises(NcdBenchError, match=r"protocol\.split differ\); use another --out"):
        run_benchmark("smoke", ["antipodal"], out, resume=True, scenes=1, progress=False)


# --- per-split reporting ---------------------------------------------------------------------


def _record(scene: int, attempt: int, **fields) -> dict:
    """An attempt record with the fields run_scene writes that the report reads."""
    base = {
        "task": "real_robot_table",
        "policy": "p",
        "scene": scene,
        "seed": scene,
        "attempt": attempt,
        "objects_in_scene": 5,
        "outcome": "success",
        "success": True,
        "collided": False,
        "collisions": 0,
        "gsr_collision": False,
        "grasped_name": None,
        "target_name": None,
        "plan_s": 0.1,
        "duration_s": 1.0,
    }
    return {**base, **fields}


# mug and can_tuna are novel in real_robot_table, banana and cup seen
SYNTHETIC = [
    _record(0, 0, target_name="mug", grasped_name="mug"),
    _record(
        0,
        1,
        target_name="mug",
        outcome="empty",
        success=False,
        collided=True,
        collisions=2,
        gsr_collision=True,
    ),
    _record(0, 2, target_name="banana", grasped_name="banana", gsr_collision=True),
    _record(
        0, 3, target_name="banana", outcome="slipped", success=False, collided=True, collisions=1
    ),
    # aimed at the cup, lifted the banana: a seen attempt, not a success of the cup
    _record(0, 4, target_name="cup", grasped_name="banana"),
    _record(1, 0, target_name="can_tuna", outcome="empty", success=False),
    # nothing executed: no target, counted in the totals only
    _record(1, 1, target_name=None, outcome="no_grasp", success=False, gsr_collision=None),
    _record(
        1,
        2,
        target_name=None,
        outcome="no_grasp",
        success=False,
        gsr_collision=None,
        collided=True,
        collisions=1,
    ),
]


def _table_with_six_novel() -> TaskConfig:
    """The table with six novel objects (every one is novel to the shipped weights)."""
    task = load_task("real_robot_table")
    novel = ("mug", "spatula", "fruit_orange", "can_tuna", "blob_long", "box_pudding")
    return task.replace(objects=replace(task.objects, novel=novel))


def test_per_split_numbers_add_up_to_the_totals() -> None:
    task = _table_with_six_novel()
    report = build_report(task, SYNTHETIC, ["p"], "procedural", task.objects.names)
    totals = report["policies"]["p"]
    per_split = totals["per_split"]
    assert tuple(per_split) == REPORT_SPLITS
    for key in (
        "attempts",
        "successes",
        "collisions",
        "collided_attempts",
        "gsr_checked",
        "gsr_collisions",
    ):
        assert sum(s[key] for s in per_split.values()) == totals[key], key
    seen, novel, unassigned = (per_split[s] for s in REPORT_SPLITS)
    assert (seen["attempts"], seen["successes"], seen["collided_attempts"]) == (3, 2, 1)
    assert (novel["attempts"], novel["successes"], novel["collided_attempts"]) == (3, 1, 1)
    assert (unassigned["attempts"], unassigned["successes"]) == (2, 0)
    assert novel["success_rate"] == pytest.approx(1 / 3)
    assert novel["ci95"] == list(wilson_interval(1, 3))
    assert novel["collision_attempt_rate"] == pytest.approx(1 / 3)
    assert seen["gsr_collision_rate"] == pytest.approx(1 / 3)  # exact C of executed grasps
    assert novel["gsr_collision_rate"] == pytest.approx(1 / 3)
    assert math.isnan(unassigned["gsr_collision_rate"])  # no grasp was executed
    # the task's objects by split: only the novel ones of its pool (box_pudding is not in it)
    assert report["objects"]["novel"] == sorted(set(task.objects.novel) - {"box_pudding"})
    assert len(report["objects"]["seen"]) + len(report["objects"]["novel"]) == len(
        task.objects.names or ()
    )
    md = report_markdown(report)
    assert "## Per split" in md
    assert "| p | novel | 33.3% |" in md and "| p | seen | 66.7% |" in md
    assert "| p | unassigned | 0.0% |" in md
    assert "Novel objects (objects.novel, held out of training): blob_long, can_tuna" in md
    assert f"seen: {len(report['objects']['seen'])} of the task's 26 objects" in md
    json.dumps(report)


def _phased(record: dict, disturbed: bool = False, **events: int) -> dict:
    """``record`` with the fields of after issue 21 part 4: collision events per phase (``events``,
    0 in the other phases) and target disturbance."""
    return {
        **record,
        "collisions_by_phase": {p: events.get(p, 0) for p in PHASES},
        "target_disturbed": disturbed,
    }


# SYNTHETIC with collisions in every phase; the last record is of before them (a folder resumed
# across the change)
PHASED = [
    _phased(SYNTHETIC[0], lift=1),  # novel: a lift contact, not collided
    _phased(SYNTHETIC[1], approach=2),  # novel, collided
    _phased(SYNTHETIC[2], disturbed=True),  # seen
    _phased(SYNTHETIC[3], transit=1, close=2),  # seen, collided
    _phased(SYNTHETIC[4]),  # seen
    _phased(SYNTHETIC[5], disturbed=True, close=1),  # novel
    _phased(SYNTHETIC[6]),  # unassigned
    SYNTHETIC[7],  # unassigned, collided, without the new fields
]


def test_collisions_in_every_phase_and_target_disturbance_are_reported() -> None:
    task = _table_with_six_novel()
    report = build_report(task, PHASED, ["p"], "procedural", task.objects.names)
    assert report["collision_phases"] == ["transit", "approach"]
    totals = report["policies"]["p"]
    # the headline stays the collision phases' figure, over every attempt
    assert (totals["collided_attempts"], totals["attempts"]) == (3, 8)
    assert totals["collisions_by_phase"] == {
        "transit": 1,
        "approach": 2,
        "close": 3,
        "lift": 1,
        "hold": 0,
    }
    assert (totals["collided_any_phase_attempts"], totals["phase_checked"]) == (4, 7)
    assert totals["collided_any_phase_rate"] == pytest.approx(4 / 7)
    assert (totals["target_disturbed_attempts"], totals["disturbance_checked"]) == (2, 7)
    assert totals["target_disturbed_rate"] == pytest.approx(2 / 7)
    seen, novel, unassigned = (totals["per_split"][s] for s in REPORT_SPLITS)
    assert (seen["collided_any_phase_attempts"], seen["target_disturbed_attempts"]) == (1, 1)
    assert (novel["collided_any_phase_attempts"], novel["target_disturbed_attempts"]) == (3, 1)
    assert (unassigned["phase_checked"], unassigned["collided_any_phase_attempts"]) == (1, 0)
    for key in (
        "phase_checked",
        "collided_any_phase_attempts",
        "disturbance_checked",
        "target_disturbed_attempts",
    ):
        assert sum(s[key] for s in totals["per_split"].values()) == totals[key], key
    md = report_markdown(report)
    header = next(line for line in md.splitlines() if line.startswith("| method |"))
    columns = [c.strip() for c in header.strip("|").split("|")]
    at = columns.index("attempts with collision")
    assert columns[at + 1 : at + 3] == [
        "attempts with a collision in any phase",
        "target disturbed",
    ]
    row = next(line for line in md.splitlines() if line.startswith("| p |"))
    assert [c.strip() for c in row.strip("|").split("|")][at : at + 3] == [
        "37.5%",
        "57.1%",
        "28.6%",
    ]
    assert "| p | novel | 33.3% |" in md
    assert "| 3 | 33.3% | 100.0% | 33.3% |" in md  # novel: collided, any phase, disturbed
    assert "during transit + approach (`executor.collision_phases`" in md
    assert "- p: transit 1, approach 2, close 3, lift 1, hold 0" in md
    json.dumps(report)


def test_records_without_target_name_and_old_reports_still_build() -> None:
    task = _table_with_six_novel()
    old = [{k: v for k, v in r.items() if k != "target_name"} for r in SYNTHETIC]
    report = build_report(task, old, ["p"], "procedural")
    per_split = report["policies"]["p"]["per_split"]
    # the object held stands in for the target: the attempts that held nothing are unassigned
    assert per_split["novel"]["attempts"] == 1 and per_split["seen"]["attempts"] == 2
    assert per_split["unassigned"]["attempts"] == 5
    # without a pool: objects.names, else the objects the records name
    assert len(report["objects"]["seen"]) + len(report["objects"]["novel"]) == 26
    whole_set = task.replace(objects=replace(task.objects, names=None))
    named = build_report(whole_set, old, ["p"], "procedural")["objects"]
    assert named == {"seen": ["banana"], "novel": ["mug"]}
    # records of before collisions per phase and target disturbance: those rates are unknown
    stats = report["policies"]["p"]
    assert stats["phase_checked"] == stats["disturbance_checked"] == 0
    assert math.isnan(stats["collided_any_phase_rate"])
    assert math.isnan(stats["target_disturbed_rate"])
    assert "| 0.50 | 37.5% | n/a | n/a |" in report_markdown(report)
    # a report.json of before the split, the per-split statistics and the phase columns
    legacy = json.loads(json.dumps(report))
    for key in ("split", "objects", "collision_phases", "target_disturbed_thresholds"):
        del legacy[key]
    for stats in legacy["policies"].values():
        for key in ("per_split", "collisions_by_phase", "collided_any_phase_rate"):
            del stats[key]
        del stats["target_disturbed_rate"]
    md = report_markdown(legacy)
    assert md.splitlines()[0].endswith("(dev split)") and "Per split" not in md
    assert "events per phase" not in md and "during transit + approach" in md
