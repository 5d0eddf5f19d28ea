"""The sim-oracle: label grasps tried in a copy of the simulation, the real scene untouched."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import mujoco
import numpy as np
import pytest

from ncd_bench.config import load_task
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.executor import ExecutorConfig, GraspOutcome, execute_grasp
from ncd_bench.grasp import GraspBatch
from ncd_bench.observation import Observation
from ncd_bench.policies import (
    LabelOraclePolicy,
    PlanContext,
    is_privileged,
    make_policy,
    plan_context,
)
from ncd_bench.scene import Scene, generate_scene
from ncd_bench.sim_oracle import MAX_SIM_TRIES, SimOraclePolicy, trials_until_lift
from ncd_bench.wrist_camera import WristCamera

#: Height of the decoy grasp above the first object's centre [m]: the fingers close on air.
DECOY_HEIGHT = 0.15


@dataclass
class DecoyFirst:
    """The label oracle's grasps behind a decoy that closes on nothing (straight down, above
    the first object), so that the sim-oracle has to find the lift further down the ranking."""

    privileged: ClassVar[bool] = True
    name: str = "_test-decoy-first"
    labels: LabelOraclePolicy = field(default_factory=LabelOraclePolicy)

    def plan(self, observation: Observation, context: PlanContext) -> GraspBatch:
        ranked = self.labels.plan(observation, context)
        T = next(iter(context.scene.object_poses().values()))
        above = T[:3, 3] + [0.0, 0.0, DECOY_HEIGHT]
        decoy = GraspBatch.from_array([[*above, 0.0, 0.0, -1.0, 0.0, 0.04, 0.02]])
        top = float(np.max(ranked.scores)) + 1.0
        return GraspBatch.concatenate([decoy.with_scores([top]), ranked])


def _state(scene: Scene) -> dict[str, Any]:
    """Everything of the simulation state that planning must leave as it was."""
    data = scene.data
    return {
        "time": float(data.time),
        "qpos": data.qpos.copy(),
        "qvel": data.qvel.copy(),
        "ctrl": data.ctrl.copy(),
        "act": data.act.copy(),
        "poses": {body: T.copy() for body, T in scene.object_poses().items()},
        "removed": set(scene.removed),
    }


def _assert_same_state(before: dict[str, Any], after: dict[str, Any]) -> None:
    assert after["time"] == before["time"] and after["removed"] == before["removed"]
    for key in ("qpos", "qvel", "ctrl", "act"):
        np.testing.assert_array_equal(after[key], before[key], err_msg=key)
    assert after["poses"].keys() == before["poses"].keys()
    for body, T in before["poses"].items():
        np.testing.assert_array_equal(after["poses"][body], T, err_msg=body)


@pytest.fixture(scope="module")
def planned() -> dict[str, Any]:
    """The smoke task's first scene, planned by a sim-oracle whose ranking starts with a decoy;
    the scene's state before and after planning."""
    task = load_task("smoke")
    seed = task.protocol.scene_seed(0)
    scene = generate_scene(task, seed)
    with WristCamera(scene, rgb=False) as camera:
        observation = camera.capture(np.random.default_rng([seed, 0, 0]))
    policy = SimOraclePolicy(candidates=DecoyFirst())
    # the ranking the policy sees: the labels' sampling draws from the context's generator
    ranked = policy.candidates.plan(
        observation, plan_context(policy, scene, np.random.default_rng([seed, 0, 1]))
    )
    before = _state(scene)
    grasps = policy.plan(
        observation, plan_context(policy, scene, np.random.default_rng([seed, 0, 1]))
    )
    return {
        "scene": scene,
        "seed": seed,
        "observation": observation,
        "ranked": ranked,
        "grasps": grasps,
        "before": before,
        "after": _state(scene),
    }


def test_the_sim_oracle_is_privileged_and_registered() -> None:
    policy = make_policy("sim-oracle")
    assert isinstance(policy, SimOraclePolicy) and is_privileged(policy)
    assert policy.max_tries == MAX_SIM_TRIES
    assert isinstance(policy.candidates, LabelOraclePolicy)


def test_planning_leaves_the_real_scene_as_it_was(planned: dict[str, Any]) -> None:
    _assert_same_state(planned["before"], planned["after"])


def test_the_lift_found_in_the_copy_comes_first_then_the_label_order(
    planned: dict[str, Any],
) -> None:
    ranked, grasps = planned["ranked"], planned["grasps"]
    assert len(grasps) == len(ranked)
    rows = [tuple(r) for r in grasps.to_array()]
    # the decoy (ranked first) closed on nothing in the copy, so something else leads now
    assert rows[0] != tuple(ranked.to_array()[0])
    lifted = [tuple(r) for r in ranked.to_array()].index(rows[0])
    rest = [r for i, r in enumerate(ranked.to_array()) if i != lifted]
    np.testing.assert_array_equal(grasps.to_array()[1:], rest)
    assert np.all(np.diff(grasps.scores) <= 0)  # still best first by score


