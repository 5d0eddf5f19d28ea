"""The policy registry and the privilege gate: only a privileged policy sees the simulated scene."""

from __future__ import annotations

import copy
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from ncd_bench import policies
from ncd_bench.config import load_task
from ncd_bench.exceptions import NcdBenchError, PrivilegedAccessError
from ncd_bench.grasp import GraspBatch
from ncd_bench.observation import Observation
from ncd_bench.policies import (
    LabelOraclePolicy,
    RandomPolicy,
    WithheldScene,
    available_policies,
    is_privileged,
    make_policy,
    plan_context,
    policy_identity,
)
from ncd_bench.scene import Scene, generate_scene
from ncd_bench.wrist_camera import WristCamera

#: Every registered policy that is not privileged (the built-ins, and any installed entry point).
UNPRIVILEGED = [n for n in available_policies() if not is_privileged(make_policy(n))]

#: A third-party package of policies, found through the ``ncd_bench.policies`` entry points.
ENTRY_POINT_MODULE = "ncd_bench_test_policies"
ENTRY_POINT_SOURCE = '''
import numpy as np

from ncd_bench.grasp import GraspBatch


class CloudTop:
    """Straight down at the highest observed point: the observation only."""

    name = "_test-cloud-top"

    def plan(self, observation, context):
        top = observation.cloud.points[np.argmax(observation.cloud.points[:, 2])]
        return GraspBatch.from_array([[*top, 0.0, 0.0, -1.0, 0.0, 0.08, 0.02]])


class PeeksAtScene:
    """Aims at the true object poses, without declaring privilege, behind a None check."""

    name = "_test-peeks"

    def plan(self, observation, context):
        if context.scene is not None:
            T = next(iter(context.scene.object_poses().values()))
            return GraspBatch.from_array([[*T[:3, 3], 0.0, 0.0, -1.0, 0.0, 0.08, 0.02]])
        return GraspBatch.from_array(np.zeros((0, 9)))


class DeclaredPeek(PeeksAtScene):
    """The same, declared privileged."""

    privileged = True
    name = "_test-declared-peek"
'''
ENTRY_POINTS = {
    "_test-cloud-top": "CloudTop",
    "_test-peeks": "PeeksAtScene",
    "_test-declared-peek": "DeclaredPeek",
}


@pytest.fixture
def third_party_policies(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """An installed distribution (a dist-info folder on sys.path) with entry-point policies."""
    (tmp_path / f"{ENTRY_POINT_MODULE}.py").write_text(ENTRY_POINT_SOURCE)
    info = tmp_path / f"{ENTRY_POINT_MODULE}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(
        f"Metadata-Version: 2.1\nName: {ENTRY_POINT_MODULE}\nVersion: 0.1\n"
    )
    lines = [f"{name} = {ENTRY_POINT_MODULE}:{attr}" for name, attr in ENTRY_POINTS.items()]
    (info / "entry_points.txt").write_text(f"[{policies.ENTRY_POINT_GROUP}]\n" + "\n".join(lines))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield
    sys.modules.pop(ENTRY_POINT_MODULE, None)


@pytest.fixture(scope="module")
def scene_and_observation() -> tuple[Scene, Observation]:
    """The smoke task's first scene and one capture of it (two views, three objects)."""
    task = load_task("smoke")
    seed = task.protocol.scene_seed(0)
    scene = generate_scene(task, seed)
    with WristCamera(scene, rgb=False) as camera:
        observation = camera.capture(np.random.default_rng([seed, 0, 0]))
    return scene, observation


def _plan(name: str, scene: Scene, observation: Observation) -> GraspBatch:
    """Plan as the runners do: through :func:`plan_context`."""
    policy = make_policy(name)
    return policy.plan(observation, plan_context(policy, scene, np.random.default_rng(1)))


def test_the_oracles_are_the_only_privileged_built_ins() -> None:
    assert sorted(set(available_policies()) - set(UNPRIVILEGED)) == ["label-oracle", "sim-oracle"]
    # the list the next test runs over: every built-in but the oracles
    assert {"random", "antipodal", "ncd", "grasp-only", "ncd-refine"} <= set(UNPRIVILEGED)


def test_the_built_ins_are_one_table_of_names_resolved_on_use(tmp_path: Path) -> None:
    from ncd_bench.policy_api import BUILTIN_POLICIES

    assert set(BUILTIN_POLICIES) <= set(available_policies())
    for name in BUILTIN_POLICIES:
        assert make_policy(name).name == name
    # NAME@WEIGHTS needs a policy with a weights field (the learned ones)
    weights = tmp_path / "w.pt"
    weights.write_bytes(b"")
    with pytest.raises(NcdBenchError, match="'antipodal' takes no weights"):
        make_policy(f"antipodal@{weights}")
    # the classical names stay importable from ncd_bench.policies, the API's with them
    assert policies.make_policy is make_policy and policies.PlanContext.__module__.endswith(
        "policy_api"
    )


def test_the_old_oracle_name_is_a_deprecated_alias_of_the_label_oracle() -> None:
    with pytest.warns(FutureWarning, match="policy 'oracle' is deprecated.*now 'label-oracle'"):
        policy = make_policy("oracle")
    assert isinstance(policy, LabelOraclePolicy) and is_privileged(policy)
    # the same policy as its new name (a deprecated alias, until the next version)
    assert policy_identity(policy) == policy_identity(make_policy("label-oracle"))
    import ncd_bench.policy_api as policy_api

    # the folders of before the rename no longer resume (run.json format 3): no identity mapping
    assert not hasattr(policy_api, "updated_identity")
    assert "oracle" not in available_policies()  # not advertised any more


