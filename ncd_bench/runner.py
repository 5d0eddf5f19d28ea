"""The benchmark runner: a task's protocol, per policy, with results written as they come.

For every scene of the task (``protocol.scenes``, scene ``i`` seeded
:meth:`~ncd_bench.config.ProtocolConfig.scene_seed`: ``protocol.seed + i`` on the ``dev`` split,
``protocol.seed + TEST_SEED_OFFSET + i`` on the ``test`` split kept for final figures) and every
policy: generate the scene, then up to ``protocol.attempts_per_scene`` times re-image it
(multi-view depth, fused cloud), plan, execute the best reachable grasp, and remove the object
after a success (the paper's real-robot protocol, Section IV-F; VGN's clutter-removal rounds with
``protocol.mode: clutter_removal``, docs/clutter_removal.md). The attempts are
:class:`~ncd_bench.episode.Episode`'s, the loop ``NCDGrasp-v0`` runs too, so a policy stepped
through the env reproduces these results.

Output in ``DIR``:

* ``results.jsonl``: one line per attempt, appended as it finishes (``plan_digest``: a
  fingerprint of the whole ranked plan, equal in two runs only if they planned bitwise the
  same). Besides the executor's physics-measured outcome and collision events,
  ``gsr_collision`` is the paper's exact check
  C(P, G) (eq. 2) of the executed grasp on the scene's true geometry just before it ran: the
  definition of collision the labels and the NCD are trained on, which sees the grasp pose's
  Grasp Safety Region, not the whole gripper, arm and motion (``bench/collision_sources.py``
  compares the two); ``collisions_by_phase`` counts the executor's collision events in every
  phase (``collided`` and ``collisions`` only those of ``executor.collision_phases``), and
  ``target_disturbed`` (with ``target_displacement`` [m] and ``target_tilt_deg``) says whether
  the aimed-at object was shoved or toppled before the fingers closed; ``stop_reason`` is why
  the protocol ended the scene after this attempt (:data:`~ncd_bench.config.StopReason`), None
  while it went on;
* ``scenes_done.jsonl``: one line per finished (policy, scene); ``--resume`` keeps the attempts of
  finished scenes, drops those of a scene cut off mid-way and re-runs it (runs are deterministic,
  so nothing is lost or duplicated);
* ``run.json``: what the results depend on: the whole task (with its object set resolved) and
  each policy's identity (:func:`~ncd_bench.policies.policy_identity`; a learned policy's weights
  hash), and which policies are privileged (handed the simulated scene,
  :func:`~ncd_bench.policies.plan_context`). The seed split (``protocol.split``) is part of the task, so ``--resume`` refuses a folder whose task or policies differ, naming what differs, so
  results of other weights or settings never mix; new policies join the folder. Its
  ``environment`` (:func:`run_environment`: the mujoco, torch and NumPy versions, the render
  backend in use, the learned plans' torch threads) is checked the same way; its ``sessions``
  (:func:`run_session`: the ncd-bench version and git revision, the CPU, the worker count and
  the command line of each run or resume) are only recorded, as results do not depend on them.
  A folder whose ``run.json`` is of another format (:data:`RUN_MANIFEST_FORMAT`), or that has
  none, is not resumed;
* ``report.json``, ``report.md`` and PNG plots, written at the end, over every policy of the
  folder: the totals and, per object split (``objects.novel``: held out of training, the rest
  ``seen``), the attempts aimed at that split's objects; a privileged policy's rows are marked
  (``"privileged": true``, "(privileged)"). A ``clutter_removal`` task adds each policy's
  grasp success rate and declutter rate over its rounds
  (:func:`~ncd_bench.metrics.summarize_clutter_removal`).

Scenes run in parallel in local worker processes, or on a Ray cluster: each scene is an
independent, seeded job, rendered with the backend the runner resolved and planned (by the
learned policies) on a fixed torch thread count, so the results are the same however they are
scheduled.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
from collections.abc import Callable, Collection, Iterable, Sequence
from concurrent.futures import as_completed
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from ncd_bench import metrics
from ncd_bench.config import TaskConfig, differing_keys, load_task
from ncd_bench.episode import (
    CAPTURE_STREAM,
    PLAN_STREAM,
    Episode,
    attempt_rng,
)
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.executor import (
    PHASES,
    TARGET_DISTURBED_DISPLACEMENT,
    TARGET_DISTURBED_TILT,
    GraspOutcome,
)
from ncd_bench.grasp import GraspBatch
from ncd_bench.io_utils import atomic_write_text
from ncd_bench.models.threads import PLAN_THREADS
from ncd_bench.policy_api import (
    is_privileged,
    make_policy,
    plan_context,
    policy_identity,
)
from ncd_bench.process_pool import spawn_pool
from ncd_bench.provenance import cpu_model, git_revision, package_versions
from ncd_bench.rendering import RENDER_BACKENDS, resolve_render_backend
from ncd_bench.scene import (
    Scene,
    generate_scene,
    load_task_assets,
    resolve_object_set,
    task_object_names,
)
from ncd_bench.video import VideoRecorder
from ncd_bench.wrist_camera import WristCamera

log = logging.getLogger(__name__)

#: The paper's reported real-robot success rate (Section IV-F), shown as a reference row.
PAPER_REAL_ROBOT_SUCCESS = 0.94
#: When a ``clutter_removal`` round ends, as the reports state it (``n``: the failures in a row).
CLUTTER_REMOVAL_RULE = (
    "the table is clear, the policy finds no grasp (none it returns is reachable), or {n} "
    "executed grasps fail in a row"
)
#: Where the clutter-removal rules come from.
CLUTTER_REMOVAL_SOURCE = (
    "Breyer et al. 2020 (VGN) and Jiang et al. 2021 (GIGA); their code's "
    "src/vgn/experiments/clutter_removal.py (ethz-asl/vgn, UT-Austin-RPL/GIGA); "
    "docs/clutter_removal.md"
)
#: Hex digits of a record's ``plan_digest``: 64 bits, so two different plans share one with a
#: chance of 2^-64.
PLAN_DIGEST_HEX = 16

Record = dict[str, Any]


@dataclass(frozen=True)
class SceneJob:
    """One (task, policy, scene) unit of work; picklable, so it can run anywhere."""

    task: TaskConfig
    policy: str
    scene_index: int
    backend: str = "auto"
    video_dir: str | None = None  # record every attempt of this scene into this folder


def run_scene(job: SceneJob, on_record: Callable[[Record], None] | None = None) -> list[Record]:
    """Run every attempt of one scene for one policy; returns the attempt records.

    The attempts are :class:`~ncd_bench.episode.Episode`'s, the loop ``NCDGrasp-v0`` runs too.
    """
    task = job.task
    seed = task.protocol.scene_seed(job.scene_index)
    policy = make_policy(job.policy)
    scene = generate_scene(task, seed)
    records: list[Record] = []
    with WristCamera(scene, backend=job.backend, rgb=False) as camera:
        episode = Episode(task, scene, seed, camera, scene_index=job.scene_index)
        while episode.stop_reason is None:
            t0 = time.perf_counter()
            obs = episode.observe()
            t1 = time.perf_counter()
            grasps = episode.plan(policy, obs)
            t2 = time.perf_counter()
            recorder = VideoRecorder(scene.model) if job.video_dir is not None else None
            attempt = episode.attempt(grasps, on_step=recorder)
            t3 = time.perf_counter()
            result = attempt.result
            video = None
            if recorder is not None:
                name = f"{job.policy}_scene{job.scene_index:03d}_attempt{attempt.index}_{result.outcome.value}.mp4"
                video = recorder.save(Path(job.video_dir) / name).name
                recorder.close()
            record: Record = {
                "task": task.name,
                "policy": job.policy,
                "scene": job.scene_index,
                "seed": seed,
                "attempt": attempt.index,
                "objects_in_scene": len(scene.objects),
                "objects_before": attempt.objects_before,
                "candidates": attempt.candidates,
                "plan_digest": plan_digest(grasps),
                "grasp": None if attempt.grasp is None else rounded_grasp(attempt.grasp),
                "grasp_rank": attempt.rank,
                **result.to_dict(),
                "gsr_collision": attempt.gsr_collision,
                "grasped_name": episode.object_name(result.grasped_object),
                "target_name": episode.object_name(result.target_object),
                "capture_s": round(t1 - t0, 4),
                "plan_s": round(t2 - t1, 4),
                "execute_s": round(t3 - t2, 4),
                "duration_s": round(t3 - t0, 4),
                "video": video,
                "objects_after": attempt.objects_after,
                "stop_reason": episode.stop_reason,
            }
            records.append(record)
            if on_record is not None:
                on_record(record)
    return records


def rounded_grasp(grasp: GraspBatch) -> list[float]:
    """A batch of one grasp as results.jsonl's ``grasp``: its 9 entries to 6 decimals."""
    return [round(float(v), 6) for v in grasp.to_array()[0]]


