"""The learned policies (models/policy.py): names, weights, and how they plan."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import needs_weights

from ncd_bench.config import load_task
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.grasp import GraspBatch
from ncd_bench.gripper import FINGER_LENGTH
from ncd_bench.models.network import NCDGraspNet, save_model


def test_policy_names_with_weights(tmp_path: Path) -> None:
    from ncd_bench.models.policy import LearnedPolicy
    from ncd_bench.policies import available_policies, make_policy

    assert {"ncd", "grasp-only", "ncd-refine"} <= set(available_policies())
    path = tmp_path / "m.pt"
    save_model(path, NCDGraspNet())
    p = make_policy(f"grasp-only@{path}")
    assert isinstance(p, LearnedPolicy) and not p.use_ncd and p.weights == path
    assert not p.housing_check
    h = make_policy(f"ncd-housing@{path}")
    assert isinstance(h, LearnedPolicy) and h.use_ncd and h.housing_check
    from ncd_bench.models.policy import SHIPPED_BODY_WEIGHTS

    b = make_policy("ncd-body")
    assert isinstance(b, LearnedPolicy) and b.use_ncd and b.weights == SHIPPED_BODY_WEIGHTS
    assert not b.housing_check
    from ncd_bench.models.policy import SHIPPED_EVIDENCE_WEIGHTS

    e = make_policy("ncd-evidence")
    assert isinstance(e, LearnedPolicy) and e.use_ncd and e.weights == SHIPPED_EVIDENCE_WEIGHTS
    r = make_policy(f"ncd-refine@{path}")  # keeps its refinement steps
    assert isinstance(r, LearnedPolicy) and r.inference.refine_steps > 0 and r.weights == path
    with pytest.raises(NcdBenchError, match="no weights file"):
        make_policy(f"ncd@{tmp_path / 'missing.pt'}")


@needs_weights
@pytest.mark.slow
def test_learned_policies_run_through_the_runner_and_the_env(tmp_path: Path) -> None:
    import gymnasium as gym

    from ncd_bench.runner import run_benchmark

    out = tmp_path / "bench"
    run_benchmark("smoke", ["ncd", "grasp-only"], out, progress=False, scenes=1)
    report = (out / "report.md").read_text()
    assert "| ncd |" in report and "| grasp-only |" in report

    import ncd_bench.envs  # noqa: F401  (registers NCDGrasp-v0)
    from ncd_bench.fusion import PointCloud
    from ncd_bench.observation import Observation
    from ncd_bench.policies import PlanContext, make_policy

    env = gym.make("NCDGrasp-v0", task="smoke")
    obs, _ = env.reset(seed=0)
    mask = obs["mask"] == 1
    cloud = PointCloud(points=obs["points"][mask], normals=obs["normals"][mask])
    grasps = make_policy("ncd").plan(
        Observation(views=(), intrinsics=None, cloud=cloud),
        PlanContext(rng=np.random.default_rng(0)),
    )
    assert len(grasps) > 0
    obs, reward, terminated, truncated, info = env.step(grasps.to_array()[0].astype(np.float32))
    assert "outcome" in info
    env.close()


@needs_weights
def test_the_plan_is_the_same_whatever_torchs_thread_count() -> None:
    """torch splits its sums by thread, so the same observation planned on 1 and on 2 threads
    used to differ in the last bits; the learned policy plans on PLAN_THREADS whatever its
    caller set, and gives the caller's count back."""
    from ncd_bench.models.policy import LearnedPolicy
    from ncd_bench.policies import PlanContext
    from ncd_bench.scene import generate_scene
    from ncd_bench.wrist_camera import WristCamera

    task = load_task("smoke")
    scene = generate_scene(task, task.protocol.scene_seed(0))
    with WristCamera(scene, rgb=False) as camera:
        obs = camera.capture(np.random.default_rng(0))
    policy = LearnedPolicy(name="ncd")
    previous = torch.get_num_threads()
    # and it draws nothing from the global generators, which no runner seeds (loading the
    # weights does: the network's initialisation, which the weights then overwrite)
    assert policy.model is not None
    torch_rng, numpy_rng = torch.random.get_rng_state(), np.random.get_state()
    plans = {}
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            plans[threads] = policy.plan(obs, PlanContext(rng=np.random.default_rng(1)))
            assert torch.get_num_threads() == threads
    finally:
        torch.set_num_threads(previous)
    assert len(plans[1]) > 0
    np.testing.assert_array_equal(plans[1].to_array(), plans[2].to_array())
    np.testing.assert_array_equal(plans[1].scores, plans[2].scores)
    assert torch.equal(torch.random.get_rng_state(), torch_rng)
    assert repr(np.random.get_state()) == repr(numpy_rng)


