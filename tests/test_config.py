"""Task configs: every shipped task loads; bad YAML, unknown keys and bad values are clear errors."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from ncd_bench.cli import main
from ncd_bench.config import (
    CLUTTER_REMOVAL_MAX_CONSECUTIVE_FAILURES,
    TASKS_DIR,
    TEST_SEED_OFFSET,
    ExecutorConfig,
    TaskConfig,
    from_dict,
    load_task,
    plain_data,
)
from ncd_bench.exceptions import ConfigError

SHIPPED = sorted(p.stem for p in TASKS_DIR.glob("*.yaml"))


def test_required_tasks_are_shipped() -> None:
    assert {"real_robot_table", "pile", "packed", "smoke"} <= set(SHIPPED)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_task_loads(name: str) -> None:
    task = load_task(name)
    assert task.name == name
    assert task.objects.count >= 1


def test_real_robot_table_is_the_paper_protocol() -> None:
    task = load_task("real_robot_table")
    assert (task.protocol.scenes, task.objects.count, task.protocol.attempts_per_scene) == (
        20,
        5,
        5,
    )


@pytest.mark.parametrize("name", ["pile", "packed"])
def test_pile_and_packed_run_vgns_clutter_removal_rounds(name: str) -> None:
    task = load_task(name)
    p = task.protocol
    assert (p.mode, p.max_consecutive_failures, p.stop_when_clear) == ("clutter_removal", 2, True)
    assert task.objects.count == 5 and task.placement.mode == name  # VGN's 5 objects
    assert p.attempts_per_scene >= 2 * task.objects.count  # the budget never ends a round
    # the mode is part of the run identity, and reads back
    assert task.to_dict()["protocol"]["mode"] == "clutter_removal"
    assert from_dict(TaskConfig, task.to_dict()) == task


@pytest.mark.parametrize("name", SHIPPED)
def test_a_tasks_dict_holds_every_key_and_reads_back(name: str) -> None:
    # run identities and data fingerprints are of the whole task: no key is left out at the
    # values of before it existed (ADDED_LATER, removed), defaults included
    task = load_task(name)
    data = task.to_dict()
    assert data["protocol"]["mode"] == task.protocol.mode
    assert data["executor"] == plain_data(dataclasses.asdict(task.executor))
    assert "randomize" in data and data["placement"]["settle_check_time"] is not None
    assert set(data) == {f.name for f in dataclasses.fields(TaskConfig)}
    assert from_dict(TaskConfig, data) == task


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "task.yaml"
    path.write_text(text)
    return path


def test_unknown_key_names_the_key_and_the_valid_ones(tmp_path: Path) -> None:
    path = _write(tmp_path, "placement:\n  mdoe: pile\n")
    with pytest.raises(ConfigError, match=r"placement\.mdoe: unknown key; valid keys: mode"):
        load_task(path)


def test_the_executor_section_sets_the_grasp_protocol(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        "executor:\n  success_height: 0.15\n  contact_force_threshold: 2.0\n"
        "  collision_phases: [transit, approach, close]\n",
    )
    task = load_task(path)
    assert task.executor == ExecutorConfig(
        success_height=0.15,
        contact_force_threshold=2.0,
        collision_phases=("transit", "approach", "close"),
    )
    data = task.to_dict()
    assert data["executor"]["success_height"] == 0.15
    assert from_dict(TaskConfig, data) == task  # the identity written to run.json reads back


def test_an_unknown_executor_key_names_the_valid_ones(tmp_path: Path) -> None:
    path = _write(tmp_path, "executor:\n  sucess_height: 0.15\n")
    with pytest.raises(
        ConfigError,
        match=r"executor\.sucess_height: unknown key; valid keys: pregrasp_distance, .*"
        r"success_height, .*collision_phases",
    ):
        load_task(path)


def test_the_executor_section_is_always_in_a_tasks_dict() -> None:
    assert TaskConfig().to_dict()["executor"] == plain_data(dataclasses.asdict(ExecutorConfig()))
    changed = TaskConfig(executor=ExecutorConfig(hold_time=2.0))
    assert changed.to_dict()["executor"]["hold_time"] == 2.0


def test_the_config_layer_does_not_import_the_simulator() -> None:
    code = "import sys, ncd_bench.config; print('mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_bad_yaml_is_a_config_error(tmp_path: Path) -> None:
    path = _write(tmp_path, "objects: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_task(path)


@pytest.mark.parametrize(
    "text, message",
    [
        ("objects:\n  count: 0\n", "objects.count"),
        ("objects:\n  count: two\n", "expected an integer"),
        ("placement:\n  mode: stack\n", "is not one of pile, packed"),
        ("robot:\n  grip_force: 500\n", "robot.grip_force: must be within"),
        ("camera:\n  views: 0\n", "camera.views"),
        ("placement:\n  region: [[0.1, 0.1], [-0.1, -0.1]]\n", "placement.region"),
        ("- a list\n", "expected a mapping"),
        ("protocol:\n  seed: -5\n", "protocol.seed"),
        ("protocol:\n  scenes: 0\n", "protocol.scenes"),
        ("protocol:\n  split: tset\n", r"protocol\.split: 'tset' is not one of dev, test"),
        (
            f"protocol:\n  scenes: {TEST_SEED_OFFSET + 1}\n",
            rf"protocol\.scenes: must be <= {TEST_SEED_OFFSET}",
        ),
        ("protocol:\n  attempts_per_scene: 0\n", "protocol.attempts_per_scene"),
        (
            "protocol:\n  mode: vgn\n",
            r"protocol\.mode: 'vgn' is not one of attempts, clutter_removal",
        ),
        (
            "protocol:\n  mode: clutter_removal\n  attempts_per_scene: 10\n",
            rf"protocol\.max_consecutive_failures: must be {CLUTTER_REMOVAL_MAX_CONSECUTIVE_FAILURES}"
            r" with protocol\.mode clutter_removal .*got 0",
        ),
        (
            "protocol:\n  mode: clutter_removal\n  max_consecutive_failures: 2\n"
            "  attempts_per_scene: 10\n  stop_when_clear: false\n",
            r"protocol\.stop_when_clear: must be true with protocol\.mode clutter_removal",
        ),
        (
            "protocol:\n  mode: clutter_removal\n  max_consecutive_failures: 2\n",
            r"protocol\.attempts_per_scene: must be >= 10 with protocol\.mode clutter_removal "
            r"\(twice the 5 objects.*got 5",
        ),
        (
            "randomize:\n  object_count: [3, 8]\nprotocol:\n  mode: clutter_removal\n"
            "  max_consecutive_failures: 2\n  attempts_per_scene: 10\n",
            r"protocol\.attempts_per_scene: must be >= 16 .*twice the 8 objects",
        ),
        ("placement:\n  drop_height: -1\n", "placement.drop_height"),
        ("placement:\n  max_attempts: 0\n", "placement.max_attempts"),
        ("camera:\n  view_height: 0\n", "camera.view_height"),
        ("camera:\n  workspace: [[0.2, -0.2, 0], [-0.2, 0.2, 0.2]]\n", "camera.workspace"),
        ("executor:\n  lift_speed: 0\n", r"executor\.lift_speed: must be > 0"),
        ("executor:\n  hold_time: -1\n", r"executor\.hold_time: must be >= 0"),
        ("executor:\n  contact_force_threshold: -0.5\n", r"executor\.contact_force_threshold"),
        ("executor:\n  speed_fraction: 1.5\n", r"executor\.speed_fraction: must be within"),
        ("executor:\n  success_height: 0.3\n", r"executor\.success_height: must be <= executor"),
        ("executor:\n  success_height: high\n", r"executor\.success_height: expected a number"),
        ("executor:\n  shake: 1\n", r"executor\.shake: expected true or false"),
        (
            "executor:\n  collision_phases: [transit, grip]\n",
            r"executor\.collision_phases\[1\]: 'grip' is not one of transit, approach",
        ),
        (
            "executor:\n  collision_phases: [approach, approach]\n",
            r"executor\.collision_phases: lists a phase twice",
        ),
        (
            "executor:\n  abort_on_collision: true\n  collision_phases: [transit]\n",
            r"executor\.abort_on_collision: .*must hold approach",
        ),
    ],
)
def test_bad_values_are_reported(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_task(_write(tmp_path, text))


def test_missing_task_lists_the_shipped_ones() -> None:
    with pytest.raises(ConfigError, match="shipped tasks: .*smoke"):
        load_task("no_such_task")


def test_cli_reports_bad_config_without_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    path = _write(tmp_path, "placement:\n  mdoe: pile\n")
    assert main(["tasks", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "placement.mdoe" in err and "Traceback" not in err


def test_a_folder_named_like_a_task_does_not_hide_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "smoke").mkdir()  # e.g. an --out folder of that name
    monkeypatch.chdir(tmp_path)
    assert load_task("smoke").name == "smoke"


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["scene", "smoke", "--seed", "-1", "--out", "OUT"], "--seed"),
        (["bench", "smoke", "--policy", "antipodal", "--scenes", "0", "--out", "OUT"], "--scenes"),
        (
            ["bench", "smoke", "--policy", "antipodal", "--workers", "-3", "--out", "OUT"],
            "--workers",
        ),
        (
            ["bench", "smoke", "--policy", "antipodal", "--tolerance", "nan", "--out", "OUT"],
            "--tolerance",
        ),
        (["scene", "smoke", "--out", "FILE"], "--out"),
        (["datagen", "smoke", "--scenes", "-2", "--out", "OUT"], "--scenes"),
        (["plot-ncd", "--data", "OUT", "--index", "-1", "--out", "OUT"], "--index"),
    ],
)
def test_bad_arguments_fail_in_the_parser_naming_the_flag(
    tmp_path: Path, capsys: pytest.CaptureFixture, argv: list[str], flag: str
) -> None:
    (tmp_path / "file").write_text("")
    argv = [
        a.replace("OUT", str(tmp_path / "out")).replace("FILE", str(tmp_path / "file"))
        for a in argv
    ]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert f"argument {flag}" in capsys.readouterr().err


def test_an_unusable_baseline_fails_before_the_run(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    baseline = tmp_path / "list.json"
    baseline.write_text("[1, 2]")
    out = tmp_path / "run"
    argv = ["bench", "smoke", "--policy", "antipodal", "--out", str(out), "--check", str(baseline)]
    assert main(argv) == 2
    assert "policies" in capsys.readouterr().err
    assert not (out / "results.jsonl").exists()  # nothing ran


def test_verbose_flag_works_before_and_after_the_command() -> None:
    from ncd_bench.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["-v", "tasks"]).verbose
    assert parser.parse_args(["tasks", "-v"]).verbose
    assert parser.parse_args(["assets", "list", "--verbose"]).verbose
    assert not parser.parse_args(["tasks"]).verbose