def plan_digest(grasps: GraspBatch) -> str:
    """A fingerprint of every bit of a ranked plan (its grasps and scores), for results.jsonl:
    the record rounds the executed grasp to 6 decimals, which hides the last-bit differences
    (another torch thread count, say) that let near-ties rank differently in another run."""
    digest = hashlib.sha256(np.ascontiguousarray(grasps.array).tobytes())
    digest.update(np.ascontiguousarray(grasps.scores).tobytes())
    return digest.hexdigest()[:PLAN_DIGEST_HEX]


def observe_and_plan(
    policy: Any,
    camera: WristCamera,
    scene: Scene,
    seed: int,
    attempt: int,
    failed: Sequence[GraspBatch],
) -> tuple[Any, GraspBatch, float]:
    """One attempt's capture and plan, with the attempt's own random streams
    (:func:`~ncd_bench.episode.attempt_rng`), for a loop of its own (a replay) that plans as
    :class:`~ncd_bench.episode.Episode` does. Returns the observation, the ranked grasps and the
    capture time [s]."""
    t0 = time.perf_counter()
    obs = camera.capture(attempt_rng(seed, attempt, CAPTURE_STREAM))
    capture_s = time.perf_counter() - t0
    context = plan_context(policy, scene, attempt_rng(seed, attempt, PLAN_STREAM), failed)
    return obs, policy.plan(obs, context), capture_s


