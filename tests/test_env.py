"""NCDGrasp-v0 follows the Gymnasium API: check_env, seeding, vector envs, clear errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ncd_bench  # noqa: F401  (registers NCDGrasp-v0)
from ncd_bench.envs.ncd_grasp import NCDGraspEnv
from ncd_bench.executor import GraspOutcome

KW = {"task": "smoke", "max_points": 4000}


def test_make_and_check_env() -> None:
    env = gym.make("NCDGrasp-v0", **KW)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_reset_with_the_same_seed_is_reproducible() -> None:
    env = NCDGraspEnv(**KW)
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    c, _ = env.reset(seed=4)
    assert not np.array_equal(a["points"], c["points"])
    env.close()


def test_a_step_reports_the_outcome_in_info() -> None:
    env = NCDGraspEnv(**KW)
    obs, info = env.reset(seed=0)
    assert obs["mask"].sum() > 100 and info["objects_left"] == 3
    # Straight down onto the highest observed point.
    pts = obs["points"][obs["mask"] == 1]
    top = pts[np.argmax(pts[:, 2])]
    action = np.array([*top[:2], top[2] - 0.01, 0, 0, -1, 0.0, 0.08, 0.02], dtype=np.float32)
    obs, reward, terminated, truncated, info = env.step(action)
    # it lifts the object it aims at, which leaves the table
    assert info["success"] and info["outcome"] == "success" and reward == 1.0, info
    assert info["reason"] == GraspOutcome.SUCCESS.reason
    assert info["grasped_object"] == info["target_object"] is not None
    assert (info["objects_left"], info["attempt"], info["grasp_rank"]) == (2, 1, 0)
    np.testing.assert_allclose(info["grasp"], action, atol=1e-6)  # the action, as executed
    assert not terminated and not truncated and info["stop_reason"] is None
    assert obs["depth"].shape == env.observation_space["depth"].shape
    # The same spot with the fingertips 3 cm into the table: the exact check flags it.
    into_table = np.array([*top[:2], 0.0, 0, 0, -1, 0.0, 0.05, 0.03], dtype=np.float32)
    info = env.step(into_table)[4]
    assert info["gsr_collision"] is True
    env.close()


@pytest.mark.parametrize(
    "action, message",
    [
        ([0, 0, 0.05, 0, 0, 0, 0, 0.05, 0.02], "zero length"),
        ([0, 0, np.nan, 0, 0, -1, 0, 0.05, 0.02], "NaN"),
        ([0, 0, 0.05], r"shape \(9,\)"),
        ([[0, 0, 0.05], [0, 0, -1], [0, 0.05, 0.02]], r"shape \(9,\)"),  # 9 entries, not (M, 9)
        ([5, 0, 0.05, 0, 0, -1, 0, 0.05, 0.02], r"entry 0 \(x\)"),  # off the workspace
        ([0, 0, 0.05, 0, 0, -1, 0, -0.01, 0.02], r"entry 7 \(w\)"),  # was clipped silently
        ([0, 0, 0.05, 0, 0, -1, 4.0, 0.05, 0.02], r"entry 6 \(phi\)"),
        ([0, 0, 0.05, 0, 0, -100, 0, 0.05, 0.02], r"entry 5 \(v_z\)"),
    ],
)
def test_bad_actions_raise(action, message) -> None:
    env = NCDGraspEnv(**KW)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(np.array(action, dtype=np.float32))
    env.close()


@pytest.mark.parametrize("mode, ndim", [("rgb_array", 3), ("depth_array", 2)])
def test_render_modes(mode: str, ndim: int) -> None:
    env = NCDGraspEnv(render_mode=mode, **KW)
    env.reset(seed=0)
    frame = env.render()
    assert frame is not None and frame.ndim == ndim and frame.shape[:2] == (480, 640)
    env.close()


def test_sync_vector_env() -> None:
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("NCDGrasp-v0", **KW) for _ in range(2)])
    obs, _ = envs.reset(seed=[0, 1])
    assert obs["points"].shape == (2, 4000, 3)
    envs.close()


@pytest.mark.slow
def test_async_vector_env() -> None:
    # "spawn": a forked child inherits the parent's EGL state and hangs; spawned ones start clean.
    envs = gym.vector.AsyncVectorEnv(
        # "ncd_bench:" makes Gymnasium import the package (and so register the env) in the child.
        [lambda: gym.make("ncd_bench:NCDGrasp-v0", **KW) for _ in range(2)],
        context="spawn",
    )
    obs, _ = envs.reset(seed=[0, 1])
    assert obs["points"].shape == (2, 4000, 3)
    envs.close()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"max_attempts": 0}, "max_attempts"),
        ({"max_attempts": 1.5}, "max_attempts"),
        ({"max_points": -5}, "max_points"),
        ({"collision_penalty": float("nan")}, "collision_penalty"),
        ({"collision_penalty": -1.0}, "collision_penalty"),
        ({"backend": "bogus"}, "backend"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_bad_arguments_raise_at_construction(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        NCDGraspEnv(task="smoke", **kwargs)


def test_a_failed_reset_leaves_no_episode() -> None:
    from dataclasses import replace

    from ncd_bench.config import load_task
    from ncd_bench.exceptions import UnreachableError

    task = load_task("smoke")
    far = task.replace(camera=replace(task.camera, view_radius=3.0))  # views out of reach
    env = NCDGraspEnv(task=far, max_points=4000)
    with pytest.raises(UnreachableError):
        env.reset(seed=0)
    with pytest.raises(Exception, match="reset"):
        env.step(env.action_space.sample())
    env.close()


@pytest.mark.parametrize("penalty", [0.0, 0.5])
def test_the_reward_is_success_less_the_penalty_of_an_attempt_that_collided(
    penalty: float,
) -> None:
    env = NCDGraspEnv(collision_penalty=penalty, **KW)
    obs, _ = env.reset(seed=0)
    # At the table's centre, beside scene 0's objects, the fingertips 3 cm into the table: the
    # palm and fingers hit the table on the approach, and the fingers close on nothing.
    into_table = np.array([0, 0, 0.0, 0, 0, -1, 0.0, 0.05, 0.03], dtype=np.float32)
    obs, reward, _, _, info = env.step(into_table)
    assert info["collided"] and info["collisions"] >= 1 and info["outcome"] == "empty", info
    assert (reward, info["reward_success"], info["reward_collision"]) == (-penalty, 0.0, -penalty)
    if penalty == 0.0:  # no penalty is a plain zero, not -0.0
        assert str(reward) == "0.0" and str(info["reward_collision"]) == "0.0"
    # Straight down onto the highest observed point: lifts that object, touching nothing else.
    pts = obs["points"][obs["mask"] == 1]
    top = pts[np.argmax(pts[:, 2])]
    onto_top = np.array([*top[:2], top[2] - 0.01, 0, 0, -1, 0.0, 0.08, 0.02], dtype=np.float32)
    _, reward, _, _, info = env.step(onto_top)
    assert info["success"] and not info["collided"], info
    assert (reward, info["reward_success"], info["reward_collision"]) == (1.0, 1.0, 0.0)
    env.close()


def test_close_ends_the_episode() -> None:
    env = NCDGraspEnv(render_mode="depth_array", **KW)
    obs, _ = env.reset(seed=0)
    assert env.observation_space["points"].contains(obs["points"])
    assert env.render() is not None
    env.close()
    assert env.render() is None
    with pytest.raises(Exception, match="reset"):
        env.step(np.array([0, 0, 0.05, 0, 0, -1, 0, 0.05, 0.02], dtype=np.float32))


def test_the_env_executes_with_its_tasks_executor_section(monkeypatch: pytest.MonkeyPatch) -> None:
    from dataclasses import replace

    from ncd_bench import episode
    from ncd_bench.config import load_task
    from ncd_bench.executor import AttemptResult, GraspOutcome

    task = load_task("smoke")
    task = task.replace(executor=replace(task.executor, success_height=0.15, hold_time=2.0))
    used = []

    def record_config(scene, grasp, cfg, on_step=None):
        used.append(cfg)
        return AttemptResult(GraspOutcome.EMPTY)

    monkeypatch.setattr(episode, "execute_grasp", record_config)
    env = NCDGraspEnv(task=task, max_points=4000)
    env.reset(seed=0)
    env.step(np.array([0, 0, 0.05, 0, 0, -1, 0, 0.05, 0.02], dtype=np.float32))
    env.close()
    assert used == [task.executor]


def _bench_outcomes(records: list[dict]) -> list[tuple]:
    """What an attempt did, as results.jsonl says: the keys the env's info reports too."""
    return [
        (r["scene"], r["attempt"], r["outcome"], r["target_name"], r["grasp_rank"], r["grasp"])
        for r in records
    ]


