"""Where one attempt's time goes (issue 21, part 7): a profile by stage of the protocol.

Runs ``--scenes`` scenes of ``--task`` for ``--policy`` in this process under ``cProfile`` (after
one scene that warms the caches and loads the weights) and prints, per attempt, the wall time
of each stage: the capture (rendering, the depth-noise model, TSDF fusion), the plan, and the
execution (MuJoCo's physics steps, the contact monitor, inverse kinematics, the state check),
plus the exact collision check of the record. cProfile adds a few per cent of overhead to
Python-heavy stages; the ``median`` rows are the records' own timings, without it.

Usage::

    .venv/bin/python bench/profile_attempt.py [--task real_robot_table] [--policy ncd]
        [--scenes 3] [--json out/profile_attempt.json]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import statistics
import time
from pathlib import Path

from ncd_bench.config import load_task
from ncd_bench.provenance import cpu_model
from ncd_bench.runner import SceneJob, run_scene
from ncd_bench.scene import load_task_assets

#: Stage -> (file suffix, function name) whose cumulative time it is; "tottime" entries count a
#: function's own time (MuJoCo's C calls).
STAGES = {
    "capture": ("wrist_camera.py", "capture", "cumtime"),
    "  rendering (MuJoCo off-screen)": ("rendering.py", "render_depth", "cumtime"),
    "  depth noise model": ("camera_model.py", "apply_depth_noise", "cumtime"),
    "  TSDF fusion + cloud": ("fusion.py", "fuse_views", "cumtime"),
    "plan": ("episode.py", "plan", "cumtime"),
    "execute": ("executor.py", "execute_grasp", "cumtime"),
    "  physics steps (mj_step)": ("~", "<built-in method mujoco._functions.mj_step>", "tottime"),
    "  contact monitor": ("executor.py", "__call__", "cumtime"),
    "  inverse kinematics": ("robot.py", "ik", "cumtime"),
    "  state check": ("robot.py", "check_state", "cumtime"),
    "exact C(P, G) of the record": ("labels.py", "collides", "cumtime"),
}


def stage_times(stats: pstats.Stats) -> dict[str, float]:
    """Seconds per stage of :data:`STAGES` in ``stats``."""
    out = {}
    for stage, (suffix, func, column) in STAGES.items():
        total = 0.0
        for (filename, _, name), (_, _, tottime, cumtime, _) in stats.stats.items():  # type: ignore[attr-defined]
            if name == func and filename.endswith(suffix):
                total += tottime if column == "tottime" else cumtime
        out[stage] = total
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="real_robot_table")
    parser.add_argument("--policy", default="ncd")
    parser.add_argument("--scenes", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    task = load_task(args.task)
    load_task_assets(task, progress=False)
    run_scene(SceneJob(task, args.policy, 0))  # warm-up: weights, caches, GL context
    profiler = cProfile.Profile()
    t0 = time.perf_counter()
    profiler.enable()
    records = [
        r for i in range(1, 1 + args.scenes) for r in run_scene(SceneJob(task, args.policy, i))
    ]
    profiler.disable()
    wall = time.perf_counter() - t0
    n = len(records)
    per_attempt = {k: v / n for k, v in stage_times(pstats.Stats(profiler)).items()}
    medians = {
        k: statistics.median(r[k] for r in records)
        for k in ("duration_s", "capture_s", "plan_s", "execute_s")
    }
    print(
        f"{args.task}, {args.policy}: {args.scenes} scenes, {n} attempts, {wall:.1f} s "
        f"under cProfile ({cpu_model()})\n"
    )
    print("| stage | s / attempt (mean, profiled) |\n|---|---|")
    for stage, seconds in per_attempt.items():
        print(f"| {stage} | {seconds:.3f} |")
    print("\n| from the records (no profiler) | median s |\n|---|---|")
    for key, seconds in medians.items():
        print(f"| {key} | {seconds:.3f} |")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        payload = {"task": args.task, "policy": args.policy, "attempts": n, "cpu": cpu_model()}
        args.json.write_text(json.dumps({**payload, "stages": per_attempt, "medians": medians}))


if __name__ == "__main__":
    main()