# --- the run ----------------------------------------------------------------------------------


def _read_jsonl(path: Path) -> list[Record]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line:
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:  # a line cut off by a crash
                continue
    return out


def _write_jsonl_atomic(path: Path, records: Iterable[Record]) -> None:
    atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in records))


def run_benchmark(
    task: TaskConfig | str,
    policies: Sequence[str],
    out: Path,
    workers: int = 1,
    resume: bool = False,
    ray_address: str | None = None,
    scenes: int | None = None,
    backend: str = "auto",
    progress: bool = True,
    video_scenes: int = 0,
    split: str | None = None,
    command: str | None = None,
) -> dict[str, Any]:
    """Run the task's protocol for every policy; write results, the report and plots.

    ``video_scenes``: record every attempt of the first that many scenes into ``out/videos``.
    ``split``: override ``protocol.split`` (``test`` for the final figures of shipped weights);
    run.json and the report record the split used. ``command``: the command line that started
    this run, recorded in its run.json session (None: not started from the command line).

    Raises:
        ConfigError: an unknown split, or more scenes than a split has seeds.
    """
    from tqdm import tqdm

    task = load_task(task) if isinstance(task, str) else task
    if split is not None:  # ProtocolConfig checks the value
        task = task.replace(protocol=replace(task.protocol, split=split))
    policies = list(dict.fromkeys(policies))  # a repeated name runs once
    # fail fast on an unknown name; the identities and privileges go into run.json
    made = {name: make_policy(name) for name in policies}
    identities = {name: policy_identity(policy) for name, policy in made.items()}
    privileged = {name for name, policy in made.items() if is_privileged(policy)}
    # ``auto`` resolved here, once, and handed to every job: a worker without that backend
    # fails instead of rendering other depth images behind run.json's back
    render_backend = resolve_render_backend(backend)
    job_backend = render_backend if render_backend in RENDER_BACKENDS else backend
    n_scenes = scenes if scenes is not None else task.protocol.scenes
    # before anything is written: a --scenes override past the split's seeds is refused
    task.protocol.scene_seed(n_scenes - 1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results_path, done_path = out / "results.jsonl", out / "scenes_done.jsonl"
    if not resume and (results_path.exists() or done_path.exists()):
        raise NcdBenchError(
            f"{out} already holds results; pass --resume to continue, or use another --out"
        )
    object_set = resolve_object_set(task)
    folder_policies, folder_privileged = _check_run_manifest(
        out,
        task,
        object_set,
        identities,
        privileged,
        resume,
        run_environment(render_backend),
        run_session(workers, ray_address, command),
    )
    done = {(d["policy"], d["scene"]) for d in _read_jsonl(done_path)}
    kept = [r for r in _read_jsonl(results_path) if (r["policy"], r["scene"]) in done]
    _write_jsonl_atomic(results_path, kept)  # drop attempts of scenes cut off mid-way
    video_dir = str(out / "videos")
    jobs = [
        SceneJob(task, p, i, job_backend, video_dir if i < video_scenes else None)
        for p in policies
        for i in range(n_scenes)
        if (p, i) not in done
    ]
    # build the cache once, before any worker starts
    object_names = [a.name for a in load_task_assets(task, progress=progress)]
    bar = tqdm(total=len(jobs), desc=f"{task.name} scenes", disable=not progress)
    with results_path.open("a") as results_file, done_path.open("a") as done_file:

        def write(record: Record) -> None:
            results_file.write(json.dumps(record) + "\n")
            results_file.flush()

        def finish(job: SceneJob, records: list[Record]) -> None:
            done_file.write(
                json.dumps(
                    {"policy": job.policy, "scene": job.scene_index, "attempts": len(records)}
                )
                + "\n"
            )
            done_file.flush()
            bar.update(1)

        if ray_address is not None:
            for job, records in _run_ray(jobs, ray_address):
                for r in records:
                    write(r)
                finish(job, records)
        elif workers > 1:
            # "spawn": a forked worker inherits the parent's EGL/OpenGL state and can hang;
            # spawned workers start clean (and import ncd_bench themselves).
            with spawn_pool(workers, initializer=_single_threaded_worker) as pool:
                futures = {pool.submit(run_scene, job): job for job in jobs}
                for fut in as_completed(futures):
                    records = fut.result()
                    for r in records:
                        write(r)
                    finish(futures[fut], records)
        else:
            for job in jobs:
                records = run_scene(job, on_record=write)
                finish(job, records)
    bar.close()
    records = _read_jsonl(results_path)
    report = build_report(
        task, records, folder_policies, object_set, object_names, privileged=folder_privileged
    )
    (out / "report.json").write_text(json.dumps(report, indent=2))
    (out / "report.md").write_text(report_markdown(report))
    plot_report(report, records, out)
    return report


#: The file naming what a benchmark folder's results depend on (module docstring).
RUN_MANIFEST = "run.json"
#: Its layout: 2 added ``environment`` and ``sessions``; 3: the task identity is the whole task
#: (2 left out the sections and keys added later at the values of before them). ``--resume``
#: refuses a folder of another format: its results cannot be checked against this run.
RUN_MANIFEST_FORMAT = 3


def run_identity(task: TaskConfig, object_set: str) -> dict[str, Any]:
    """The task as its results depend on it: ``auto`` resolved to ``object_set``; the
    description and the scene count left out (more scenes extend a run)."""
    data = task.to_dict()
    data.pop("description", None)
    data["objects"]["set"] = object_set
    data["protocol"].pop("scenes", None)
    return data


def run_environment(render_backend: str) -> dict[str, Any]:
    """What results depend on besides the task and the policies (``run.json``'s
    ``environment``; ``--resume`` refuses a folder where any of these differs): the versions of
    the simulator, torch and NumPy (their kernels round differently across releases), the
    depth renderer in use (GL and ray casting see other depth images) and the learned plans'
    torch threads (:data:`~ncd_bench.models.threads.PLAN_THREADS`)."""
    versions = package_versions()
    return {
        "mujoco": versions["mujoco"],
        "torch": versions["torch"],
        "numpy": versions["numpy"],
        "render_backend": render_backend,
        "plan_threads": PLAN_THREADS,
    }


def run_session(
    workers: int, ray_address: str | None, command: str | None = None
) -> dict[str, Any]:
    """What one run (or resume) of a folder ran on but its results do not depend on, as a
    ``run.json`` ``sessions`` entry: recorded, never checked. The code's own version and
    revision (what of the code changes results is in the task and the policy identities), the
    CPU, the core count, the worker count (jobs are seeded, so scheduling changes nothing) and
    the command line, if it came from one (results pages quote it)."""
    return {
        "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "ncd-bench": package_versions()["ncd-bench"],
        "git_revision": git_revision(),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "workers": None if ray_address is not None else workers,
        "ray": ray_address,
        "command": command,
    }


def _check_environment(out: Path, stored: dict[str, Any], now: dict[str, Any]) -> None:
    """Refuse to resume ``out`` if its recorded environment differs from this run's."""
    differ = [
        f"{key} {stored.get(key)} there, {value} here"
        for key, value in now.items()
        if stored.get(key) != value
    ]
    if differ:
        raise NcdBenchError(
            f"{out} holds results of another environment ({'; '.join(differ)}): this run's "
            "results would differ from them; use another --out, or resume where those hold"
        )


def _check_run_manifest(
    out: Path,
    task: TaskConfig,
    object_set: str,
    identities: dict[str, dict[str, Any]],
    privileged: set[str],
    resume: bool,
    environment: dict[str, Any],
    session: dict[str, Any],
) -> tuple[list[str], set[str]]:
    """Check ``run.json`` against this run (on resume), update it; the folder's policies and
    which of them are privileged (``privileged``: those of this run). ``environment``
    (:func:`run_environment`) is checked and recorded, ``session`` (:func:`run_session`)
    appended to the folder's sessions.

    Raises:
        NcdBenchError: resuming a folder of another task config, or of another environment, or
            with a policy whose identity (weights, settings) differs from the one that wrote
            its results.
    """
    path = out / RUN_MANIFEST
    task_id = run_identity(task, object_set)
    stored: dict[str, Any] = {}
    if resume and path.is_file():
        stored = json.loads(path.read_text())
        if stored.get("format") != RUN_MANIFEST_FORMAT:
            raise NcdBenchError(
                f"{path}: run.json format {stored.get('format')}, but this version of ncd-bench "
                f"resumes format {RUN_MANIFEST_FORMAT} only (it identifies runs otherwise), so "
                "its results cannot be checked against this run; run into another --out (or "
                "delete the folder)"
            )
        differ = differing_keys(stored["task"], task_id)
        if differ:
            hint = ""
            stored_split = stored["task"].get("protocol", {}).get("split")
            if "protocol.split" in differ and stored_split is not None:
                hint = (
                    f" (it holds {stored_split}-split results, this run "
                    f"is {task.protocol.split}: each split needs its own folder)"
                )
            raise NcdBenchError(
                f"{out} holds results of another task config ({', '.join(differ[:6])} differ"
                f"{hint}); use another --out"
            )
        _check_environment(out, stored["environment"], environment)
        for name, ident in identities.items():
            old = stored["policies"].get(name)
            if old is not None and old != ident:
                raise NcdBenchError(
                    f"{out}: policy '{name}' is not the one that wrote its results "
                    f"({', '.join(differing_keys(old, ident)[:6])} differ; other weights or "
                    "settings): use another --out, or delete the folder"
                )
    elif resume and (out / "results.jsonl").exists():
        raise NcdBenchError(
            f"{out} holds results but no {RUN_MANIFEST} (written by an older ncd-bench): its "
            "results cannot be checked against this run; run into another --out (or delete "
            "the folder)"
        )
    policies = {**stored.get("policies", {}), **identities}
    # this run's policies as they declare now; the folder's others as run.json recorded them
    stored_privileged = set(stored.get("privileged", ()))
    folder_privileged = set(privileged) | {
        n for n in stored_privileged if n in policies and n not in identities
    }
    manifest = {
        "format": RUN_MANIFEST_FORMAT,
        "task": task_id,
        "policies": policies,
        "privileged": sorted(folder_privileged),
        "environment": environment,
        "sessions": [*stored.get("sessions", []), session],
    }
    atomic_write_text(path, json.dumps(manifest, indent=1))
    return list(policies), folder_privileged


def _single_threaded_worker() -> None:
    """One thread per worker process: N workers on N cores, none oversubscribed.

    Runs before the worker imports numpy, torch or mujoco, so the thread pools of OpenMP,
    BLAS and Mesa's llvmpipe renderer (LP_NUM_THREADS) are sized by these variables.
    """
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "LP_NUM_THREADS"):
        os.environ[var] = "1"