@pytest.mark.parametrize(
    "policy_name, max_consecutive_failures",
    [("antipodal", 0), ("random", 1)],  # random fails, so the stop after failures is exercised
)
def test_a_policy_through_the_env_reproduces_the_bench(
    policy_name: str, max_consecutive_failures: int
) -> None:
    from dataclasses import replace

    from ncd_bench.config import load_task
    from ncd_bench.grasp import GraspBatch
    from ncd_bench.policies import make_policy
    from ncd_bench.runner import SceneJob, rounded_grasp, run_scene

    task = load_task("smoke")
    task = task.replace(
        protocol=replace(task.protocol, max_consecutive_failures=max_consecutive_failures)
    )
    scenes = range(task.protocol.scenes)
    # run_scene's records are results.jsonl's lines
    bench = [r for i in scenes for r in run_scene(SceneJob(task, policy_name, i))]
    env = gym.make("NCDGrasp-v0", task=task, max_points=4000)
    through_env = []
    for i in scenes:
        policy = make_policy(policy_name)  # a fresh policy per scene, as the bench's jobs
        _, info = env.reset(options={"scene_index": i})
        assert info["seed"] == task.protocol.scene_seed(i)
        done = False
        while not done:
            grasps = env.unwrapped.plan(policy)
            _, _, terminated, truncated, info = env.step(grasps.array)
            grasp = info["grasp"]
            through_env.append(
                (
                    i,
                    info["attempt"] - 1,
                    info["outcome"],
                    info["target_object"],
                    info["grasp_rank"],
                    None if grasp is None else rounded_grasp(GraspBatch.from_array(grasp[None])),
                )
            )
            done = terminated or truncated
    env.close()
    assert through_env == _bench_outcomes(bench)
    if max_consecutive_failures:
        assert any(r["attempt"] == 0 and not r["success"] for r in bench)  # the rule fired


