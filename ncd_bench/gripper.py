"""Robotiq 2F-85 dimensions and the Grasp Safety Region (GSR): the single source of truth.

The MJCF model (``assets/ur10_robotiq/robotiq_2f85.xml``) is generated-checked against these
numbers by ``tests/test_robot.py``; the grasp geometry (``grasp.py``, ``collision.py``) reads
them from here. Units are metres, newtons and seconds.

Grasp frame (GraspNet convention): x = approach direction (from the palm towards the object),
y = closing direction (the fingers move along +-y), z = x cross y. The grasp centre is the point
midway between the finger pads, ``depth`` behind the fingertips along x; the fingertips are at
``x = +depth`` in the grasp frame.
"""

from __future__ import annotations

from dataclasses import dataclass

# --- Robotiq 2F-85 published specifications (Robotiq 2F-85/2F-140 instruction manual) -------
#: Full stroke: the gap between the finger pads when fully open.
MAX_WIDTH = 0.085
#: Grip force range [N]; the model's force limit is configurable within it.
GRIP_FORCE_RANGE = (20.0, 235.0)
#: Closing speed range [m/s] (of the gap between the pads).
CLOSING_SPEED_RANGE = (0.020, 0.150)
#: Total mass of the gripper [kg].
GRIPPER_MASS = 0.925

# --- Geometry of our simplified (prismatic-finger) 2F-85 ------------------------------------
#: Thickness of one finger along the closing axis y (the paper's w_f).
FINGER_WIDTH = 0.010
#: Extent of a finger along z, perpendicular to the closing plane (the pad is 22 mm wide).
FINGER_HEIGHT = 0.022
#: Length of a finger from the palm face to the fingertip, along x.
FINGER_LENGTH = 0.050
#: Length of the silicone pad at the fingertip, along x.
PAD_LENGTH = 0.035
#: Distance from the tool flange (UR10 wrist_3 face) to the palm face, along x.
PALM_OFFSET = 0.110
#: Half-extents of the palm housing in y and z (the Robotiq body is about 0.11 x 0.075 m).
PALM_HALF_Y = 0.055
PALM_HALF_Z = 0.0375
#: Length of the housing box along x, back from the palm face (the rest of PALM_OFFSET is the
#: narrower coupling to the flange).
HOUSING_LENGTH = 0.095
#: Distance from the flange to the fingertips: where the model's ``tcp`` site sits.
FLANGE_TO_TIP = PALM_OFFSET + FINGER_LENGTH

# --- Grasp Safety Region (paper Section III-B, Fig. 2) --------------------------------------
#: The paper's GSR height h (extent along z) and finger width w_f.
GSR_HEIGHT = 0.020
GSR_FINGER_WIDTH = FINGER_WIDTH
#: Thickness of the palm/base volume behind the fingers, along x.
GSR_BASE_DEPTH = 0.020
#: Pre-grasp stand-off: the executor starts the straight approach this far back along x,
#: so the GSR's approach volume reaches this far behind the base volume.
PREGRASP_DISTANCE = 0.100

#: Grasp depth range used by detectors and labels (GraspNet's 0.01-0.04 m).
DEPTH_RANGE = (0.01, 0.04)


@dataclass(frozen=True)
class GripperSpec:
    """Gripper dimensions used by the geometry code; defaults are the 2F-85 above."""

    max_width: float = MAX_WIDTH
    finger_width: float = GSR_FINGER_WIDTH
    height: float = GSR_HEIGHT
    finger_length: float = FINGER_LENGTH
    base_depth: float = GSR_BASE_DEPTH
    approach_distance: float = PREGRASP_DISTANCE


#: The default gripper spec. Pass another ``GripperSpec`` explicitly to change it.
ROBOTIQ_2F85 = GripperSpec()