def _run_ray(jobs: Sequence[SceneJob], address: str) -> Iterable[tuple[SceneJob, list[Record]]]:
    try:
        import ray
    except ImportError as exc:
        raise NcdBenchError("--ray needs Ray: pip install 'ncd-bench[ray]'") from exc
    ray.init(
        address=None if address == "local" else address,
        ignore_reinit_error=True,
        log_to_driver=False,
    )
    remote = ray.remote(run_scene)
    pending = {remote.remote(job): job for job in jobs}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            yield pending.pop(ref), ray.get(ref)


# --- reports ----------------------------------------------------------------------------------


def _sorted(records: Iterable[Record]) -> list[Record]:
    return sorted(records, key=lambda r: (r["policy"], r["scene"], r["attempt"]))


def aimed_object(record: Record) -> str | None:
    """The object an attempt's grasp aimed at, so that attempts that closed on nothing count
    too; records from before ``target_name``: the object held, if any. None: no target (no
    grasp executed, or one aimed between objects)."""
    return record.get("target_name", record.get("grasped_name"))


#: Groups of ``report.json``'s ``per_split``: the object splits of ``objects.novel``
#: (:meth:`~ncd_bench.config.ObjectsConfig.split_of`), then the attempts without a target.
REPORT_SPLITS = ("seen", "novel", "unassigned")
#: Keys of :func:`~ncd_bench.metrics.summarize_attempts` kept per split: the per-attempt ones
#: (scene counts and the declutter rate are about whole scenes, not one split's attempts).
_PER_SPLIT_KEYS = (
    "attempts",
    "successes",
    "success_rate",
    "ci95",
    "collisions",
    "collisions_per_attempt",
    "collided_attempts",
    "collision_attempt_rate",
    "gsr_checked",
    "gsr_collisions",
    "gsr_collision_rate",
    "phase_checked",
    "collided_any_phase_attempts",
    "collided_any_phase_rate",
    "disturbance_checked",
    "target_disturbed_attempts",
    "target_disturbed_rate",
    "seconds_per_attempt",
)


