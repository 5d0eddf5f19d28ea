"""How much does the table depend on the contact model? The protocol under contact variants.

Every variant is the task with one ``robot`` key changed (pad friction, torsional friction,
no-slip iterations, grip force: the task keys a user sets the same way), run by the benchmark
runner into ``OUT/<variant>`` (resumable, one folder per variant, so the runs never mix).
Prints, and writes to ``OUT/sensitivity.md`` / ``.json``, success and attempts with a collision
per policy and variant, and whether the policies' order by success holds.

Usage::

    MUJOCO_GL=egl .venv/bin/python bench/contact_sensitivity.py --scenes 10 --workers 2 \\
        --out out/contact_sensitivity
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from ncd_bench.config import load_task  # noqa: E402
from ncd_bench.runner import run_benchmark  # noqa: E402

#: name -> robot keys changed from the task's (the first row is the task itself).
VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "pad friction 0.8": {"pad_friction": 0.8},
    "pad friction 1.0": {"pad_friction": 1.0},
    "no torsional friction": {"pad_torsional_friction": False},
    "no no-slip iterations": {"noslip_iterations": 0},
    "grip force 40 N": {"grip_force": 40.0},
    "grip force 100 N": {"grip_force": 100.0},
    # Menagerie's four-bar model with its own contact settings and grip force (a cross-check;
    # its scenes settle slightly differently, docs/gripper.md).
    "Menagerie's 2F-85": {"gripper": "menagerie"},
}


def folder_name(variant: str) -> str:
    return variant.replace(" ", "_").replace(".", "").replace("'", "")


def order(rates: dict[str, float]) -> list[str]:
    return sorted(rates, key=lambda p: -rates[p])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="real_robot_table")
    parser.add_argument("--policy", action="append", default=None)
    parser.add_argument("--variant", action="append", default=None, choices=list(VARIANTS))
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("out/contact_sensitivity"))
    args = parser.parse_args()
    policies = args.policy or ["ncd", "grasp-only", "antipodal"]
    base = load_task(args.task)
    rows: dict[str, dict[str, Any]] = {}
    for name in args.variant or list(VARIANTS):
        task = base.replace(robot=dataclasses.replace(base.robot, **VARIANTS[name]))
        report = run_benchmark(
            task,
            policies,
            args.out / folder_name(name),
            workers=args.workers,
            resume=True,
            scenes=args.scenes,
            progress=True,
        )
        rows[name] = {
            p: {
                "success_rate": report["policies"][p]["success_rate"],
                "collision_attempt_rate": report["policies"][p]["collision_attempt_rate"],
                "attempts": report["policies"][p]["attempts"],
            }
            for p in policies
        }
    reference = order({p: rows[next(iter(rows))][p]["success_rate"] for p in policies})
    head = " | ".join(f"`{p}` success / with a collision" for p in policies)
    lines = [
        f"`{args.task}`, {args.scenes} scenes per variant, dev seeds; order = policies by "
        f"success, compared with the first row's ({' > '.join(reference)}).",
        "",
        f"| variant | {head} | order holds |",
        "|---|" + "---|" * len(policies) + "---|",
    ]
    for name, per in rows.items():
        cells = " | ".join(
            f"{100 * per[p]['success_rate']:.0f}% / {100 * per[p]['collision_attempt_rate']:.0f}%"
            for p in policies
        )
        holds = order({p: per[p]["success_rate"] for p in policies}) == reference
        lines.append(f"| {name} | {cells} | {'yes' if holds else '**no**'} |")
    text = "\n".join(lines) + "\n"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "sensitivity.md").write_text(text)
    (args.out / "sensitivity.json").write_text(json.dumps(rows, indent=1))
    print(text)


if __name__ == "__main__":
    main()
