"""The benchmark runner: results as they come, resume without loss or duplicates, determinism."""

from __future__ import annotations

import contextlib
import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest

import ncd_bench
from ncd_bench import metrics
from ncd_bench.cli import main
from ncd_bench.config import TaskConfig, load_task
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.executor import PHASES
from ncd_bench.grasp import GraspBatch
from ncd_bench.models.threads import PLAN_THREADS
from ncd_bench.provenance import cpu_model
from ncd_bench.rendering import resolve_render_backend
from ncd_bench.runner import (
    RUN_MANIFEST_FORMAT,
    build_report,
    check_regression,
    run_benchmark,
    run_environment,
    run_identity,
)

TIMING_KEYS = {"capture_s", "plan_s", "execute_s", "duration_s", "wall_time"}


def _strip(records: list[dict]) -> list[dict]:
    return sorted(
        ({k: v for k, v in r.items() if k not in TIMING_KEYS} for r in records),
        key=lambda r: (r["policy"], r["scene"], r["attempt"]),
    )


def _results(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines() if line]


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bench") / "run"
    run_benchmark("smoke", ["antipodal"], out, progress=False)
    return out


def test_run_writes_results_report_and_plots(reference_run: Path) -> None:
    records = _results(reference_run)
    assert 1 <= len(records) <= 4  # 2 scenes x at most 2 attempts
    assert {r["scene"] for r in records} == {0, 1}
    # the dev split: scene i still uses protocol.seed + i (smoke: seed 7)
    assert {(r["scene"], r["seed"]) for r in records} == {(0, 7), (1, 8)}
    report = json.loads((reference_run / "report.json").read_text())
    assert report["split"] == "dev"
    assert (
        json.loads((reference_run / "run.json").read_text())["task"]["protocol"]["split"] == "dev"
    )
    stats = report["policies"]["antipodal"]
    for key in (
        "success_rate",
        "attempts",
        "successes",
        "collisions_per_attempt",
        "collision_attempt_rate",
        "declutter_rate",
        "ci95",
        "seconds_per_attempt",
        "gsr_collision_rate",
    ):
        assert key in stats
    assert stats["attempts"] == len(records)
    assert stats["privileged"] is False
    assert all(r["gsr_collision"] in (True, False, None) for r in records)
    # collisions in every phase and target disturbance, whatever collision_phases says
    assert all(list(r["collisions_by_phase"]) == list(PHASES) for r in records)
    assert all(r["target_disturbed"] in (True, False) for r in records)
    assert stats["phase_checked"] == stats["disturbance_checked"] == len(records)
    assert stats["collided_any_phase_attempts"] >= stats["collided_attempts"]
    assert report["object_set"] == "procedural"
    md = (reference_run / "report.md").read_text()
    assert "| antipodal |" in md and "paper" in md and "procedural" in md
    assert "(privileged)" not in md
    assert "(dev split)" in md.splitlines()[0] and "| antipodal | seen |" in md
    per_split = stats["per_split"]  # smoke has no novel objects
    assert per_split["novel"]["attempts"] == 0
    assert per_split["seen"]["attempts"] + per_split["unassigned"]["attempts"] == stats["attempts"]
    assert (reference_run / "rates.png").stat().st_size > 0
    assert (reference_run / "scenes.png").stat().st_size > 0
    # every record says whether its scene ended there, and why; no clutter-removal rounds
    for scene in (0, 1):
        ends = [r["stop_reason"] for r in records if r["scene"] == scene]
        assert ends[:-1] == [None] * (len(ends) - 1) and ends[-1] in ("clear", "attempts")
    assert report["protocol"]["mode"] == "attempts"
    assert "clutter_removal" not in report and "clutter_removal" not in stats


def _clutter_removal_task(objects: int) -> TaskConfig:
    """The smoke task as one clutter-removal round of ``objects`` procedural objects."""
    smoke = load_task("smoke")
    return smoke.replace(
        name="smoke_clutter_removal",
        objects=replace(smoke.objects, count=objects),
        protocol=replace(
            smoke.protocol,
            mode="clutter_removal",
            scenes=1,
            attempts_per_scene=2 * objects,
            max_consecutive_failures=2,
        ),
    )