def per_split_summary(task: TaskConfig, records: Sequence[Record]) -> dict[str, dict[str, Any]]:
    """Attempt statistics per object split (:data:`REPORT_SPLITS`) of one policy's records.

    An attempt belongs to the split of the object it aimed at (:func:`aimed_object`), and to
    ``unassigned`` without one, so the counts of the three add up to the totals.
    """
    groups: dict[str, list[Record]] = {s: [] for s in REPORT_SPLITS}
    for r in records:
        name = aimed_object(r)
        groups["unassigned" if not name else task.objects.split_of(name)].append(r)
    out = {}
    for split, rs in groups.items():
        summary = metrics.summarize_attempts(rs)
        out[split] = {k: summary[k] for k in _PER_SPLIT_KEYS}
        out[split]["ci95"] = list(summary["ci95"])
    return out


def build_report(
    task: TaskConfig,
    records: Sequence[Record],
    policies: Sequence[str],
    object_set: str,
    object_names: Sequence[str] | None = None,
    privileged: Collection[str] = (),
) -> dict[str, Any]:
    """Per-policy statistics of a run (``report.json``).

    ``object_names``: the task's objects (its pool); default ``objects.names``, else the
    objects the records name. ``privileged``: the policies that were handed the simulated scene
    (each policy's ``privileged`` flag).
    """
    per_policy: dict[str, Any] = {}
    for name in policies:
        rs = _sorted(r for r in records if r["policy"] == name)
        if not rs:
            continue
        summary = metrics.summarize_attempts(rs)
        outcomes: dict[str, int] = {}
        per_object: dict[str, list[int]] = {}
        for r in rs:
            outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
            aimed = aimed_object(r)
            if aimed:
                stats = per_object.setdefault(aimed, [0, 0])
                stats[0] += int(r["success"] and r.get("grasped_name") == aimed)
                stats[1] += 1
        summary.update(
            privileged=name in privileged,
            outcomes=outcomes,
            per_object_success={
                k: {"successes": v[0], "attempts": v[1]} for k, v in sorted(per_object.items())
            },
            per_split=per_split_summary(task, rs),
            seconds_per_planning=float(np.mean([r["plan_s"] for r in rs])),
            ci95=list(summary["ci95"]),
        )
        if task.protocol.mode == "clutter_removal":
            summary["clutter_removal"] = metrics.summarize_clutter_removal(
                rs, task.protocol.max_consecutive_failures
            )
        per_policy[name] = summary
    if object_names is None and task.objects.names is not None:
        object_names = task_object_names(task, object_set)
    if object_names is None:
        named = (r.get(k) for r in records for k in ("target_name", "grasped_name"))
        object_names = [n for n in named if n]
    objects: dict[str, list[str]] = {"seen": [], "novel": []}
    for obj in sorted(set(object_names)):
        objects[task.objects.split_of(obj)].append(obj)
    report: dict[str, Any] = {
        "task": task.name,
        "split": task.protocol.split,
        "object_set": object_set,
        "objects": objects,
        "novel_rule": list(task.objects.novel),
        "protocol": {
            "mode": task.protocol.mode,
            "scenes": len({r["scene"] for r in records}),
            "objects_per_scene": task.objects.count,
            "attempts_per_scene": task.protocol.attempts_per_scene,
        },
        "paper_reference": {
            "success_rate": PAPER_REAL_ROBOT_SUCCESS,
            "source": "Lin et al., Sec. IV-F (real UR10 + 2F-85)",
        },
        # what "collided" counts, and when the target counts as disturbed
        "collision_phases": list(task.executor.collision_phases),
        "target_disturbed_thresholds": {
            "displacement": TARGET_DISTURBED_DISPLACEMENT,
            "tilt_deg": TARGET_DISTURBED_TILT,
        },
        "policies": per_policy,
    }
    if task.protocol.mode == "clutter_removal":
        report["clutter_removal"] = {
            "round_ends_when": CLUTTER_REMOVAL_RULE.format(
                n=task.protocol.max_consecutive_failures
            ),
            "averaging": metrics.CLUTTER_REMOVAL_AVERAGING,
            "source": CLUTTER_REMOVAL_SOURCE,
        }
    return report


