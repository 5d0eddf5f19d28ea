# The paper's real-robot protocol (Section IV-F), in simulation:
# 20 scenes of 5 randomly placed objects, 5 grasp attempts per scene, wrist camera with several views.
# objects.set "auto" uses the YCB set when it has been imported (ncd-bench assets import-ycb DIR),
# else the built-in procedural set; every report states which one was used.
name: real_robot_table
description: "UR10 + 2F-85, 20 scenes x 5 objects, 5 attempts per scene (paper Sec. IV-F)"
objects:
  set: auto
  count: 5
  # Held out of the learned policies' training data (ncd-bench datagen skips them); results are
  # reported per split. Names of the procedural set: with YCB imported, every YCB object is
  # novel to the shipped weights (they were trained on the procedural set only).
  novel: [mug, spatula, fruit_orange, can_tuna, blob_long, box_pudding]
placement:
  mode: pile
  region: [[-0.12, -0.12], [0.12, 0.12]]
robot:
  base_pos: [-0.75, 0.0, 0.0]
  grip_force: 60.0
  closing_speed: 0.1
camera:
  intrinsics: d435i
  noise: true
  views: 4
protocol:
  scenes: 20
  attempts_per_scene: 5
  stop_when_clear: true
  seed: 0
