"""Two policies of ``ncd-bench bench`` runs, compared: success and attempts with a collision.

For each pair ``A:B`` it prints the counts, the relative reduction of B's attempts with a
physical collision by A (the issue's goal: ``ncd`` at least 30% fewer than ``grasp-only``) and
two-sided Fisher exact tests (``scipy.stats.fisher_exact``) of both proportions. The runs must
cover the same scenes (same task and scene count); policies may come from different folders.

Usage::

    .venv/bin/python bench/compare_policies.py out/rrt_100 out/rrt_100_housing \\
        --pair ncd:grasp-only --pair ncd-housing:grasp-only-housing
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from scipy.stats import fisher_exact


def load_policies(folders: list[Path]) -> dict[str, dict[str, Any]]:
    """Policy name -> its entry of ``report.json``, over all folders (later ones win)."""
    out: dict[str, dict[str, Any]] = {}
    for folder in folders:
        report = json.loads((folder / "report.json").read_text())
        for name, entry in report["policies"].items():
            out[name] = {**entry, "folder": str(folder), "task": report["task"]}
    return out


def compare(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Counts, the relative reduction of attempts with collision and Fisher p-values."""
    if a["scenes"] != b["scenes"] or a["task"] != b["task"]:
        raise SystemExit(
            f"not the same scenes: {a['task']} x {a['scenes']} against {b['task']} x {b['scenes']}"
        )
    coll = [round(p["collision_attempt_rate"] * p["attempts"]) for p in (a, b)]
    succ = [p["successes"] for p in (a, b)]
    n = [p["attempts"] for p in (a, b)]
    _, p_coll = fisher_exact([[coll[0], n[0] - coll[0]], [coll[1], n[1] - coll[1]]])
    _, p_succ = fisher_exact([[succ[0], n[0] - succ[0]], [succ[1], n[1] - succ[1]]])
    rate = [c / m for c, m in zip(coll, n, strict=True)]
    return {
        "attempts": n,
        "attempts_with_collision": coll,
        "fewer_collision_attempts": 1.0 - rate[0] / rate[1] if rate[1] else float("nan"),
        "p_collision": float(p_coll),
        "successes": succ,
        "p_success": float(p_succ),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("folders", nargs="+", type=Path, help="ncd-bench bench output folders")
    parser.add_argument(
        "--pair", action="append", required=True, metavar="A:B", help="compare A against B"
    )
    args = parser.parse_args()
    policies = load_policies(args.folders)
    print(
        "| A | B | attempts | attempts with collision, A / B | A's fewer | p (Fisher) "
        "| successes, A / B | p (Fisher) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for pair in args.pair:
        name_a, sep, name_b = pair.partition(":")
        missing = [n for n in (name_a, name_b) if n not in policies]
        if not sep or missing:
            raise SystemExit(
                f"--pair {pair}: unknown policies {missing}; runs have {sorted(policies)}"
            )
        c = compare(policies[name_a], policies[name_b])
        print(
            f"| {name_a} | {name_b} | {c['attempts'][0]} | "
            f"{c['attempts_with_collision'][0]} / {c['attempts_with_collision'][1]} | "
            f"{100 * c['fewer_collision_attempts']:.0f}% | {c['p_collision']:.3g} | "
            f"{c['successes'][0]} / {c['successes'][1]} | {c['p_success']:.3g} |"
        )


if __name__ == "__main__":
    main()
