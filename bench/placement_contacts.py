"""Which scenes would start with an object inside the robot or another object.

``pile`` stacks its drops in a column above the region with no height cap, so a tall column can
reach the gripper at its home pose. ``placement.redraw_start_contacts`` (on by default) redraws
such placements. This prints, per seed, the placement attempts that start with a penetrating
contact (robot or object-object, contact distance < 0), with the check off and with it on, and
which accepted scenes start so with the check off (tasks/train_scenes.yaml keeps it off so that
the shipped weights' data is regenerated bit for bit).

Usage::

    .venv/bin/python bench/placement_contacts.py [--task real_robot_table] [--seeds 0 100]
"""

from __future__ import annotations

import argparse
import dataclasses

import ncd_bench.scene as scene_lib
from ncd_bench.config import load_task


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="real_robot_table")
    parser.add_argument("--seeds", type=int, nargs=2, default=[0, 100], metavar=("FIRST", "END"))
    args = parser.parse_args()
    task = load_task(args.task)
    pool = scene_lib.load_task_assets(task)
    place = scene_lib._place_objects
    inside: list[bool] = []

    def spy(model, data, chosen, body_ids, task, rng):  # the placement, then the contact check
        found = place(model, data, chosen, body_ids, task, rng)
        inside.append(found and scene_lib._starts_inside_something(model, data, body_ids))
        return found

    scene_lib._place_objects = spy
    n = args.seeds[1] - args.seeds[0]
    for redraw in (False, True):
        run = dataclasses.replace(
            task, placement=dataclasses.replace(task.placement, redraw_start_contacts=redraw)
        )
        accepted, redrawn = [], 0
        for seed in range(*args.seeds):
            inside.clear()
            scene_lib.generate_scene(run, seed, pool)
            redrawn += sum(inside) if redraw else 0
            if not redraw and any(inside):
                print(
                    f"seed {seed}: attempts starting inside something {inside} (the last is the scene)"
                )
            if inside and inside[-1]:
                accepted.append(seed)
        print(
            f"{args.task}, redraw_start_contacts={redraw}: {len(accepted)} of {n} scenes start "
            f"with an object inside something: {accepted}"
            + (f"; {redrawn} placements redrawn" if redraw else "")
        )


if __name__ == "__main__":
    main()