@pytest.mark.parametrize("policy", ["antipodal", "random"])  # random fails: the 2-failure end
def test_a_clutter_removal_round_ends_by_vgns_rules_and_reports_gsr_and_dr(
    policy: str, tmp_path: Path
) -> None:
    task = _clutter_removal_task(objects=3)
    report = run_benchmark(task, [policy], tmp_path / "run", workers=1, progress=False)
    records = _results(tmp_path / "run")
    assert [r["attempt"] for r in records] == list(range(len(records)))
    executed = [r for r in records if r["outcome"] != "no_grasp"]

    def rule_ends_at(i: int) -> str | None:
        r = records[i]
        if r["objects_after"] == 0:
            return "clear"
        if r["outcome"] == "no_grasp":
            return "no_grasp"
        last_two = records[max(0, i - 1) : i + 1]
        if len(last_two) == 2 and not any(x["success"] for x in last_two):
            return "consecutive_failures"
        return None

    # the round went on until a rule of VGN's ended it, and the records say which
    assert [rule_ends_at(i) for i in range(len(records) - 1)] == [None] * (len(records) - 1)
    end = rule_ends_at(len(records) - 1)
    assert end is not None and [r["stop_reason"] for r in records] == [None] * (
        len(records) - 1
    ) + [end]
    c = report["policies"][policy]["clutter_removal"]
    successes = sum(r["success"] for r in records)
    assert (c["rounds"], c["seeds"], c["grasps"], c["successes"], c["objects"]) == (
        1,
        [task.protocol.scene_seed(0)],
        len(executed),
        successes,
        3,
    )
    assert c["grasp_success_rate"] == pytest.approx(successes / len(executed))
    assert c["declutter_rate"] == pytest.approx(successes / 3)
    assert c["declutter_rate_per_round_mean"] == pytest.approx(successes / 3)
    assert c["grasp_success_rate_ci95"] == list(metrics.wilson_interval(successes, len(executed)))
    assert c["round_ends"][end] == 1 and sum(c["round_ends"].values()) == 1
    assert report["protocol"]["mode"] == "clutter_removal"
    assert set(report["clutter_removal"]["averaging"]) >= {"grasp_success_rate", "declutter_rate"}
    md = (tmp_path / "run" / "report.md").read_text()
    assert "clutter-removal rounds" in md.splitlines()[0]
    gsr = f"{100 * c['grasp_success_rate']:.1f}%"
    assert f"| {policy} | {gsr} |" in md and "| method | GSR |" in md
    # the mode is part of the run identity (run.json; --resume compares it)
    assert run_identity(task, "procedural")["protocol"]["mode"] == "clutter_removal"


def test_per_object_success_counts_the_attempts_aimed_at_each_object(reference_run: Path) -> None:
    records = _results(reference_run)
    assert all(r["target_name"] for r in records if r["grasp"] is not None)
    base = {k: v for k, v in records[0].items() if k not in ("target_name", "grasped_name")}
    aimed = [
        {**base, "success": False, "outcome": "empty", "target_name": "mug", "grasped_name": None},
        {
            **base,
            "success": True,
            "outcome": "success",
            "target_name": "mug",
            "grasped_name": "mug",
        },
        # lifted another object than the one aimed at: an attempt on the mug, no mug success
        {
            **base,
            "success": True,
            "outcome": "success",
            "target_name": "mug",
            "grasped_name": "cup",
        },
    ]
    stats = build_report(load_task("smoke"), aimed, ["antipodal"], "procedural")
    assert stats["policies"]["antipodal"]["per_object_success"] == {
        "mug": {"successes": 1, "attempts": 3}
    }


def test_same_task_and_seed_give_the_same_results(reference_run: Path, tmp_path: Path) -> None:
    run_benchmark("smoke", ["antipodal"], tmp_path / "again", progress=False)
    assert _strip(_results(tmp_path / "again")) == _strip(_results(reference_run))


def test_existing_results_need_resume(reference_run: Path) -> None:
    with pytest.raises(NcdBenchError, match="--resume"):
        run_benchmark("smoke", ["antipodal"], reference_run, progress=False)


def test_resume_after_a_crash_loses_nothing_and_duplicates_nothing(
    reference_run: Path, tmp_path: Path
) -> None:
    out = tmp_path / "crashed"
    out.mkdir()
    full = _results(reference_run)
    # A run killed during scene 1: scene 0 finished, scene 1 has one attempt (and a torn line).
    scene0 = [r for r in full if r["scene"] == 0]
    partial = scene0 + [r for r in full if r["scene"] == 1][:1]
    (out / "results.jsonl").write_text(
        "".join(json.dumps(r) + "\n" for r in partial) + '{"policy": "anti'
    )
    (out / "scenes_done.jsonl").write_text(
        json.dumps({"policy": "antipodal", "scene": 0, "attempts": len(scene0)}) + "\n"
    )
    shutil.copy(reference_run / "run.json", out / "run.json")  # written before the first scene
    run_benchmark("smoke", ["antipodal"], out, resume=True, progress=False)
    resumed = _results(out)
    keys = [(r["policy"], r["scene"], r["attempt"]) for r in resumed]
    assert len(keys) == len(set(keys))
    assert _strip(resumed) == _strip(full)