#: Novel objects named one by one in report.md; more are summarized by their rule.
_MAX_LISTED = 30


def _pct(x: float) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}%"


def report_markdown(report: dict[str, Any]) -> str:
    """The run as a table in the layout of the paper's real-robot experiment, then per split;
    a ``clutter_removal`` run's grasp success and declutter rates first."""
    p = report["protocol"]
    # reports written before the seed split: dev seeds; before protocol.mode: attempts
    split = report.get("split", "dev")
    clutter_removal = p.get("mode", "attempts") == "clutter_removal"
    protocol = "clutter-removal rounds (VGN, GIGA)" if clutter_removal else "real-robot protocol"
    lines = [f"# {report['task']}: {protocol} in simulation ({split} split)", ""]
    if clutter_removal:
        lines += [*_clutter_removal_markdown(report), "", "## Every attempt", ""]
    lines += [
        f"{p['scenes']} scenes x {p['objects_per_scene']} objects, up to {p['attempts_per_scene']} attempts per scene; "
        f"object set: **{report['object_set']}**; seeds: **{split}** split.",
        "",
        "| method | success rate | 95% CI | attempts | successes | collisions / attempt | attempts with collision | attempts with a collision in any phase | target disturbed | grasps in collision (exact C) | declutter rate | s / attempt |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in report["policies"].items():
        lo, hi = s["ci95"]
        # reports written before privileged policies were marked: none is
        label = metrics.method_label(name, s.get("privileged", False))
        lines.append(
            f"| {label} | {_pct(s['success_rate'])} | {_pct(lo)}-{_pct(hi)} | {s['attempts']} | {s['successes']} | "
            f"{s['collisions_per_attempt']:.2f} | {_pct(s['collision_attempt_rate'])} | "
            f"{_pct(s.get('collided_any_phase_rate', math.nan))} | "
            f"{_pct(s.get('target_disturbed_rate', math.nan))} | "
            f"{_pct(s.get('gsr_collision_rate', math.nan))} | {_pct(s['declutter_rate'])} | "
            f"{s['seconds_per_attempt']:.2f} |"
        )
    if not clutter_removal:  # the paper's figure is of the real-robot protocol
        ref = report["paper_reference"]
        lines.append(
            f"| paper, NCD on the real robot (reference) | {_pct(ref['success_rate'])} | | 100 | 94 | | | | | | | |"
        )
    lines += ["", _collision_columns_note(report)]
    if any(s.get("privileged", False) for s in report["policies"].values()):
        lines += ["", metrics.PRIVILEGED_NOTE]
    lines += ["", "Outcomes per policy:", ""]
    for name, s in report["policies"].items():
        lines.append(
            f"- {name}: " + ", ".join(f"{k} {v}" for k, v in sorted(s["outcomes"].items()))
        )
    if any(s.get("collisions_by_phase") for s in report["policies"].values()):
        lines += ["", "Collision events per phase (every phase, whatever counts as collided):", ""]
        for name, s in report["policies"].items():
            by_phase = s.get("collisions_by_phase") or {}
            lines.append(f"- {name}: " + ", ".join(f"{k} {v}" for k, v in by_phase.items()))
    lines += _per_split_markdown(report)
    return "\n".join(lines) + "\n"


#: The clutter-removal table's names of the round ends (:data:`metrics.CLUTTER_REMOVAL_ROUND_ENDS`).
_ROUND_END_LABELS = {
    "clear": "clear",
    "no_grasp": "no grasp",
    "consecutive_failures": "failures in a row",
}


def _clutter_removal_markdown(report: dict[str, Any]) -> list[str]:
    """Each policy's grasp success rate and declutter rate over its rounds, and how they were
    counted and averaged."""
    p, rules = report["protocol"], report["clutter_removal"]
    policies = report["policies"]
    seeds = next(iter(policies.values()))["clutter_removal"]["seeds"] if policies else []
    ends = " / ".join(_ROUND_END_LABELS[e] for e in metrics.CLUTTER_REMOVAL_ROUND_ENDS)
    rounds = f"{p['scenes']} round" + ("s" if p["scenes"] != 1 else "")
    lines = [
        f"{rounds} of {p['objects_per_scene']} objects, each a fresh scene; object set: "
        f"**{report['object_set']}**; seeds: one per round, {_seed_span(seeds)} "
        f"({report.get('split', 'dev')} split). A round ends when {rules['round_ends_when']}.",
        "",
        f"| method | GSR | 95% CI | grasps | successes | DR | 95% CI | DR, mean over rounds | rounds | rounds ended: {ends} |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in policies.items():
        c = s["clutter_removal"]
        (g_lo, g_hi), (d_lo, d_hi) = c["grasp_success_rate_ci95"], c["declutter_rate_ci95"]
        counts = " / ".join(str(c["round_ends"][e]) for e in metrics.CLUTTER_REMOVAL_ROUND_ENDS)
        lines.append(
            f"| {metrics.method_label(name, s.get('privileged', False))} | "
            f"{_pct(c['grasp_success_rate'])} | {_pct(g_lo)}-{_pct(g_hi)} | {c['grasps']} | "
            f"{c['successes']} | {_pct(c['declutter_rate'])} | {_pct(d_lo)}-{_pct(d_hi)} | "
            f"{_pct(c['declutter_rate_per_round_mean'])} | {c['rounds']} | {counts} |"
        )
    averaging = rules["averaging"]
    lines += [
        "",
        f"GSR: {averaging['grasp_success_rate']}. DR: {averaging['declutter_rate']}. "
        f"DR, mean over rounds: {averaging['declutter_rate_per_round_mean']}. "
        f"95% CI: {averaging['ci95']}. The success rate below counts every attempt record, "
        "those that executed no grasp included. Rules: " + rules["source"] + ".",
    ]
    return lines


def _seed_span(seeds: Sequence[int | None]) -> str:
    """``1000-1009`` for consecutive seeds, else the seeds listed."""
    known = [s for s in seeds if s is not None]
    if not known:
        return "not recorded"
    if known == list(range(known[0], known[0] + len(known))):
        return f"{known[0]}-{known[-1]}" if len(known) > 1 else str(known[0])
    return ", ".join(map(str, known))


def _collision_columns_note(report: dict[str, Any]) -> str:
    """What the three collision columns count, in the report's own collision rule."""
    # reports written before they named their rule: the default phases and today's thresholds
    phases = report.get("collision_phases", ["transit", "approach"])
    limits = report.get(
        "target_disturbed_thresholds",
        {"displacement": TARGET_DISTURBED_DISPLACEMENT, "tilt_deg": TARGET_DISTURBED_TILT},
    )
    return (
        "Attempts with collision: a contact of the arm or gripper with the table or a non-target "
        f"object during {' + '.join(phases)} (`executor.collision_phases`; the paper's figure). "
        f"In any phase: during any of {', '.join(PHASES)}. Target disturbed: the target (whose "
        f"contacts are no collisions) moved more than {100 * limits['displacement']:g} cm or "
        f"tilted more than {limits['tilt_deg']:g} degrees between the attempt's start and the "
        "moment the fingers started closing. These two are over the attempts that recorded "
        "them (n/a: none did, results written before)."
    )


def _per_split_markdown(report: dict[str, Any]) -> list[str]:
    """The per-split table (none for a report of before per-split statistics)."""
    if not any("per_split" in s for s in report["policies"].values()):
        return []
    lines = ["", "## Per split", ""]
    objects = report.get("objects")
    if objects is not None:
        seen, novel = objects["seen"], objects["novel"]
        total = len(seen) + len(novel)
        if novel:
            listed = ", ".join(novel)
            if len(novel) > _MAX_LISTED:  # a pattern such as "*-1???": the rule, not 160 names
                rule = ", ".join(f"`{p}`" for p in report.get("novel_rule", ()))
                listed = (
                    f"{len(novel)} objects ({rule or 'objects.novel'}: {', '.join(novel[:4])}, ...)"
                )
            lines.append(
                f"Novel objects (objects.novel, held out of training): {listed}; "
                f"seen: {len(seen)} of the task's {total} objects."
            )
        else:
            lines.append(f"No novel objects (objects.novel): all {total} objects are seen.")
        lines.append("")
    lines += [
        "An attempt counts for the split of the object its grasp aimed at; `unassigned`: "
        "attempts without a target object (no grasp executed, or one aimed at no object).",
        "",
        "| policy | split | success rate | 95% CI | attempts | attempts with collision | attempts with a collision in any phase | target disturbed | grasps in collision (exact C) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in report["policies"].items():
        label = metrics.method_label(name, s.get("privileged", False))
        for split, t in s.get("per_split", {}).items():
            if split == "unassigned" and not t["attempts"]:
                continue
            lo, hi = t["ci95"]
            ci = f"{_pct(lo)}-{_pct(hi)}" if t["attempts"] else "n/a"
            lines.append(
                f"| {label} | {split} | {_pct(t['success_rate'])} | {ci} | "
                f"{t['attempts']} | {_pct(t['collision_attempt_rate'])} | "
                f"{_pct(t.get('collided_any_phase_rate', math.nan))} | "
                f"{_pct(t.get('target_disturbed_rate', math.nan))} | "
                f"{_pct(t['gsr_collision_rate'])} |"
            )
    return lines


def plot_report(report: dict[str, Any], records: Sequence[Record], out: Path) -> None:
    """``rates.png`` (success and collision rate per policy) and ``scenes.png`` (outcomes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(report["policies"])
    if not names:
        return
    succ = [report["policies"][n]["success_rate"] for n in names]
    coll = [report["policies"][n]["collision_attempt_rate"] for n in names]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(3.8 + 1.6 * len(names), 3.2))
    ax.bar(x - 0.2, succ, 0.4, label="success rate")
    ax.bar(x + 0.2, coll, 0.4, label="attempts with a collision")
    ax.axhline(PAPER_REAL_ROBOT_SUCCESS, color="k", ls="--", lw=1, label="paper (real robot)")
    ax.set_xticks(x, names)
    ax.set_ylim(0, 1.05)
    # beside the axes: inside, it would cover some policy's bars
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    ax.set_title(f"{report['task']} ({report['object_set']} objects)")
    fig.tight_layout()
    fig.savefig(out / "rates.png", dpi=120)
    plt.close(fig)

    codes = {o.value: i for i, o in enumerate(GraspOutcome)}
    fig, axes = plt.subplots(1, len(names), figsize=(2.5 + 2.5 * len(names), 4), squeeze=False)
    for ax, name in zip(axes[0], names):
        rs = [r for r in records if r["policy"] == name]
        n_s = max(r["scene"] for r in rs) + 1
        n_a = max(r["attempt"] for r in rs) + 1
        grid = np.full((n_s, n_a), np.nan)
        for r in rs:
            grid[r["scene"], r["attempt"]] = codes[r["outcome"]]
        ax.imshow(grid, cmap="tab10", vmin=0, vmax=9, aspect="auto")
        ax.set_title(name)
        ax.set_xlabel("attempt")
        ax.set_ylabel("scene")
    handles = [plt.Rectangle((0, 0), 1, 1, color=plt.cm.tab10(i / 9)) for i in codes.values()]
    fig.legend(handles, list(codes), loc="lower center", ncol=5, fontsize=7)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.savefig(out / "scenes.png", dpi=120)
    plt.close(fig)


def load_baseline(path: Path) -> dict[str, Any]:
    """A baseline ``report.json`` for :func:`check_regression`.

    Raises:
        NcdBenchError: missing, not JSON, or without per-policy success rates.
    """
    path = Path(path)
    if not path.is_file():
        raise NcdBenchError(f"baseline report not found: {path}")
    try:
        baseline = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise NcdBenchError(f"baseline report {path} is not JSON: {exc}") from None
    policies = baseline.get("policies") if isinstance(baseline, dict) else None
    if not isinstance(policies, dict) or not all(
        isinstance(v, dict) and isinstance(v.get("success_rate"), (int, float))
        for v in policies.values()
    ):
        raise NcdBenchError(
            f"baseline report {path} has no 'policies' mapping of policy -> {{'success_rate': x}} "
            "(an ncd-bench report.json)"
        )
    return baseline


def check_regression(report: dict[str, Any], baseline_path: Path, tolerance: float) -> list[str]:
    """Messages for every policy whose success rate fell below baseline - tolerance."""
    if not (math.isfinite(tolerance) and tolerance >= 0):
        raise NcdBenchError(f"tolerance must be a finite number >= 0, got {tolerance}")
    baseline = load_baseline(baseline_path)
    problems = []
    for name, base in baseline["policies"].items():
        now = report["policies"].get(name)
        if now is None:
            problems.append(f"{name}: in the baseline but not in this run")
        elif now["success_rate"] < base["success_rate"] - tolerance:
            problems.append(
                f"{name}: success rate {now['success_rate']:.3f} < baseline {base['success_rate']:.3f} - tolerance {tolerance}"
            )
    return problems
