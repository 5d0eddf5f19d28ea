"""Which objects the 2F-85 can pick up at all: each object alone on the table, lifted by physics.

The paper's real-robot objects were chosen for its gripper; a random draw from a generic object
set is not. An object whose common rest poses are wider than the 85 mm stroke in every direction
the fingers can close (a sugar box lying flat: 89 x 175 mm seen from above, 38 mm tall, nothing
below it to close on) is lifted only now and then, by odd edge grasps. Every scene that contains
it caps every policy's success, and the benchmark then measures the object set rather than the
planner. VGN's object sets are filtered for its gripper for the same reason.

:func:`measure_object_fit` drops each object **alone** on the table ``drops`` times (the task's
placement: random orientation, settled by physics, seeds apart from the benchmark's and the
training data's) and lets each policy (default: the ``label-oracle``, which plans on the true
meshes) make up to ``attempts`` physical grasp attempts. An object *fits* when at least
``min_rate`` of its drops end lifted by some policy. ``ncd-bench fit-objects TASK`` runs it; the
benchmark task ``real_robot_table`` draws from the objects that fit (the measured table is in its
YAML).

Results are appended to ``OUT/drops.jsonl`` as they come, so a cut-off run resumes where it
stopped (``OUT/fit_config.json`` records the task and attempt count; a run with others refuses
that folder); ``OUT/object_fit.json`` and ``OUT/object_fit.md`` hold the summary.
"""

from __future__ import annotations

import dataclasses
import json
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import as_completed
from pathlib import Path
from typing import Any

from ncd_bench.assets import library as asset_lib
from ncd_bench.config import TaskConfig, load_task
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.policy_api import make_policy
from ncd_bench.process_pool import spawn_pool
from ncd_bench.runner import SceneJob, _single_threaded_worker, run_scene
from ncd_bench.scene import resolve_object_set

SEED_BASE = 500_000  # far from the benchmark's (protocol.seed + i) and datagen's seeds


def single_object_task(task: TaskConfig, name: str, drops: int, attempts: int) -> TaskConfig:
    """``task`` with one object (``name``) per scene, ``drops`` scenes of ``attempts`` tries
    (whatever the task's own ``protocol.mode``: a drop is no clutter-removal round)."""
    objects = dataclasses.replace(task.objects, names=(name,), count=1, novel=())
    protocol = dataclasses.replace(
        task.protocol,
        mode="attempts",
        scenes=drops,
        attempts_per_scene=attempts,
        stop_when_clear=True,
        max_consecutive_failures=0,
        seed=SEED_BASE,
    )
    return task.replace(name=f"{task.name}/fit/{name}", objects=objects, protocol=protocol)


def _run_drop(job: SceneJob) -> dict[str, Any]:
    records = run_scene(job)
    return {
        "object": job.task.objects.names[0],  # type: ignore[index]
        "policy": job.policy,
        "drop": job.scene_index,
        "lifted": any(r["success"] for r in records),
        "outcomes": [r["outcome"] for r in records],
    }


