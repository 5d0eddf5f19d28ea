"""``NCDGrasp-v0``: clutter grasping with a UR10 + 2F-85 as a Gymnasium environment."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ncd_bench.camera_model import colorize_depth
from ncd_bench.config import TaskConfig, load_task
from ncd_bench.episode import OBSERVATION_SUBSAMPLE_STREAM, Episode, attempt_rng, objects_on_table
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.grasp import GraspBatch
from ncd_bench.gripper import DEPTH_RANGE, MAX_WIDTH
from ncd_bench.observation import Observation
from ncd_bench.policy_api import Policy
from ncd_bench.rendering import RENDER_BACKENDS
from ncd_bench.robot import WRIST_CAMERA_NAME
from ncd_bench.scene import Scene, generate_scene, load_task_assets
from ncd_bench.wrist_camera import WristCamera

#: What each action entry is, for error messages.
ACTION_NAMES = ("x", "y", "z", "v_x", "v_y", "v_z", "phi", "w", "d")
#: The keys ``reset``'s ``options`` accepts.
RESET_OPTIONS = ("scene_index",)


class NCDGraspEnv(gym.Env):
    """Grasp objects one at a time out of a clutter pile, from fused wrist-camera depth.

    Each step is one grasp attempt: the agent picks a grasp G = (x, v, phi, w, d), or a ranked
    list of them, the UR10 + 2F-85 executes it (the first the arm can reach) with physics as the
    task's ``executor`` section says (pre-grasp, straight approach, close, lift, hold; by default
    lift 0.2 m, hold 1 s, success at 0.1 m, collisions during transit and approach at >= 0.5 N),
    a successfully lifted object is removed, and the scene is re-imaged. The attempts are those
    of ``ncd-bench bench``: both run :class:`~ncd_bench.episode.Episode`.

    ## Action Space
    ``Box(9,)`` float32, the grasp G of the paper's eq. 1 in the world frame (table top z = 0):

    | index | meaning | unit | bounds |
    |---|---|---|---|
    | 0-2 | grasp centre x, y, z (midway between the pads) | m | the camera workspace |
    | 3-5 | approach vector v (normalized by the env) | - | [-1, 1] |
    | 6 | in-plane rotation phi (see ``ncd_bench.grasp``) | rad | [-pi, pi] |
    | 7 | opening width w | m | [0, 0.085] |
    | 8 | depth d (fingertips at +d along v) | m | [0, 0.05] |

    ``step`` also takes a ranked list, an ``(M, 9)`` array of such grasps best first (``M >= 0``;
    ``GraspBatch.array``, e.g. ``env.unwrapped.plan(policy).array``): the first
    ``MAX_REACHABILITY_TRIES`` (20) rows are tried in order and the first the arm can reach is
    executed, as the benchmark does; none reachable, or ``M = 0``, is a ``no_grasp`` attempt.
    ``action_space`` stays the single grasp: what RL agents and ``check_env`` sample, with the
    same bounds per row, and no padding or validity mask for a list whose length varies from
    plan to plan (a ranked list is outside ``action_space.contains``, by design).

    An action of another shape, with a NaN/inf entry (in any row), outside these bounds (compared
    in float32; ``np.clip(a, env.action_space.low, env.action_space.high)`` makes one fit) or with
    a zero-length approach vector raises ``ValueError`` naming the row and entry: nothing is
    clipped or run silently.

    ## Observation Space
    ``Dict``:

    | key | shape | dtype | meaning |
    |---|---|---|---|
    | ``points`` | (max_points, 3) | float32 | fused cloud, world frame [m], zero-padded |
    | ``normals`` | (max_points, 3) | float32 | outward unit normals, zero-padded |
    | ``mask`` | (max_points,) | int8 | 1 where ``points`` holds a real point |
    | ``depth`` | (views, H, W) | float32 | z-depth per view [m], 0 = no return |
    | ``intrinsics`` | (4,) | float32 | fx, fy, cx, cy [px] |
    | ``T_world_camera`` | (views, 4, 4) | float32 | camera poses, OpenCV convention |

    When the fused cloud has more than ``max_points`` points, a seeded random subset is kept.
    The cloud is cropped to the task's ``camera.workspace``, which bounds ``points``.
    ``env.unwrapped.observation`` is the whole :class:`~ncd_bench.observation.Observation` (every
    point, float64), what the benchmark's policies plan on.

    ## Rewards
    1 for a successful grasp, else 0, minus ``collision_penalty`` when the attempt collided
    (default 0). The terms are in ``info`` (``reward_success``, ``reward_collision``).

    ## Starting State
    A scene of the task (``objects.count`` objects settled on the table),
    ``generate_scene(task, seed)`` with ``reset``'s seed, so the same seed gives the same scene.
    ``reset(options={"scene_index": i})`` picks the benchmark's scene ``i`` of the task's split,
    seed ``protocol.scene_seed(i)`` (``protocol.seed + i`` on ``dev``, ``+ TEST_SEED_OFFSET`` on
    ``test``); a ``seed`` given with it must be that seed. Without either, the env's generator
    draws a seed (reported in ``info["seed"]``). ``scene_index`` is the only option.

    ## Episode End
    The benchmark protocol's rules (``info["stop_reason"]``): ``terminated`` when the table is
    clear (``"clear"``; with ``protocol.stop_when_clear``, the default); ``truncated`` after
    ``max_attempts`` attempts (``"attempts"``; default the task's
    ``protocol.attempts_per_scene``), after ``protocol.max_consecutive_failures`` failures in a
    row (``"consecutive_failures"``) or, with that rule on, an attempt that executed nothing
    (``"no_grasp"``); where two hold at once, the first of ``clear``, ``no_grasp``,
    ``consecutive_failures``, ``attempts``. A ``protocol.mode: clutter_removal`` task (``pile``,
    ``packed``) runs VGN's clutter-removal rounds (docs/clutter_removal.md).

    ## Info
    ``reset``: ``objects_left`` (int), ``seed`` (int, the scene's seed) and, when given,
    ``scene_index``.
    ``step``: ``success`` (bool), ``outcome`` and ``reason`` (strings, see ``GraspOutcome``),
    ``collisions`` (int, collision events), ``collided`` (bool), ``gsr_collision`` (bool: the
    paper's exact check C(P, G) of the executed grasp on the true geometry before the attempt,
    what the NCD learns; None when nothing was executed), ``grasped_object`` (the object the
    fingers closed on, also when it slipped, or None), ``target_object`` (the object the grasp
    aimed at, or None), ``grasp_rank`` (the executed row of the action, or None), ``grasp``
    ((9,) float64, the executed grasp, or None), ``objects_left`` (int), ``attempt`` (int,
    attempts done), ``stop_reason`` (see Episode End, None while the scene goes on),
    ``reward_success``, ``reward_collision``.

    ## Reproducing the benchmark
    A policy run through the env gives ``ncd-bench bench``'s ``results.jsonl`` attempts (outcome,
    target, grasp and its rank) for the same task, scenes and render backend: reset each scene
    by index, plan with ``env.unwrapped.plan(policy)`` (the full observation, the attempt's own
    random stream, the scene's failed grasps, as the bench plans) and step the ranked list::

        env = gym.make("NCDGrasp-v0", task="smoke")
        for i in range(env.unwrapped.task.protocol.scenes):
            policy = make_policy("antipodal")  # one per scene, as the bench's jobs
            env.reset(options={"scene_index": i})
            done = False
            while not done:
                grasps = env.unwrapped.plan(policy)
                _, _, terminated, truncated, info = env.step(grasps.array)
                done = terminated or truncated

    Leave ``max_attempts`` at its default for that. The observation dict (subsampled, float32)
    is for agents of one's own: a policy planning on it instead of ``observation`` may choose
    other grasps than in the bench.

    ## Arguments
    ``task`` (name or path of a task YAML, or a ``TaskConfig``; its ``executor`` section runs the
    grasps, as in the benchmark), ``render_mode``
    (``rgb_array`` or ``depth_array``), ``max_points`` (int), ``collision_penalty`` (float),
    ``max_attempts`` (int >= 1, or None), ``backend`` (renderer: auto, egl, osmesa, raycast).
    A bad value raises ``ValueError`` here, before any asset is loaded.

    ## Version History
    - v0: first version. Since issue 21 part 5 it runs the benchmark's attempts: ranked lists,
      ``scene_index``, the consecutive-failure stop, the bench's capture stream (observations
      of a seed differ from before), ``gsr_collision`` of the executed grasp.
    """

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 4}

    def __init__(
        self,
        task: str | TaskConfig = "smoke",
        render_mode: str | None = None,
        max_points: int = 20000,
        collision_penalty: float = 0.0,
        max_attempts: int | None = None,
        backend: str = "auto",
    ) -> None:
        self.task = load_task(task) if isinstance(task, str) else task
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}"
            )
        if not _is_count(max_points):
            raise ValueError(f"max_points must be an integer >= 1, got {max_points!r}")
        if max_attempts is not None and not _is_count(max_attempts):
            raise ValueError(f"max_attempts must be an integer >= 1 or None, got {max_attempts!r}")
        if not (np.isfinite(collision_penalty) and collision_penalty >= 0):
            raise ValueError(
                f"collision_penalty must be a finite number >= 0, got {collision_penalty!r}"
            )
        if backend not in RENDER_BACKENDS:
            raise ValueError(f"backend {backend!r} is not one of {', '.join(RENDER_BACKENDS)}")
        self.render_mode = render_mode
        self.max_points = int(max_points)
        self.collision_penalty = float(collision_penalty)
        self.max_attempts = (
            self.task.protocol.attempts_per_scene if max_attempts is None else int(max_attempts)
        )
        self.backend = backend
        self._pool = load_task_assets(self.task)
        self._scene: Scene | None = None
        self._camera: WristCamera | None = None
        self._episode: Episode | None = None
        self._obs: Observation | None = None
        self._seed = 0

        from ncd_bench.camera_model import intrinsics_preset

        intr = intrinsics_preset(self.task.camera.intrinsics)
        views = self.task.camera.views
        (x0, y0, z0), (x1, y1, z1) = self.task.camera.workspace
        ws_low = np.array([x0, y0, z0], np.float32)[None].repeat(self.max_points, 0)
        ws_high = np.array([x1, y1, z1], np.float32)[None].repeat(self.max_points, 0)
        low = np.array([x0, y0, z0, -1, -1, -1, -np.pi, 0.0, 0.0], dtype=np.float32)
        high = np.array(
            [x1, y1, z1, 1, 1, 1, np.pi, MAX_WIDTH, max(DEPTH_RANGE[1], 0.05)], dtype=np.float32
        )
        self.action_space = spaces.Box(low=low, high=high, dtype=np.float32)
        big = np.float32(10.0)
        self.observation_space = spaces.Dict(
            {
                # the cloud is cropped to the workspace (zero padding lies inside it too)
                "points": spaces.Box(
                    np.minimum(ws_low, 0.0), np.maximum(ws_high, 0.0), (self.max_points, 3)
                ),
                "normals": spaces.Box(-1.0, 1.0, (self.max_points, 3), np.float32),
                "mask": spaces.Box(0, 1, (self.max_points,), np.int8),
                "depth": spaces.Box(
                    0.0, np.float32(intr.max_depth), (views, intr.height, intr.width), np.float32
                ),
                "intrinsics": spaces.Box(0.0, np.float32(1e4), (4,), np.float32),
                "T_world_camera": spaces.Box(-big, big, (views, 4, 4), np.float32),
            }
        )

    # --- gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        scene_index = self._scene_index(options)
        super().reset(seed=seed)
        if scene_index is not None:
            scene_seed = self.task.protocol.scene_seed(scene_index)
            if seed is not None and int(seed) != scene_seed:
                raise ValueError(
                    f"reset(seed={seed}, options={{'scene_index': {scene_index}}}) names two "
                    f"scenes: scene {scene_index} of the task is seed {scene_seed}; pass one"
                )
            self._seed = scene_seed
        elif seed is not None:
            self._seed = int(seed)
        else:
            self._seed = int(self.np_random.integers(0, 2**31 - 1))
        self._close_camera()
        self._scene, self._episode, self._obs = None, None, None
        # Both built before either is kept: a failed reset leaves no half-made episode.
        scene = generate_scene(self.task, self._seed, self._pool)
        camera = WristCamera(scene, backend=self.backend, rgb=self.render_mode == "rgb_array")
        self._scene, self._camera = scene, camera
        self._episode = Episode(
            self.task, scene, self._seed, camera, self.max_attempts, scene_index=scene_index
        )
        obs = self._capture()
        info = {"objects_left": len(objects_on_table(scene)), "seed": self._seed}
        if scene_index is not None:
            info["scene_index"] = scene_index
        return obs, info

    def step(self, action: np.ndarray):
        if self._episode is None:
            raise NcdBenchError("call reset() before step()")
        episode = self._episode
        attempt = episode.attempt(self._grasps(action))
        result = attempt.result
        r_success = 1.0 if result.success else 0.0
        r_collision = -self.collision_penalty if result.collided and self.collision_penalty else 0.0
        stop = episode.stop_reason
        obs = self._capture()
        info = {
            "success": result.success,
            "outcome": result.outcome.value,
            "reason": result.outcome.reason,  # type: ignore[attr-defined]
            "collisions": len(result.collisions),
            "collided": result.collided,
            "gsr_collision": attempt.gsr_collision,
            "grasped_object": episode.object_name(result.grasped_object),
            "target_object": episode.object_name(result.target_object),
            "grasp_rank": attempt.rank,
            "grasp": None if attempt.grasp is None else attempt.grasp.to_array()[0],
            "objects_left": attempt.objects_after,
            "attempt": episode.attempts_done,
            "stop_reason": stop,
            "reward_success": r_success,
            "reward_collision": r_collision,
        }
        terminated = stop == "clear"
        truncated = stop is not None and not terminated
        return obs, r_success + r_collision, terminated, truncated, info

    # --- the benchmark's policies through the env ----------------------------------------------
    @property
    def observation(self) -> Observation:
        """The current attempt's full :class:`~ncd_bench.observation.Observation` (every view
        and the whole fused cloud, in float64), what the benchmark's policies plan on."""
        if self._obs is None:
            raise NcdBenchError("call reset() before reading the observation")
        return self._obs

    def plan(self, policy: Policy) -> GraspBatch:
        """``policy``'s ranked grasps for the current attempt, planned as ``ncd-bench bench``
        plans them (the full observation, the attempt's policy stream, the scene's failed
        grasps, the scene itself only for a privileged policy); pass ``.array`` to ``step``."""
        if self._episode is None:
            raise NcdBenchError("call reset() before plan()")
        return self._episode.plan(policy, self.observation)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None or self._obs is None:
            return None
        view = self._obs.views[0]
        if self.render_mode == "depth_array":
            return view.depth.copy()
        if view.rgb is None:
            return colorize_depth(view.depth, self._obs.intrinsics)
        return view.rgb.copy()

    def close(self) -> None:
        self._close_camera()
        self._scene, self._episode, self._obs = None, None, None

    # --- helpers -----------------------------------------------------------------------------
    def _close_camera(self) -> None:
        if self._camera is not None:
            self._camera.close()
            self._camera = None

    @staticmethod
    def _scene_index(options: dict[str, Any] | None) -> int | None:
        """``options["scene_index"]`` checked (None when not given)."""
        options = {} if options is None else dict(options)
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(
                f"unknown reset option(s) {', '.join(map(repr, unknown))}; valid: "
                f"{', '.join(RESET_OPTIONS)}"
            )
        index = options.get("scene_index")
        if index is None:
            return None
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 0:
            raise ValueError(f"options['scene_index'] must be an integer >= 0, got {index!r}")
        return int(index)

    def _grasps(self, action: Any) -> GraspBatch:
        """The action as a ranked batch, checked entry by entry (see Action Space)."""
        shape = np.shape(action)
        ranked = len(shape) == 2 and shape[1] == len(ACTION_NAMES)
        if shape != (len(ACTION_NAMES),) and not ranked:
            raise ValueError(
                "action must have shape (9,): (x, v, phi, w, d), or (M, 9): M such grasps "
                f"ranked best first, got shape {shape}"
            )
        rows = np.asarray(action, dtype=np.float64).reshape(-1, len(ACTION_NAMES))
        low, high = self.action_space.low, self.action_space.high
        for k, a in enumerate(rows):
            where = f"action row {k}" if ranked else "action"
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{where} contains NaN or inf: {a.tolist()}")
            a32 = a.astype(np.float32)
            bad = np.flatnonzero((a32 < low) | (a32 > high))
            if len(bad):
                i = int(bad[0])
                raise ValueError(
                    f"{where} entry {i} ({ACTION_NAMES[i]}) = {a[i]:g} is outside "
                    f"[{low[i]:g}, {high[i]:g}] (action_space); np.clip(action, "
                    "env.action_space.low, env.action_space.high) makes it fit"
                )
            if np.linalg.norm(a[3:6]) < 1e-9:
                raise ValueError(f"{where}'s approach vector v (entries 3-5) has zero length")
        return GraspBatch.from_array(rows)

    def _capture(self) -> dict[str, np.ndarray]:
        assert self._episode is not None
        obs = self._episode.observe()
        self._obs = obs
        pts, nrm = obs.cloud.points, obs.cloud.normals
        n = len(pts)
        if n > self.max_points:
            rng = attempt_rng(self._seed, self._episode.attempts_done, OBSERVATION_SUBSAMPLE_STREAM)
            keep = np.sort(rng.choice(n, self.max_points, replace=False))
            pts, nrm, n = pts[keep], nrm[keep], self.max_points
        points = np.zeros((self.max_points, 3), np.float32)
        normals = np.zeros((self.max_points, 3), np.float32)
        mask = np.zeros(self.max_points, np.int8)
        points[:n], normals[:n], mask[:n] = pts, np.clip(nrm, -1, 1), 1
        intr = obs.intrinsics
        return {
            "points": points,
            "normals": normals,
            "mask": mask,
            "depth": np.stack([np.clip(v.depth, 0, intr.max_depth) for v in obs.views]).astype(
                np.float32
            ),
            "intrinsics": np.array([intr.fx, intr.fy, intr.cx, intr.cy], np.float32),
            "T_world_camera": np.stack([v.T_world_camera for v in obs.views]).astype(np.float32),
        }


def _is_count(value: Any) -> bool:
    """An integer >= 1 (a bool is not a count)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 1


__all__ = ["NCDGraspEnv", "WRIST_CAMERA_NAME"]
