"""Micro-benchmark of the UR10 kinematics: FK and IK time per call, and the IK success rate.

Usage: ``python bench/bench_ik.py [--n 1000] [--seed 0]``

Poses are made by sampling joints uniformly within :data:`UR10_LIMITS` and running FK, so every
pose is reachable by construction and the success rate should be 100 %. Timings are the median
over single calls (one pose at a time, as a controller would call them), in microseconds.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ncd_bench.exceptions import UnreachableError
from ncd_bench.kinematics import UR10_LIMITS, forward_kinematics, ik_all, ik_error, solve_ik


def _median_us(fn: Callable[[Any], object], args_list: list[Any]) -> float:
    """Median wall time of ``fn(a)`` over the arguments, in microseconds."""
    times = np.empty(len(args_list))
    for i, a in enumerate(args_list):
        t0 = time.perf_counter()
        fn(a)
        times[i] = time.perf_counter() - t0
    return float(np.median(times) * 1e6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000, help="number of random poses")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    args = parser.parse_args()

    rng = np.random.default_rng(args.seed)
    qs = rng.uniform(UR10_LIMITS.lower, UR10_LIMITS.upper, size=(args.n, 6))
    poses = list(forward_kinematics(qs))

    fk_us = _median_us(forward_kinematics, list(qs))
    t0 = time.perf_counter()
    forward_kinematics(qs)
    fk_batch_us = (time.perf_counter() - t0) / args.n * 1e6
    ik_all_us = _median_us(ik_all, poses)
    solve_us = _median_us(solve_ik, poses)

    ok, n_sols, worst_pos, worst_rot = 0, [], 0.0, 0.0
    for T in poses:
        n_sols.append(len(ik_all(T)))
        try:
            q = solve_ik(T)
        except UnreachableError:
            continue
        pos, rot = ik_error(q, T)
        if pos < 1e-4 and rot < 1e-3 and UR10_LIMITS.contains(q, tol=0.0):
            ok += 1
        worst_pos, worst_rot = max(worst_pos, pos), max(worst_rot, rot)

    print(f"poses: {args.n} random reachable (joints uniform within UR10_LIMITS)")
    print(f"forward_kinematics: median {fk_us:8.1f} us/call   (batched: {fk_batch_us:.2f} us/pose)")
    print(f"ik_all:             median {ik_all_us:8.1f} us/call")
    print(f"solve_ik:           median {solve_us:8.1f} us/call")
    print(f"solve_ik success:   {ok}/{args.n} = {100.0 * ok / args.n:.2f} %")
    print(f"worst residual:     {worst_pos:.2e} m, {worst_rot:.2e} rad")
    counts = np.bincount(n_sols, minlength=9)
    print("solutions per pose: " + ", ".join(f"{k}: {c}" for k, c in enumerate(counts) if c))


if __name__ == "__main__":
    main()