def _read_drops(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line cut off by a crash: that drop is simply run again
    return rows


def measure_object_fit(
    task: TaskConfig | str,
    out: Path,
    *,
    object_set: str | None = None,
    names: Sequence[str] | None = None,
    policies: Sequence[str] = ("label-oracle",),
    drops: int = 10,
    attempts: int = 3,
    min_rate: float = 0.8,
    workers: int = 1,
    progress: bool = True,
) -> dict[str, Any]:
    """Lift rate of every object alone on the table; writes ``out/object_fit.{json,md}``.

    Raises:
        NcdBenchError: bad counts or rate, an unknown policy, or an unknown object.
    """
    from tqdm import tqdm

    if drops < 1 or attempts < 1:
        raise NcdBenchError(f"drops and attempts must be >= 1, got {drops} and {attempts}")
    if not 0.0 < min_rate <= 1.0:
        raise NcdBenchError(f"min_rate must be in (0, 1], got {min_rate}")
    for p in policies:
        make_policy(p)  # fail fast on an unknown name
    task = load_task(task) if isinstance(task, str) else task
    object_set = object_set or resolve_object_set(task)
    task = task.replace(objects=dataclasses.replace(task.objects, set=object_set, names=None))
    assets = asset_lib.load_object_set(object_set, names=names, progress=progress)
    names = [a.name for a in assets]

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    # Drops on disk are only reused under the same task and attempts (objects, policies and the
    # drop count may change between runs; each drop is keyed by them).
    recipe = {"task": task.to_dict(), "attempts": attempts}
    recipe_path = out / "fit_config.json"
    if recipe_path.is_file() and json.loads(recipe_path.read_text()) != recipe:
        raise NcdBenchError(
            f"{out} holds drops of another task or attempt count ({recipe_path}); use another out"
        )
    recipe_path.write_text(json.dumps(recipe, indent=1) + "\n")
    drops_path = out / "drops.jsonl"
    rows = [
        r
        for r in _read_drops(drops_path)
        if r["object"] in names and r["policy"] in policies and r["drop"] < drops
    ]
    done = {(r["object"], r["policy"], r["drop"]) for r in rows}
    jobs = [
        SceneJob(task=single_object_task(task, n, drops, attempts), policy=p, scene_index=i)
        for n in names
        for p in policies
        for i in range(drops)
        if (n, p, i) not in done
    ]
    bar = tqdm(total=len(jobs), desc="object fit", unit="drop", disable=not progress)
    with drops_path.open("a") as f:

        def keep(row: dict[str, Any]) -> None:
            rows.append(row)
            f.write(json.dumps(row) + "\n")
            f.flush()
            bar.update(1)

        if workers > 1:
            # spawned (ncd_bench.process_pool): clean GL state, as in bench.py
            with spawn_pool(workers, initializer=_single_threaded_worker) as pool:
                for fut in as_completed([pool.submit(_run_drop, j) for j in jobs]):
                    keep(fut.result())
        else:
            for job in jobs:
                keep(_run_drop(job))
    bar.close()

    per: dict[str, dict[str, Any]] = {}
    for n in names:
        mine = [r for r in rows if r["object"] == n]
        lifted_drops = {r["drop"] for r in mine if r["lifted"]}
        per[n] = {
            "drops": drops,
            "lifted": len(lifted_drops),
            "rate": len(lifted_drops) / drops,
            "lifted_by": {p: sum(r["lifted"] for r in mine if r["policy"] == p) for p in policies},
            "outcomes": dict(Counter(f"{r['policy']}:{o}" for r in mine for o in r["outcomes"])),
        }
    fit = sorted(n for n, r in per.items() if r["rate"] >= min_rate)
    result = {
        "task": task.name,
        "object_set": object_set,
        "policies": list(policies),
        "drops": drops,
        "attempts": attempts,
        "min_rate": min_rate,
        "objects": per,
        "fit": fit,
        "unfit": sorted(set(per) - set(fit)),
    }
    (out / "object_fit.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "object_fit.md").write_text(fit_markdown(result))
    return result


def fit_markdown(result: dict[str, Any]) -> str:
    """The per-object table of :func:`measure_object_fit`'s result, worst first."""
    policies = result["policies"]
    cols = " | ".join(f"lifted by `{p}`" for p in policies)
    lines = [
        f"Each object alone on the table, {result['drops']} drops, <= {result['attempts']} "
        f"attempts per drop; fits = lifted in >= {result['min_rate']:.0%} of its drops.",
        "",
        f"| object | {cols} | lifted by any | rate | fits |",
        "|---|" + "---|" * len(policies) + "---|---|---|",
    ]
    for name, row in sorted(result["objects"].items(), key=lambda kv: (kv[1]["rate"], kv[0])):
        fits = "yes" if row["rate"] >= result["min_rate"] else "**no**"
        by = " | ".join(str(row["lifted_by"][p]) for p in policies)
        lines.append(f"| {name} | {by} | {row['lifted']} | {row['rate']:.0%} | {fits} |")
    lines += ["", "fit: " + " ".join(result["fit"]), "unfit: " + " ".join(result["unfit"])]
    return "\n".join(lines) + "\n"
