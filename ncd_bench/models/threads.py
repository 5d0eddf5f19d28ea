"""The torch thread count of the learned policies' plan: the same whatever runs it.

torch's CPU kernels (the oneDNN convolutions, matrix products, reductions) split their sums by
thread, so one observation planned on 1 and on 2 threads gives grasps and scores that differ in
their last bits, and near-ties then rank differently. ``ncd-bench bench --workers 2`` used to
plan on one thread per worker, ``--workers 1``, ``--ray`` and the env's agents on torch's default
(the core count): the same task and seeds gave other results on another worker count. Every
:class:`~ncd_bench.models.policy.LearnedPolicy` now plans on :data:`PLAN_THREADS`, and
``run.json`` records it (:mod:`ncd_bench.runner`).

This module imports torch only when a plan runs, so the runner can record the count without it.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

#: torch CPU threads of every learned plan. One, so that N benchmark workers on N cores never
#: oversubscribe them. Its cost, ``bench/bench_ncd.py`` (shipped weights, 8 held-out YCB scenes
#: x 3, median) on the 2-core AMD EPYC while a training job kept both cores busy: 141 ms per
#: plan on 1 thread, 555 ms on 2 (they fight the training for the cores); docs/models.md's 105 ms
#: are 2 threads on the idle machine. Within the 200 ms goal.
PLAN_THREADS = 1


@contextmanager
def plan_threads() -> Iterator[None]:
    """Run the block on :data:`PLAN_THREADS` torch threads; torch's count is restored after."""
    import torch

    previous = torch.get_num_threads()
    if previous != PLAN_THREADS:
        torch.set_num_threads(PLAN_THREADS)
    try:
        yield
    finally:
        if torch.get_num_threads() != previous:
            torch.set_num_threads(previous)
