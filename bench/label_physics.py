"""Do the analytic grasp labels agree with physics? Labelled grasps executed in the simulation.

The detector's grasp score is trained on analytic labels (:mod:`ncd_bench.labels`: GraspNet's
force closure at friction levels ``mu``, the exact collision check, the emptiness check), yet
the label oracle lifts fewer objects than the learned policy. This script measures where the two
disagree: each object alone on the table (the task's placement, ``--drops`` seeded drops), its
labels computed on the true mesh, then a random sample of the labelled grasps executed one by
one from the same settled state (``--good`` grasps labelled good at ``mu <= 0.6`` and ``--bad``
labelled bad: force closure at no level, or empty), by the benchmark's executor.

Per family (``families`` set: the name before ``-``) and per label bin it prints the physics
lift rate, the agreement, and how the label-good grasps that failed failed (slipped, empty,
...). Unreachable grasps (no IK) say nothing about the label and are counted apart.

Results are appended to ``OUT/grasps.jsonl`` as they come (``--resume`` skips done drops);
``OUT/label_physics.json`` and ``OUT/label_physics.md`` hold the summary.

Usage::

    MUJOCO_GL=egl .venv/bin/python bench/label_physics.py --set families --per-family 4 \\
        --drops 2 --good 8 --bad 4 --workers 2 --out out/label_physics
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import multiprocessing  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from concurrent.futures import ProcessPoolExecutor, as_completed  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

#: Friction level at which a label counts as good (``label-oracle``'s ``mu_max``).
GOOD_MU = 0.6
#: Label bins, reported in this order.
BINS = ("good mu<=0.2", "good mu=0.4", "good mu=0.6", "fc only at mu>0.6", "no force closure",
        "empty")  # fmt: skip
#: Seeds of the drops: apart from the benchmark's, training data's and object fit's.
SEED_BASE = 700_000


def label_bin(mu: float, empty: bool) -> str:
    if empty:
        return "empty"
    if mu <= 0:
        return "no force closure"
    if mu <= 0.2 + 1e-6:
        return "good mu<=0.2"
    if mu <= 0.4 + 1e-6:
        return "good mu=0.4"
    if mu <= GOOD_MU + 1e-6:
        return "good mu=0.6"
    return "fc only at mu>0.6"


def family_of(name: str) -> str:
    return name.rpartition("-")[0] or name


def run_drop(job: dict[str, Any]) -> list[dict[str, Any]]:
    """Label one single-object scene and execute a sample of its labelled grasps."""
    from ncd_bench.config import load_task
    from ncd_bench.grasp_trials import run_trials
    from ncd_bench.label_config import LabelConfig
    from ncd_bench.labels import label_scene
    from ncd_bench.object_fit import single_object_task
    from ncd_bench.scene import generate_scene

    base = load_task(job["task"])
    base = base.replace(objects=dataclasses.replace(base.objects, set=job["set"]))
    task = single_object_task(base, job["object"], drops=job["drop"] + 1, attempts=1)
    seed = SEED_BASE + job["drop"]
    scene = generate_scene(task, seed)
    labels = label_scene(scene.geometry(), LabelConfig(), np.random.default_rng(seed))
    free = ~labels.collision
    good = np.flatnonzero(labels.good(GOOD_MU))
    bad = np.flatnonzero(free & ((labels.mu <= 0) | labels.empty))
    rng = np.random.default_rng([seed, 1])
    picks = [("good", i) for i in rng.permutation(good)[: job["good"]]]
    picks += [("bad", i) for i in rng.permutation(bad)[: job["bad"]]]
    index = np.array([i for _, i in picks], dtype=np.int64)
    results = run_trials(scene, labels.grasps[index]) if len(index) else []
    rows = []
    for (kind, i), result in zip(picks, results, strict=True):
        rows.append(
            {
                "object": job["object"],
                "family": family_of(job["object"]),
                "drop": job["drop"],
                "label": kind,
                "mu": float(labels.mu[i]),
                "empty": bool(labels.empty[i]),
                "bin": label_bin(float(labels.mu[i]), bool(labels.empty[i])),
                "outcome": result.outcome.value,
                "lifted": bool(result.success),
                "width": float(labels.grasps.widths[i]),
            }
        )
    return rows


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Lift rates per family and label bin, agreement, and the failures of good labels."""
    reachable = [r for r in rows if r["outcome"] != "unreachable"]

    def stats(rs: list[dict[str, Any]]) -> dict[str, Any]:
        good = [r for r in rs if r["label"] == "good"]
        bad = [r for r in rs if r["label"] == "bad"]
        agree = sum(r["lifted"] for r in good) + sum(not r["lifted"] for r in bad)
        return {
            "grasps": len(rs),
            "good": len(good),
            "good_lifted": sum(r["lifted"] for r in good),
            "bad": len(bad),
            "bad_lifted": sum(r["lifted"] for r in bad),
            "agreement": agree / len(rs) if rs else float("nan"),
            "good_failures": dict(Counter(r["outcome"] for r in good if not r["lifted"])),
        }

    families = sorted({r["family"] for r in reachable})
    per_bin = {}
    for b in BINS:
        rs = [r for r in reachable if r["bin"] == b]
        if rs:
            per_bin[b] = {"grasps": len(rs), "lifted": sum(r["lifted"] for r in rs)}
    return {
        "total": stats(reachable),
        "unreachable": len(rows) - len(reachable),
        "per_family": {f: stats([r for r in reachable if r["family"] == f]) for f in families},
        "per_bin": per_bin,
    }


