"""The table the scenes stand on, in the world frame: its top's height and extent.

One source of truth for the numbers that ``assets/ur10_robotiq/scene.xml`` builds (a 0.8 x 1.0 m
box whose top is the world's z = 0; tests/test_scene.py checks them against the compiled
model). It imports nothing, so the modules that need the table's height without the simulator
(the policy API's default :attr:`~ncd_bench.policy_api.PlanContext.table_z`, the labels'
:class:`~ncd_bench.scene_geometry.SceneGeometry`) read it from here, as :mod:`ncd_bench.scene` does.
"""

from __future__ import annotations

#: Table top extent in the world frame [m] (scene.xml: a 0.8 x 1.0 m box centred at the origin).
TABLE_HALF_EXTENTS = (0.4, 0.5)
#: Height of the table top [m]: the world frame's z = 0 (scene.xml; tests/test_scene.py checks it).
TABLE_TOP_Z = 0.0
#: An object whose centre falls below this height has left the table [m].
OFF_TABLE_Z = -0.02

__all__ = ["OFF_TABLE_Z", "TABLE_HALF_EXTENTS", "TABLE_TOP_Z"]
