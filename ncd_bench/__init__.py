"""ncd-bench: a MuJoCo benchmark for collision-aware 6-DoF grasping in clutter.

Data flows through the package in this order::

    assets/ (object sets, CoACD cache) -> scene (clutter on the table, UR10 + 2F-85)
      -> camera / fusion / perception (wrist depth views, fused cloud)
      -> grasp / collision (the grasp type, the exact collision function)
      -> policies -> executor -> metrics

Constants live in one place each: gripper and GSR sizes in :mod:`ncd_bench.gripper`, UR10 DH
parameters and limits in :mod:`ncd_bench.kinematics`, camera intrinsics in :mod:`ncd_bench.camera`.
"""

__version__ = "0.1.0"
