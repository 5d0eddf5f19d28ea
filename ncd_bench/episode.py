"""One scene of the benchmark protocol, attempt by attempt: the loop the runner and the env share.

:class:`Episode` holds one scene's protocol state and runs its attempts the one way
``ncd-bench bench`` (:func:`ncd_bench.runner.run_scene`) and ``NCDGrasp-v0``
(:class:`ncd_bench.envs.ncd_grasp.NCDGraspEnv`) both run them:

1. :meth:`Episode.observe`: re-image the scene with the attempt's capture stream;
2. :meth:`Episode.plan`: rank grasps with the attempt's policy stream and this scene's failed
   grasps (:func:`~ncd_bench.policies.plan_context`), or take a ranked list from elsewhere;
3. :meth:`Episode.attempt`: check the exact collision C(P, G) of the grasps that may be tried,
   try the ranked grasps for reachability in order (the first :data:`MAX_REACHABILITY_TRIES`),
   execute the first reachable one, remove a lifted object, send the arm home, count the
   failures in a row;
4. :attr:`Episode.stop_reason`: whether the protocol ends the scene here (table clear, no
   grasp, consecutive failures, attempts per scene).

Every attempt draws from its own random streams, ``np.random.default_rng([seed, attempt,
stream])`` (:func:`attempt_rng`), so an attempt's capture and plan do not depend on how many
numbers earlier attempts, other runners or a skipped capture drew.

Part of the runner layer: only the runner, the env and the CLI import it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ncd_bench.config import StopReason, TaskConfig
from ncd_bench.exceptions import PlanFailedError
from ncd_bench.executor import AttemptResult, GraspOutcome, execute_grasp
from ncd_bench.grasp import GraspBatch
from ncd_bench.gripper import MAX_WIDTH
from ncd_bench.observation import Observation
from ncd_bench.policy_api import PlanContext, Policy, plan_context
from ncd_bench.robot import HOME_Q
from ncd_bench.scene import Scene
from ncd_bench.table import OFF_TABLE_Z
from ncd_bench.wrist_camera import WristCamera

#: How many of a policy's ranked grasps are tried for reachability before giving up.
MAX_REACHABILITY_TRIES = 20

#: The random streams of one attempt (:func:`attempt_rng`): the camera's capture noise and
#: fusion, the policy's :class:`~ncd_bench.policies.PlanContext` generator, and the env's
#: subsample of a cloud larger than its ``max_points``.
CAPTURE_STREAM = 0
PLAN_STREAM = 1
OBSERVATION_SUBSAMPLE_STREAM = 2


def attempt_rng(seed: int, attempt: int, stream: int) -> np.random.Generator:
    """The generator of ``stream`` (:data:`CAPTURE_STREAM`, ...) of attempt ``attempt`` of the
    scene seeded ``seed``."""
    return np.random.default_rng([seed, attempt, stream])


def objects_on_table(scene: Scene) -> list[str]:
    """Object bodies still on the table (not removed, not fallen off)."""
    return [b for b, T in scene.object_poses().items() if T[2, 3] > OFF_TABLE_Z]


@dataclass(frozen=True)
class Attempt:
    """What one attempt did.

    Attributes:
        index: The attempt's number in its scene, from 0.
        result: The executor's outcome (``NO_GRASP`` when nothing was executed).
        candidates: How many ranked grasps the attempt was given.
        rank: Rank of the executed grasp in the list, or None (none reachable, or an empty list).
        grasp: The executed grasp (a batch of one), or None.
        gsr_collision: The exact check C(P, G) of the executed grasp on the scene's true
            geometry just before it ran, or None when nothing was executed.
        objects_before: Objects on the table when the attempt began.
        objects_after: Objects on the table after it (a lifted object removed).
    """

    index: int
    result: AttemptResult
    candidates: int
    rank: int | None
    grasp: GraspBatch | None
    gsr_collision: bool | None
    objects_before: int
    objects_after: int


class Episode:
    """One scene's attempts under the task's protocol (see the module docstring).

    Args:
        task: The task; its ``executor`` section runs the grasps, its ``protocol`` section ends
            the scene.
        scene: The scene, e.g. ``generate_scene(task, task.protocol.scene_seed(i))``.
        seed: The scene's seed, the root of every attempt's random streams.
        camera: A camera on ``scene``.
        max_attempts: Attempts before the scene ends; default ``protocol.attempts_per_scene``.
        scene_index: The scene's index in the task's protocol, for the plan's
            :attr:`~ncd_bench.policies.PlanContext.ids` (None: a scene of no protocol).
    """

    def __init__(
        self,
        task: TaskConfig,
        scene: Scene,
        seed: int,
        camera: WristCamera,
        max_attempts: int | None = None,
        scene_index: int | None = None,
    ) -> None:
        self.task = task
        self.scene_index = scene_index
        self.scene = scene
        self.seed = int(seed)
        self.camera = camera
        self.max_attempts = (
            task.protocol.attempts_per_scene if max_attempts is None else int(max_attempts)
        )
        #: Attempts done so far, and so the index of the next one.
        self.attempts_done = 0
        #: Executed grasps that lifted nothing, handed to the policy (``PlanContext.failed``).
        self.failed: list[GraspBatch] = []
        self.failures_in_row = 0
        self._last_outcome: GraspOutcome | None = None
        # why the last plan gave nothing (a policy's PlanFailedError), for the attempt's record
        self._plan_failure: str | None = None
        self._names = {o.body: o.name for o in scene.objects}

    def object_name(self, body: str | None) -> str | None:
        """The object name of an object body (None for None or a body of no object)."""
        return self._names.get(body or "")

    @property
    def stop_reason(self) -> StopReason | None:
        """Why the protocol ends the scene now, or None while it goes on.

        The rules are checked in :data:`~ncd_bench.config.StopReason`'s order: the attempt
        budget names the end only when no rule does, and a failure followed by an attempt that
        executed nothing ends on ``no_grasp`` (as VGN's loop does), not on two failures."""
        protocol = self.task.protocol
        if protocol.stop_when_clear and not objects_on_table(self.scene):
            return "clear"
        limit = protocol.max_consecutive_failures
        if limit and self._last_outcome is GraspOutcome.NO_GRASP:
            return "no_grasp"
        if limit and self.failures_in_row >= limit:
            return "consecutive_failures"
        if self.attempts_done >= self.max_attempts:
            return "attempts"
        return None

    def observe(self) -> Observation:
        """Image the scene for the next attempt with its capture stream."""
        return self.camera.capture(attempt_rng(self.seed, self.attempts_done, CAPTURE_STREAM))

    def plan_context(self, policy: Policy) -> PlanContext:
        """The :class:`~ncd_bench.policies.PlanContext` the next attempt hands ``policy``."""
        rng_seed = [self.seed, self.attempts_done, PLAN_STREAM]
        ids = {
            "task": self.task.name,
            "scene": self.scene_index,
            "seed": self.seed,
            "attempt": self.attempts_done,
            "rng_seed": rng_seed,
        }
        return plan_context(policy, self.scene, np.random.default_rng(rng_seed), self.failed, ids)

    def plan(self, policy: Policy, observation: Observation) -> GraspBatch:
        """``policy``'s ranked grasps for the next attempt, from ``observation``.

        A policy that raises :class:`~ncd_bench.exceptions.PlanFailedError` (a remote detector's
        malformed reply, say) gives no grasp: the attempt is recorded as ``no_grasp`` with the
        error's message, and the protocol goes on.
        """
        self._plan_failure = None
        try:
            return policy.plan(observation, self.plan_context(policy))
        except PlanFailedError as exc:
            self._plan_failure = str(exc)
            return GraspBatch.from_array(np.zeros((0, 9)))

    def attempt(self, grasps: GraspBatch, on_step: Any = None) -> Attempt:
        """Run the next attempt with the ranked ``grasps`` (best first).

        ``on_step``: called by the executor after every physics step (e.g. a video recorder).
        """
        scene = self.scene
        before = len(objects_on_table(scene))
        # The paper's collision C(P, G) of what may be executed, on the true geometry before the
        # motion moves anything (the physical contacts are measured by the executor).
        tried = grasps[: min(len(grasps), MAX_REACHABILITY_TRIES)]
        exact = scene.geometry().collides(tried) if len(tried) else None
        plan_failure, self._plan_failure = self._plan_failure, None  # this attempt's only
        result, rank = self._execute_best(tried, on_step, plan_failure)
        if result.success and result.grasped_object is not None:
            scene.remove_object(result.grasped_object)
        elif rank is not None:
            self.failed.append(tried[rank])
        # Back to the start pose with the fingers open, as the real robot does between tries.
        scene.robot.set_configuration(scene.data, HOME_Q, width=MAX_WIDTH)
        done = Attempt(
            index=self.attempts_done,
            result=result,
            candidates=len(grasps),
            rank=rank,
            grasp=None if rank is None else tried[rank],
            gsr_collision=None if rank is None or exact is None else bool(exact[rank]),
            objects_before=before,
            objects_after=len(objects_on_table(scene)),
        )
        self.attempts_done += 1
        self.failures_in_row = 0 if result.success else self.failures_in_row + 1
        self._last_outcome = result.outcome
        return done

    def _execute_best(
        self, tried: GraspBatch, on_step: Any, plan_failure: str | None
    ) -> tuple[AttemptResult, int | None]:
        """Execute the best-ranked grasp the arm can reach (unreachable ones do not move it)."""
        if len(tried) == 0:
            return AttemptResult(GraspOutcome.NO_GRASP, message=plan_failure or ""), None
        for rank in range(len(tried)):
            result = execute_grasp(self.scene, tried[rank], self.task.executor, on_step=on_step)
            if result.outcome is not GraspOutcome.UNREACHABLE:
                return result, rank
        return AttemptResult(
            GraspOutcome.NO_GRASP,
            message=f"none of the top {MAX_REACHABILITY_TRIES} grasps is reachable",
        ), None
