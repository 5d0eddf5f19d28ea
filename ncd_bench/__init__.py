"""ncd-bench: a MuJoCo benchmark for collision-aware 6-DoF grasping in clutter.

Data flows through the package in this order::

    assets/ (object sets, CoACD cache) -> scene (clutter on the table, UR10 + 2F-85)
      -> camera_model / rendering / fusion / wrist_camera (wrist depth views, fused cloud)
      -> grasp / collision (the grasp type, the exact collision function)
      -> policies -> executor -> metrics

Constants live in one place each: gripper and GSR sizes in :mod:`ncd_bench.gripper`, UR10 DH
parameters and limits in :mod:`ncd_bench.kinematics`, camera intrinsics in
:mod:`ncd_bench.camera_model`, the table top in :mod:`ncd_bench.table`. Which module may import
which: docs/architecture.md (the layers, checked by ``make lint`` and the tests).
"""

__version__ = "0.1.0"

import os as _os
from importlib.util import find_spec as _find_spec

# Headless first: without a display, MuJoCo's default GL platform (GLFW) cannot make a context,
# so pick EGL unless the user chose a platform. Must happen before mujoco is imported.
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"

from ncd_bench.envs import register_envs as _register_envs  # noqa: E402

# Without gymnasium (a remote detector's environment, ncd_bench.remote, needs none) there is no
# env to register; any other import error inside the env module still surfaces.
if _find_spec("gymnasium") is not None:
    _register_envs()
