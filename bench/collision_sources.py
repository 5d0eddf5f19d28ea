"""Which physical collisions the exact check C(P, G) can see: the GSR against the simulated robot.

The collision labels (and so the NCD) are the paper's exact check: points of the complete scene
inside the Grasp Safety Region of the *final* grasp pose (``ncd_bench.collision``, paper eq. 2;
the GSR is the paper's 2 cm slab through the fingers plus the base and approach volumes). The
benchmark's collision count is physical: any contact of the arm or the gripper with the table
or a non-target object during transit and approach (``ncd_bench.executor``). Every attempt
record of a run carries both (``collided`` and ``gsr_collision``), so each executed grasp falls
in one of:

* sim collision, exact check flags it: a collision a GSR-based method can learn to avoid;
* sim collision, exact check says free: outside the GSR's model (the 7.5 cm tall palm housing,
  the arm, the transit motion), invisible to every GSR-based method, the oracle's included;
* no sim collision, exact check flags it: points in the GSR that the motion did not push
  (a finger brushing an object below the 0.5 N event threshold, the closing region's margin).

Usage (on the output of ``ncd-bench bench``, e.g. ``make bench``)::

    .venv/bin/python bench/collision_sources.py [out/real_robot_table]

prints a Markdown table and writes ``DIR/collision_sources.md``.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def _body_kind(name: str) -> str:
    if name.startswith("ur10/"):
        return "arm"
    return "palm" if "base" in name else "fingers"


def tabulate(records: list[dict[str, Any]]) -> dict[str, dict[str, int]]:
    """Per policy: executed grasps by (sim collision, exact check), and unseen ones by part."""
    table: dict[str, Counter[str]] = {}
    for r in records:
        if r.get("gsr_collision") is None:
            continue  # no grasp executed, or a run from before the exact check was recorded
        c = table.setdefault(r["policy"], Counter())
        sim, exact = bool(r["collided"]), bool(r["gsr_collision"])
        c["executed"] += 1
        c[f"sim {'collision' if sim else 'free'}, exact {'collides' if exact else 'free'}"] += 1
        if sim and not exact:
            for kind in {_body_kind(e["robot_body"]) for e in r["collision_events"]}:
                c[f"unseen {kind}"] += 1
    return {k: dict(v) for k, v in table.items()}


def markdown(table: dict[str, dict[str, int]]) -> str:
    lines = [
        "| policy | executed grasps | exact check flags | sim collision, flagged "
        "| sim collision, not flagged | flagged, no sim collision "
        "| unflagged collisions by part: fingers / palm / arm |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, c in table.items():
        flagged = c.get("sim collision, exact collides", 0) + c.get("sim free, exact collides", 0)
        lines.append(
            f"| {name} | {c['executed']} | {flagged} | {c.get('sim collision, exact collides', 0)} "
            f"| {c.get('sim collision, exact free', 0)} | {c.get('sim free, exact collides', 0)} "
            f"| {c.get('unseen fingers', 0)} / {c.get('unseen palm', 0)} / {c.get('unseen arm', 0)} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, nargs="?", default=ROOT / "out" / "real_robot_table")
    args = parser.parse_args()
    path = args.run / "results.jsonl"
    if not path.is_file():
        raise SystemExit(f"{path}: no such file (run `ncd-bench bench ... --out {args.run}` first)")
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    table = tabulate(records)
    if not table:
        raise SystemExit(f"{path}: no record carries gsr_collision (a run older than the check)")
    text = markdown(table)
    (args.run / "collision_sources.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