def _pct(num: int, den: int) -> str:
    return f"{100 * num / den:.0f}% ({num}/{den})" if den else "n/a"


def markdown(summary: dict[str, Any], meta: dict[str, Any]) -> str:
    lines = [
        f"Labels vs physics: {meta['objects']} objects of `{meta['set']}`, {meta['drops']} drops "
        f"each, <= {meta['good']} label-good (force closure at mu <= {GOOD_MU}, collision-free, "
        f"not empty) and <= {meta['bad']} label-bad (collision-free; no force closure, or empty) "
        f"grasps per drop, executed from the same settled state. {summary['unreachable']} "
        "unreachable grasps left out.",
        "",
        "| family | grasps | label-good lifted | label-bad lifted | agreement | label-good failures |",
        "|---|---|---|---|---|---|",
    ]
    rows = list(summary["per_family"].items()) + [("**all**", summary["total"])]
    for fam, s in rows:
        fails = ", ".join(f"{k} {v}" for k, v in sorted(s["good_failures"].items())) or "-"
        lines.append(
            f"| {fam} | {s['grasps']} | {_pct(s['good_lifted'], s['good'])} | "
            f"{_pct(s['bad_lifted'], s['bad'])} | {100 * s['agreement']:.0f}% | {fails} |"
        )
    lines += ["", "| label bin | grasps | lifted |", "|---|---|---|"]
    for b, s in summary["per_bin"].items():
        lines.append(f"| {b} | {s['grasps']} | {_pct(s['lifted'], s['grasps'])} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    from tqdm import tqdm

    from ncd_bench.assets import load_object_set
    from ncd_bench.assets.families import FAMILY_NAMES, TRAIN_SEEDS, instance_name
    from ncd_bench.runner import _single_threaded_worker

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="real_robot_table", help="placement, robot, camera")
    parser.add_argument("--set", default="families", help="object set")
    parser.add_argument("--names", nargs="*", default=None, help="objects (default: see below)")
    parser.add_argument("--per-family", type=int, default=4, help="families: instances each")
    parser.add_argument("--drops", type=int, default=2)
    parser.add_argument("--good", type=int, default=8, help="label-good grasps per drop")
    parser.add_argument("--bad", type=int, default=4, help="label-bad grasps per drop")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("out/label_physics"))
    args = parser.parse_args()

    if args.names:
        names = args.names
    elif args.set == "families":
        names = [instance_name(f, s) for f in FAMILY_NAMES for s in TRAIN_SEEDS[: args.per_family]]
    else:
        names = None
    objects = [a.name for a in load_object_set(args.set, names=names, progress=True)]
    meta = {
        "task": args.task, "set": args.set, "objects": len(objects), "drops": args.drops,
        "good": args.good, "bad": args.bad, "good_mu": GOOD_MU,
    }  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "grasps.jsonl"
    rows = [json.loads(line) for line in path.read_text().splitlines()] if path.is_file() else []
    done = {(r["object"], r["drop"]) for r in rows}
    jobs = [
        {
            "task": args.task,
            "set": args.set,
            "object": o,
            "drop": d,
            "good": args.good,
            "bad": args.bad,
        }  # fmt: skip
        for o in objects
        for d in range(args.drops)
        if (o, d) not in done
    ]
    t0 = time.perf_counter()
    with path.open("a") as f, tqdm(total=len(jobs), desc="drops") as bar:

        def keep(new: list[dict[str, Any]]) -> None:
            rows.extend(new)
            f.writelines(json.dumps(r) + "\n" for r in new)
            f.flush()
            bar.update(1)

        if args.workers > 1:
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(args.workers, ctx, _single_threaded_worker) as pool:
                for fut in as_completed([pool.submit(run_drop, j) for j in jobs]):
                    keep(fut.result())
        else:
            for j in jobs:
                keep(run_drop(j))
    rows = [r for r in rows if r["object"] in set(objects) and r["drop"] < args.drops]
    summary = summarize(rows)
    meta.update(seconds=round(time.perf_counter() - t0, 1), machine=platform.processor() or "")
    (args.out / "label_physics.json").write_text(json.dumps({**meta, **summary}, indent=1))
    text = markdown(summary, meta)
    (args.out / "label_physics.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
