"""What the learned policies' failure memory does: the protocol with it on and off.

After an attempt lifts nothing, the runner passes the executed grasp to the next plan
(``PlanContext.failed``), and the learned policies drop the candidates within NMS distance of it
(``LearnedPolicy.avoid_failed``, on by default; not in the paper). This script runs the
real-robot protocol for ``ncd`` and ``grasp-only`` with the memory off (and, with ``--both``, on)
and writes ``OUT/report.md``. The rows with it on are those of ``make bench``.

Usage::

    .venv/bin/python bench/failure_memory.py [--out out/failure_memory] [--scenes 20] [--both]
        [--weights ncd_bench/models/weights/ncd_procedural.pt]

It runs in one process (the policies are built here, not found by name in workers): about
5 minutes per policy on this machine.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ncd_bench.models.policy import LearnedPolicy, default_weights
from ncd_bench.policies import register_policy
from ncd_bench.runner import run_benchmark

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "failure_memory")
    parser.add_argument("--task", default="real_robot_table")
    parser.add_argument("--scenes", type=int, default=None, help="override protocol.scenes")
    parser.add_argument("--weights", type=Path, default=None)
    parser.add_argument("--both", action="store_true", help="also run with the memory on")
    parser.add_argument(
        "--policies", nargs="+", default=["ncd", "grasp-only"], choices=["ncd", "grasp-only"]
    )
    args = parser.parse_args()
    weights = args.weights or default_weights()
    names = []
    for base in args.policies:
        for avoid in (False, True) if args.both else (False,):
            name = f"{base} ({'with' if avoid else 'no'} failure memory)"

            def make(base: str = base, avoid: bool = avoid, name: str = name) -> LearnedPolicy:
                return LearnedPolicy(
                    name=name, use_ncd=base == "ncd", weights=weights, avoid_failed=avoid
                )

            register_policy(name)(make)
            names.append(name)
    run_benchmark(args.task, names, args.out, workers=1, resume=True, scenes=args.scenes)
    print((args.out / "report.md").read_text())


if __name__ == "__main__":
    main()