def test_reset_selects_the_tasks_scene_by_index() -> None:
    from ncd_bench.config import load_task

    env = NCDGraspEnv(**KW)
    seed = load_task("smoke").protocol.scene_seed(1)
    a, info = env.reset(options={"scene_index": 1})
    assert info == {"objects_left": 3, "seed": seed, "scene_index": 1}
    b, _ = env.reset(seed=seed)
    np.testing.assert_array_equal(a["points"], b["points"])
    env.reset(seed=seed, options={"scene_index": 1})  # the same scene named twice is fine
    with pytest.raises(ValueError, match="two scenes"):
        env.reset(seed=seed + 1, options={"scene_index": 1})
    with pytest.raises(ValueError, match="scene_index"):
        env.reset(options={"scene_index": -1})
    with pytest.raises(ValueError, match="valid: scene_index"):
        env.reset(options={"scene": 1})
    env.close()


def test_a_ranked_list_is_tried_for_reachability_in_order(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from dataclasses import replace

    from ncd_bench import episode
    from ncd_bench.config import load_task
    from ncd_bench.executor import AttemptResult, GraspOutcome

    task = load_task("smoke")
    task = task.replace(
        protocol=replace(task.protocol, attempts_per_scene=5, max_consecutive_failures=2)
    )
    widths = []

    def first_two_unreachable(scene, grasp, cfg, on_step=None):
        widths.append(float(grasp.widths[0]))
        if len(widths) % 3 in (1, 2):
            return AttemptResult(GraspOutcome.UNREACHABLE)
        return AttemptResult(GraspOutcome.EMPTY)

    monkeypatch.setattr(episode, "execute_grasp", first_two_unreachable)
    env = NCDGraspEnv(task=task, max_points=4000)
    env.reset(seed=0)
    ranked = np.array([[0, 0, 0.05, 0, 0, -1, 0, w, 0.02] for w in (0.01, 0.02, 0.03, 0.04)])
    info = env.step(ranked)[4]
    assert widths == [0.01, 0.02, 0.03] and info["grasp_rank"] == 2
    assert info["grasp"][7] == 0.03 and info["stop_reason"] is None
    _, _, terminated, truncated, info = env.step(ranked)
    # two failures in a row end the scene, as the bench's max_consecutive_failures does
    assert (terminated, truncated, info["stop_reason"]) == (False, True, "consecutive_failures")
    # an empty list executes nothing
    env.reset(seed=0)
    info = env.step(np.zeros((0, 9)))[4]
    assert info["outcome"] == "no_grasp" and info["grasp_rank"] is None
    with pytest.raises(ValueError, match=r"action row 1 entry 7 \(w\)"):
        env.step(np.array([ranked[0], [0, 0, 0.05, 0, 0, -1, 0, 0.5, 0.02]]))


def test_no_grasp_after_a_failure_ends_the_scene_on_no_grasp(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """VGN's loop ends a round when the planner finds nothing, whatever came before: the reason
    is ``no_grasp``, although the attempt also makes a second failure in a row."""
    from dataclasses import replace

    from ncd_bench import episode
    from ncd_bench.config import load_task
    from ncd_bench.executor import AttemptResult, GraspOutcome

    task = load_task("smoke")
    task = task.replace(
        protocol=replace(task.protocol, attempts_per_scene=5, max_consecutive_failures=2)
    )
    monkeypatch.setattr(
        episode, "execute_grasp", lambda *args, **kw: AttemptResult(GraspOutcome.EMPTY)
    )
    env = NCDGraspEnv(task=task, max_points=4000)
    env.reset(seed=0)
    assert env.step(np.array([[0, 0, 0.05, 0, 0, -1, 0, 0.04, 0.02]]))[4]["stop_reason"] is None
    _, _, terminated, truncated, info = env.step(np.zeros((0, 9)))
    assert (terminated, truncated, info["stop_reason"]) == (False, True, "no_grasp")
    env.close()
    env.close()