def test_the_policies_command_lists_the_oracles(capsys: pytest.CaptureFixture) -> None:
    from ncd_bench.cli import main

    assert main(["policies"]) == 0
    listed = capsys.readouterr().out.split()
    assert {"label-oracle", "sim-oracle", "antipodal", "ncd"} <= set(listed)
    assert "oracle" not in listed


@pytest.mark.parametrize("name", UNPRIVILEGED)
def test_every_unprivileged_policy_plans_without_the_scene(
    name: str, scene_and_observation: tuple[Scene, Observation]
) -> None:
    scene, observation = scene_and_observation
    policy = make_policy(name)
    context = plan_context(policy, scene, np.random.default_rng(1))
    assert isinstance(context.scene, WithheldScene)
    # any use of the scene inside plan raises PrivilegedAccessError, failing this test
    grasps = policy.plan(observation, context)
    assert isinstance(grasps, GraspBatch) and len(grasps) > 0


def test_an_entry_point_policy_plans_without_the_scene(
    third_party_policies: None, scene_and_observation: tuple[Scene, Observation]
) -> None:
    assert set(ENTRY_POINTS) <= set(available_policies())
    assert not is_privileged(make_policy("_test-cloud-top"))
    grasps = _plan("_test-cloud-top", *scene_and_observation)
    assert len(grasps) == 1


def test_an_unprivileged_policy_that_reads_the_scene_gets_a_clear_error(
    third_party_policies: None, scene_and_observation: tuple[Scene, Observation]
) -> None:
    # `context.scene is not None` holds: the policy goes on to read the poses, and fails there
    with pytest.raises(PrivilegedAccessError, match="'_test-peeks'.*'object_poses'") as error:
        _plan("_test-peeks", *scene_and_observation)
    assert "privileged = True" in str(error.value)
    assert isinstance(error.value, NcdBenchError)  # the CLI prints it as one error line


def test_a_policy_that_declares_privilege_gets_the_scene(
    third_party_policies: None, scene_and_observation: tuple[Scene, Observation]
) -> None:
    scene, observation = scene_and_observation
    policy = make_policy("_test-declared-peek")
    assert is_privileged(policy)
    assert plan_context(policy, scene, np.random.default_rng(1)).scene is scene
    grasps = policy.plan(observation, plan_context(policy, scene, np.random.default_rng(1)))
    T = next(iter(scene.object_poses().values()))
    np.testing.assert_allclose(grasps.centers[0], T[:3, 3])


def test_the_label_oracle_still_plans_on_the_scene(
    scene_and_observation: tuple[Scene, Observation],
) -> None:
    scene, observation = scene_and_observation
    oracle = make_policy("label-oracle")
    assert plan_context(oracle, scene, np.random.default_rng(1)).scene is scene
    grasps = _plan("label-oracle", scene, observation)
    assert len(grasps) > 0 and np.all(np.diff(grasps.scores) <= 0)


def test_the_withheld_scene_refuses_every_use() -> None:
    scene = WithheldScene("p")
    assert scene is not None and "p" in repr(scene)
    uses = [
        lambda: scene.model,
        lambda: scene.object_poses(),
        lambda: scene._private,
        lambda: bool(scene),
        lambda: scene == None,  # noqa: E711 (the comparison under test)
        lambda: len(scene),
        lambda: list(scene),
        lambda: "mug" in scene,
        lambda: scene["mug"],
        lambda: scene(),
        lambda: getattr(scene, "objects", None),  # a default does not swallow it
    ]
    for use in uses:
        with pytest.raises(PrivilegedAccessError, match="policy 'p'"):
            use()
    # Python's own protocols still work on a context: copying it reads nothing of a scene
    copy.deepcopy(plan_context(RandomPolicy(), object(), np.random.default_rng(0)))


def test_privileged_must_be_a_bool() -> None:
    class Unsure(RandomPolicy):
        privileged = "no"  # truthy: must not count as a declaration either way

    with pytest.raises(NcdBenchError, match="privileged must be True or False, got 'no'"):
        plan_context(Unsure(), object(), np.random.default_rng(0))


def test_the_runner_and_the_ap_evaluation_withhold_the_scene(
    third_party_policies: None, tmp_path: Path
) -> None:
    from ncd_bench.evaluation import evaluate_ap_task
    from ncd_bench.runner import run_benchmark

    with pytest.raises(PrivilegedAccessError, match="'_test-peeks'"):
        run_benchmark("smoke", ["_test-peeks"], tmp_path / "bench", progress=False, scenes=1)
    with pytest.raises(PrivilegedAccessError, match="'_test-peeks'"):
        evaluate_ap_task("smoke", ["_test-peeks"], tmp_path / "ap", scenes=1, progress=False)
    report = evaluate_ap_task(
        "smoke", ["_test-declared-peek"], tmp_path / "ap", scenes=1, progress=False
    )
    assert report["privileged"] == ["_test-declared-peek"]
    assert "| _test-declared-peek (privileged) |" in (tmp_path / "ap" / "ap.md").read_text()
