"""Which scenes start with an object inside the robot (a known placement weakness).

``pile`` stacks the drops in a column above the region with no height cap, so a tall column can
reach the gripper at its home pose. This prints, per seed, the placement attempts whose initial
poses touch a robot body, and which accepted scenes started that way (the scene then settles
like any other, but it began with an interpenetration).

Usage::

    .venv/bin/python bench/placement_contacts.py [--task real_robot_table] [--seeds 0 100]
"""

from __future__ import annotations

import argparse

import ncd_bench.scene as scene_lib
from ncd_bench.config import load_task
from ncd_bench.robot import Robot


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="real_robot_table")
    parser.add_argument("--seeds", type=int, nargs=2, default=[0, 100], metavar=("FIRST", "END"))
    args = parser.parse_args()
    task = load_task(args.task)
    pool = scene_lib.load_task_assets(task)
    place = scene_lib._place_objects
    touched: list[bool] = []

    def spy(model, data, chosen, body_ids, task, rng):  # the placement, then a contact check
        place(model, data, chosen, body_ids, task, rng)
        robot, objects = set(Robot.from_model(model).robot_bodies), set(body_ids)
        pairs = {
            (int(model.geom_bodyid[c.geom1]), int(model.geom_bodyid[c.geom2]))
            for c in data.contact[: data.ncon]
        }
        touched.append(any((a in robot) != (b in robot) and {a, b} & objects for a, b in pairs))

    scene_lib._place_objects = spy
    accepted = []
    for seed in range(*args.seeds):
        touched.clear()
        scene_lib.generate_scene(task, seed, pool)
        if any(touched):
            print(f"seed {seed}: attempts touching the robot {touched} (the last is the scene)")
        if touched and touched[-1]:
            accepted.append(seed)
    n = args.seeds[1] - args.seeds[0]
    print(
        f"\n{args.task}: {len(accepted)} of {n} scenes start with an object touching the robot: {accepted}"
    )


if __name__ == "__main__":
    main()