@needs_weights
def test_learned_policy_does_not_repeat_a_failed_grasp(shard: dict[str, np.ndarray]) -> None:
    from types import SimpleNamespace

    from ncd_bench.fusion import PointCloud
    from ncd_bench.models.policy import LearnedPolicy
    from ncd_bench.policies import PlanContext

    # the policy reads only the observation's fused cloud
    obs = SimpleNamespace(cloud=PointCloud(shard["points"], shard["normals"]))
    policy = LearnedPolicy(name="ncd")
    first = policy.plan(obs, PlanContext(rng=np.random.default_rng(0)))
    again = policy.plan(obs, PlanContext(rng=np.random.default_rng(0), failed=first[:1]))
    assert len(again) < len(first)
    assert not again.near(first[:1]).any()  # the failed grasp and its neighbours are gone
    # nothing else left: the full ranking rather than no grasp
    blocked = policy.plan(obs, PlanContext(rng=np.random.default_rng(0), failed=first))
    assert len(blocked) == len(first)


@needs_weights
def test_housing_check_drops_grasps_with_points_in_the_palm_housing(
    shard: dict[str, np.ndarray],
) -> None:
    from types import SimpleNamespace

    from ncd_bench.collision import housing_collisions
    from ncd_bench.fusion import PointCloud
    from ncd_bench.models.policy import LearnedPolicy
    from ncd_bench.policies import PlanContext

    def plan(policy: LearnedPolicy, points: np.ndarray, normals: np.ndarray) -> GraspBatch:
        obs = SimpleNamespace(cloud=PointCloud(points, normals))
        return policy.plan(obs, PlanContext(rng=np.random.default_rng(0)))

    ncd = LearnedPolicy(name="ncd")
    best = plan(ncd, shard["points"], shard["normals"])[:1]
    # A neighbour beside the finger plane: a slab of points in the best grasp's housing
    # (4-8 cm behind its palm face, 2-3 cm off the plane), outside the paper's 2 cm GSR.
    grid = np.stack(np.meshgrid(*[np.linspace(0, 1, 6)] * 3, indexing="ij"), -1).reshape(-1, 3)
    local = np.column_stack(
        [
            best.depths[0] - FINGER_LENGTH - 0.04 - 0.04 * grid[:, 0],
            -0.03 + 0.06 * grid[:, 1],
            0.02 + 0.01 * grid[:, 2],
        ]
    )
    wall = local @ best.rotations()[0].T + best.centers[0]
    points = np.concatenate([shard["points"], wall])
    normals = np.concatenate([shard["normals"], np.tile([0.0, 0.0, 1.0], (len(wall), 1))])
    plain = plan(ncd, points, normals)
    kept = plan(LearnedPolicy(name="ncd-housing", housing_check=True), points, normals)
    blocked = housing_collisions(points, plain) > 0
    assert blocked.any() and not blocked.all()  # the scene tests both branches
    assert np.array_equal(kept.to_array(), plain[~blocked].to_array())  # same order, minus those


@needs_weights
def test_learned_policy_proposes_nothing_below_its_score_threshold(
    shard: dict[str, np.ndarray],
) -> None:
    from types import SimpleNamespace

    from ncd_bench.fusion import PointCloud
    from ncd_bench.models.policy import LearnedPolicy
    from ncd_bench.policies import PlanContext

    obs = SimpleNamespace(cloud=PointCloud(shard["points"], shard["normals"]))
    every = LearnedPolicy(name="ncd", min_score=0.0).plan(
        obs, PlanContext(rng=np.random.default_rng(0))
    )
    kept = LearnedPolicy(name="ncd").plan(obs, PlanContext(rng=np.random.default_rng(0)))
    assert len(kept) and (kept.scores >= 0.05).all()
    np.testing.assert_array_equal(kept.to_array(), every[every.scores >= 0.05].to_array())
    top = LearnedPolicy(name="ncd", min_score=1.0).plan(
        obs, PlanContext(rng=np.random.default_rng(0))
    )
    assert len(top) == int((every.scores >= 1.0).sum())
    with pytest.raises(NcdBenchError, match="min_score"):
        LearnedPolicy(name="ncd", min_score=float("nan"))
