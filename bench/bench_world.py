"""Print the simulated world's figures (scene generation, depth render, fusion, asset import).

python bench/bench_world.py [--task real_robot_table] [--scenes 5]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from ncd_bench.world_timing import run_world_timing  # noqa: E402

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--task", default="real_robot_table")
    parser.add_argument("--scenes", type=int, default=5)
    args = parser.parse_args()
    run_world_timing(args.task, n_scenes=args.scenes)