def test_resume_refuses_another_task_config(reference_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    shutil.copytree(reference_run, out)
    task = load_task("smoke")
    other = task.replace(protocol=replace(task.protocol, attempts_per_scene=3))
    with pytest.raises(NcdBenchError, match="protocol.attempts_per_scene"):
        run_benchmark(other, ["antipodal"], out, resume=True, progress=False)
    # more scenes only extend a run: not a different config
    assert run_identity(task.replace(protocol=replace(task.protocol, scenes=5)), "procedural") == (
        run_identity(task, "procedural")
    )


def test_resume_refuses_another_executor_section(reference_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    shutil.copytree(reference_run, out)
    task = load_task("smoke")
    # the folder's run.json holds the whole task, the executor section at its values included
    stored = json.loads((out / "run.json").read_text())["task"]
    assert stored["executor"]["success_height"] == task.executor.success_height
    other = task.replace(executor=replace(task.executor, success_height=0.15))
    with pytest.raises(NcdBenchError, match=r"executor\.success_height differ"):
        run_benchmark(other, ["antipodal"], out, resume=True, progress=False)


def test_the_bench_executes_with_the_tasks_executor_section(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from ncd_bench import episode, runner
    from ncd_bench.executor import AttemptResult, GraspOutcome

    task = load_task("smoke")
    task = task.replace(
        executor=replace(task.executor, success_height=0.15, contact_force_threshold=2.0),
        protocol=replace(task.protocol, attempts_per_scene=1),
    )
    used = []

    def record_config(scene, grasp, cfg, on_step=None):
        used.append(cfg)
        return AttemptResult(GraspOutcome.EMPTY)

    monkeypatch.setattr(episode, "execute_grasp", record_config)
    runner.run_scene(runner.SceneJob(task, "antipodal", 0))
    assert used == [task.executor]


def test_resume_refuses_a_policy_with_other_settings(reference_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    shutil.copytree(reference_run, out)
    manifest = json.loads((out / "run.json").read_text())
    assert manifest["task"]["objects"]["set"] == "procedural"
    key = next(k for k in manifest["policies"]["antipodal"] if k != "class")
    manifest["policies"]["antipodal"][key] = "something else"
    (out / "run.json").write_text(json.dumps(manifest))
    with pytest.raises(NcdBenchError, match=f"'antipodal'.*{key}"):
        run_benchmark("smoke", ["antipodal"], out, resume=True, progress=False)


def test_resume_with_a_new_policy_reports_every_policy(reference_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    shutil.copytree(reference_run, out)
    report = run_benchmark("smoke", ["random"], out, resume=True, progress=False)
    assert set(report["policies"]) == {"antipodal", "random"}
    assert set(json.loads((out / "run.json").read_text())["policies"]) == {"antipodal", "random"}


def test_learned_policies_are_told_apart_by_their_weights() -> None:
    from ncd_bench.models.policy import SHIPPED_BODY_WEIGHTS, SHIPPED_WEIGHTS, LearnedPolicy

    paper = LearnedPolicy(weights=SHIPPED_WEIGHTS).identity()
    assert paper == LearnedPolicy(weights=SHIPPED_WEIGHTS).identity()
    assert (
        paper["weights_sha256"]
        != LearnedPolicy(weights=SHIPPED_BODY_WEIGHTS).identity()["weights_sha256"]
    )
    assert paper != LearnedPolicy(weights=SHIPPED_WEIGHTS, min_score=0.2).identity()
    json.dumps(paper)  # plain JSON data


def test_a_repeated_policy_runs_once(reference_run: Path, tmp_path: Path) -> None:
    report = run_benchmark("smoke", ["antipodal", "antipodal"], tmp_path / "twice", progress=False)
    assert _strip(_results(tmp_path / "twice")) == _strip(_results(reference_run))
    assert report["policies"]["antipodal"]["attempts"] == len(_results(reference_run))


def test_regression_check_flags_a_drop(reference_run: Path, tmp_path: Path) -> None:
    report = json.loads((reference_run / "report.json").read_text())
    rate = report["policies"]["antipodal"]["success_rate"]
    baseline = tmp_path / "baseline.json"
    baseline.write_text(json.dumps({"policies": {"antipodal": {"success_rate": rate + 0.5}}}))
    assert check_regression(report, baseline, tolerance=0.05)
    baseline.write_text(json.dumps({"policies": {"antipodal": {"success_rate": rate}}}))
    assert check_regression(report, baseline, tolerance=0.05) == []


def test_records_flag_a_grasp_into_the_table_with_the_exact_check(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from ncd_bench import policy_api

    class IntoTable:
        """Straight down onto an object, fingertips 3 cm below the table top."""

        name = "_test_into_table"
        privileged = True  # it aims at the true object poses

        def plan(self, observation, context) -> GraspBatch:
            T = next(iter(context.scene.object_poses().values()))
            return GraspBatch.from_array([[T[0, 3], T[1, 3], 0.0, 0, 0, -1, 0, 0.05, 0.03]])

    # registered for this test only (the run-time registry is the policy API's)
    monkeypatch.setitem(policy_api._REGISTERED, "_test_into_table", IntoTable)
    run_benchmark("smoke", ["_test_into_table"], tmp_path / "run", progress=False, scenes=1)
    records = _results(tmp_path / "run")
    executed = [r for r in records if r["grasp_rank"] is not None]
    assert executed and all(r["gsr_collision"] is True for r in executed)
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["policies"]["_test_into_table"]["gsr_collision_rate"] == 1.0
    # the scene-reading policy's rows are marked, in run.json, report.json and report.md
    assert json.loads((tmp_path / "run" / "run.json").read_text())["privileged"] == [
        "_test_into_table"
    ]
    assert report["policies"]["_test_into_table"]["privileged"] is True
    md = (tmp_path / "run" / "report.md").read_text()
    assert "| _test_into_table (privileged) | " in md.split("## Per split")[0]
    assert "| _test_into_table (privileged) | seen |" in md
    assert metrics.PRIVILEGED_NOTE in md


def _as_0_1_0_wrote_it(manifest: dict) -> dict:
    """A run.json as ncd-bench 0.1.0 wrote it (format 2): the task without the sections and
    keys added later, at their values of then."""
    task = json.loads(json.dumps(manifest["task"]))
    del task["executor"], task["protocol"]["mode"], task["randomize"]
    return {**manifest, "format": 2, "task": task}


@pytest.mark.parametrize("layout", ["format 2", "format 2, oracle", "format 1", "no run.json"])
def test_resume_refuses_a_folder_of_an_older_run_json(
    reference_run: Path, tmp_path: Path, layout: str, capsys: pytest.CaptureFixture
) -> None:
    """Folders of 0.1.0 (run.json format 2, whose task identity left out what was added
    later; format 1 without the environment; none at all; the ``oracle`` of before its rename)
    are not resumed: they cannot be checked against this run. The error says so and what to
    do, and nothing in the folder changes."""
    out = tmp_path / "run"
    shutil.copytree(reference_run, out)
    manifest = _as_0_1_0_wrote_it(json.loads((out / "run.json").read_text()))
    policy = "antipodal"
    if layout == "format 2, oracle":  # the oracle's folder of before the rename
        policy = "oracle"
        for name in ("results.jsonl", "scenes_done.jsonl"):
            lines = (out / name).read_text().splitlines()
            renamed = [json.dumps({**json.loads(line), "policy": "oracle"}) for line in lines]
            (out / name).write_text("\n".join(renamed) + "\n")
        manifest.update(policies={"oracle": {"class": "OraclePolicy", "mu_max": 0.6}})
    if layout == "format 1":
        del manifest["environment"], manifest["sessions"]
        manifest["format"] = 1
    (out / "run.json").write_text(json.dumps(manifest))
    if layout == "no run.json":
        (out / "run.json").unlink()
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    argv = ["bench", "smoke", "--policy", policy, "--out", str(out), "--resume"]
    with pytest.warns(FutureWarning) if policy == "oracle" else contextlib.nullcontext():
        assert main([*argv, "--workers", "1"]) == 2
    err = capsys.readouterr().err
    if layout == "no run.json":
        assert f"{out} holds results but no run.json" in err
    else:
        fmt = manifest["format"]
        assert f"run.json: run.json format {fmt}, but this version of ncd-bench resumes " in err
        assert f"format {RUN_MANIFEST_FORMAT} only" in err
    assert "another --out" in err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before


def test_unknown_policy_is_a_clear_cli_error(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["bench", "smoke", "--policy", "nope", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "unknown policy 'nope'" in err and "antipodal" in err


def test_ray_run_equals_local_run(reference_run: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'ncd-bench[ray]')")
    run_benchmark("smoke", ["antipodal"], tmp_path / "ray", ray_address="local", progress=False)
    assert _strip(_results(tmp_path / "ray")) == _strip(_results(reference_run))


def test_two_workers_give_the_same_results(reference_run: Path, tmp_path: Path) -> None:
    run_benchmark("smoke", ["antipodal"], tmp_path / "w2", workers=2, progress=False)
    assert _strip(_results(tmp_path / "w2")) == _strip(_results(reference_run))


# --- determinism of the learned policies, and what run.json records -------------------------


@pytest.fixture(scope="module")
def ncd_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The learned ``ncd`` on one smoke scene, in this process, with torch's global thread
    count at 2 (a 2-core machine's default; a worker process has 1): the plan must not
    follow it."""
    import torch

    from ncd_bench.models.policy import SHIPPED_WEIGHTS

    if not SHIPPED_WEIGHTS.is_file():
        pytest.skip(f"no shipped weights at {SHIPPED_WEIGHTS} (make train)")
    out = tmp_path_factory.mktemp("bench-ncd") / "run"
    previous = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        run_benchmark("smoke", ["ncd"], out, progress=False, scenes=1)
    finally:
        torch.set_num_threads(previous)
    return out


def test_ncd_gives_the_same_results_on_one_and_two_workers(ncd_run: Path, tmp_path: Path) -> None:
    run_benchmark("smoke", ["ncd"], tmp_path / "w2", workers=2, progress=False, scenes=1)
    records = _strip(_results(tmp_path / "w2"))
    assert any(r["grasp"] is not None for r in records)  # the network planned something
    assert records == _strip(_results(ncd_run))


def test_ray_ncd_run_equals_local_run(ncd_run: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'ncd-bench[ray]')")
    run_benchmark("smoke", ["ncd"], tmp_path / "ray", ray_address="local", progress=False, scenes=1)
    assert _strip(_results(tmp_path / "ray")) == _strip(_results(ncd_run))


def test_run_json_records_versions_cpu_backend_and_threads(reference_run: Path) -> None:
    import mujoco
    import numpy as np
    import torch

    manifest = json.loads((reference_run / "run.json").read_text())
    assert manifest["format"] == RUN_MANIFEST_FORMAT
    assert manifest["environment"] == {
        "mujoco": mujoco.__version__,
        "torch": torch.__version__,
        "numpy": np.__version__,
        "render_backend": resolve_render_backend("auto"),
        "plan_threads": PLAN_THREADS,
    }
    [session] = manifest["sessions"]
    assert session["ncd-bench"] == ncd_bench.__version__
    assert session["git_revision"] is None or isinstance(session["git_revision"], str)
    assert session["cpu"] == cpu_model()
    assert session["workers"] == 1 and session["ray"] is None
    assert session["cpu_count"] >= 1 and session["started"]


@pytest.mark.parametrize(
    ("key", "recorded"),
    [
        ("mujoco", "3.0.0"),
        ("torch", "2.0.0"),
        ("numpy", "1.26.0"),
        ("render_backend", "osmesa"),
        ("plan_threads", 4),
    ],
)
def test_resume_refuses_another_environment_naming_it(
    reference_run: Path, tmp_path: Path, key: str, recorded: object
) -> None:
    assert run_environment(resolve_render_backend("auto"))[key] != recorded  # really another
    out = tmp_path / "run"
    shutil.copytree(reference_run, out)
    manifest = json.loads((out / "run.json").read_text())
    manifest["environment"][key] = recorded
    (out / "run.json").write_text(json.dumps(manifest))
    with pytest.raises(NcdBenchError, match=rf"another environment \({key} {recorded} there, "):
        run_benchmark("smoke", ["antipodal"], out, resume=True, progress=False)
    assert json.loads((out / "run.json").read_text()) == manifest  # refused before writing


def test_resume_records_but_does_not_check_the_cpu_revision_and_workers(
    reference_run: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    shutil.copytree(reference_run, out)
    manifest = json.loads((out / "run.json").read_text())
    manifest["sessions"][0].update(
        cpu="another CPU", git_revision="0" * 40, workers=7, cpu_count=64, **{"ncd-bench": "0.0.1"}
    )
    (out / "run.json").write_text(json.dumps(manifest))
    run_benchmark("smoke", ["antipodal"], out, resume=True, progress=False)
    sessions = json.loads((out / "run.json").read_text())["sessions"]
    assert [s["cpu"] for s in sessions] == ["another CPU", cpu_model()]
    assert _strip(_results(out)) == _strip(_results(reference_run))