def test_the_first_grasp_lifts_for_real_as_it_did_in_the_copy(planned: dict[str, Any]) -> None:
    scene, grasps = planned["scene"], planned["grasps"]
    _assert_same_state(planned["before"], _state(scene))  # no other test moved the scene
    (_, in_copy), *_ = trials_until_lift(scene, grasps, ExecutorConfig(), max_tries=1)
    saved = mujoco.MjData(scene.model)
    mujoco.mj_copyData(saved, scene.model, scene.data)
    try:
        real = execute_grasp(scene, grasps[0], ExecutorConfig())
    finally:  # the scene back as planned, for the module's other tests
        mujoco.mj_copyData(scene.data, scene.model, saved)
        mujoco.mj_forward(scene.model, scene.data)
    assert real.success, real.to_dict()
    # deterministic given the state: the same attempt, to the last digit (wall time aside)
    timing = ("wall_time",)
    assert {k: v for k, v in real.to_dict().items() if k not in timing} == {
        k: v for k, v in in_copy.to_dict().items() if k not in timing
    }


def test_without_a_lift_within_the_cap_the_label_order_is_kept(planned: dict[str, Any]) -> None:
    scene, seed, ranked = planned["scene"], planned["seed"], planned["ranked"]
    trials = trials_until_lift(scene, ranked, ExecutorConfig(), max_tries=1)
    assert [(rank, r.outcome) for rank, r in trials] == [(0, GraspOutcome.EMPTY)]
    # the policy: one try, the decoy's, so the ranking comes back as it was
    policy = SimOraclePolicy(candidates=DecoyFirst(), max_tries=1)
    context = plan_context(policy, scene, np.random.default_rng([seed, 0, 1]))
    kept = policy.plan(planned["observation"], context)
    np.testing.assert_array_equal(kept.to_array(), ranked.to_array())
    with pytest.raises(NcdBenchError, match="max_tries must be >= 1"):
        trials_until_lift(scene, ranked, ExecutorConfig(), max_tries=0)


def test_the_sim_oracle_needs_the_scene(planned: dict[str, Any]) -> None:
    context = PlanContext(rng=np.random.default_rng(0), scene=None)
    with pytest.raises(NcdBenchError, match="needs the simulated scene"):
        SimOraclePolicy().plan(planned["observation"], context)


def test_candidates_without_force_closure_come_after_every_label_good_grasp() -> None:
    """sim-oracle's candidates: the label-good grasps first, in the label oracle's own order,
    then collision-free, non-empty grasps the labels reject for force closure; none of either
    collides with the true geometry."""
    task = load_task("smoke")
    seed = task.protocol.scene_seed(0)
    scene = generate_scene(task, seed)
    with WristCamera(scene, rgb=False) as camera:
        observation = camera.capture(np.random.default_rng(0))

    def plan(policy):
        return policy.plan(observation, plan_context(policy, scene, np.random.default_rng(3)))

    good = plan(LabelOraclePolicy())
    widened = plan(LabelOraclePolicy(include_without_closure=True))
    assert len(widened) > len(good) > 0
    np.testing.assert_allclose(widened.array[: len(good)], good.array, atol=1e-12)
    assert widened.scores[len(good) :].max() < good.scores.min()
    assert not scene.geometry().collides(widened).any()
    assert SimOraclePolicy().candidates.include_without_closure


def test_a_scene_without_candidates_is_labelled_again_densely(monkeypatch) -> None:
    """dense_retry: an empty first labelling is redone at half the point spacing, all views."""
    import dataclasses

    import ncd_bench.policies as policies_module

    calls: list = []
    real = policies_module.label_scene

    found: list = []

    def counting(geometry, cfg, rng):
        calls.append(cfg)
        if found:  # the dense relabelling: the first labels again (their cost is not the point)
            return found[0]
        found.append(real(geometry, cfg, rng))
        # the first labelling finds nothing: every candidate collides
        return dataclasses.replace(found[0], collision=np.ones(len(found[0].grasps), bool))

    monkeypatch.setattr(policies_module, "label_scene", counting)
    task = load_task("smoke")
    scene = generate_scene(task, task.protocol.scene_seed(0))
    with WristCamera(scene, rgb=False) as camera:
        observation = camera.capture(np.random.default_rng(0))
    policy = LabelOraclePolicy(dense_retry=True)
    grasps = policy.plan(observation, plan_context(policy, scene, np.random.default_rng(3)))
    assert len(grasps) > 0 and len(calls) == 2
    assert calls[1].point_spacing == policy.point_spacing / 2 and calls[1].views_per_point is None
