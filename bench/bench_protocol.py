"""Time the grasping protocol: one attempt, the full real-robot table, 1 vs 2 workers.

    python bench/bench_protocol.py [--task real_robot_table] [--policy antipodal] [--scenes 20]

Prints a Markdown table: median wall time of one attempt (re-imaging, planning, approach,
close, lift, hold), the whole protocol with 1 and 2 worker processes, and the speed-up.
Goals: one attempt <= 0.7 s median (issue 21; issue 4 asked 1.0 s); the full 20 x 5 protocol <= 5 min on 2 cores;
2 workers >= 1.7x faster than 1.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from ncd_bench.runner import run_benchmark


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--task", default="real_robot_table")
    parser.add_argument("--policy", default="antipodal")
    parser.add_argument("--scenes", type=int, default=None)
    args = parser.parse_args()
    rows = []
    walls = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "run"
            t0 = time.perf_counter()
            report = run_benchmark(
                args.task, [args.policy], out, workers=workers, scenes=args.scenes, progress=False
            )
            walls[workers] = time.perf_counter() - t0
            records = [
                json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()
            ]
        if workers == 1:
            durations = [r["duration_s"] for r in records]
            rows.append(
                (
                    "one attempt, median (capture + plan + execute)",
                    f"{statistics.median(durations):.2f} s",
                    "<= 0.7 s",
                )
            )
            rows.append(
                (
                    "  of which capture (multi-view depth + fusion)",
                    f"{statistics.median(r['capture_s'] for r in records):.2f} s",
                    "",
                )
            )
            rows.append(
                (
                    "  of which planning",
                    f"{statistics.median(r['plan_s'] for r in records):.2f} s",
                    "",
                )
            )
            rows.append(
                (
                    "  of which execution (physics)",
                    f"{statistics.median(r['execute_s'] for r in records):.2f} s",
                    "",
                )
            )
            success = report["policies"][args.policy]["success_rate"]
        rows.append(
            (
                f"whole protocol, {workers} worker(s) ({len(records)} attempts)",
                f"{walls[workers]:.0f} s",
                "<= 300 s" if workers == 1 else "",
            )
        )
    rows.append(("speed-up, 2 workers vs 1", f"{walls[1] / walls[2]:.2f}x", ">= 1.7x"))
    print(
        f"\nProtocol timing: task {args.task}, policy {args.policy} (success rate {success:.0%})\n"
    )
    print("| figure | measured | goal |\n|---|---|---|")
    for name, value, goal in rows:
        print(f"| {name} | {value} | {goal} |")


if __name__ == "__main__":
    main()
