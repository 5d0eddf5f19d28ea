# The `ncd-body` weights (ncd_bench/models/weights/ncd_procedural_body.pt): NCD trained on the
# whole 2F-85 around the fingers, the paper's GSR plus the palm housing (model.ncd_region:
# body; collision.housing_region), with six more keypoints in the housing. Not the paper's
# region: its 2 cm GSR slab ends 1 cm beside the finger plane, while most physical collisions of
# `ncd` in the benchmark were the 7.5 cm tall housing touching a neighbour (bench/
# collision_sources.py). make train runs it after tasks/train/ncd_stage2.yaml and
# `ncd-bench mine --housing` with the stage-2 weights (which labels the housing of every NCD
# pair too), beside stage 3: both start from stage 2 and learn from the same mined candidates.
# The new keypoints' decoder weights start at zero (network.init_from); the mix is stage 3's:
# half mined candidates, a quarter label grasps, a quarter shard pairs.
# Paths are relative to this file; every key is a field of ncd_bench.models.train.TrainConfig.
data: ../../data/train_scenes
out: ../../runs/ncd_body
init: ../../runs/ncd_stage2/model.pt
candidates: ../../data/train_scenes-mined
epochs: 8
lr: 0.0003
val_scenes: 8
seed: 3
device: auto
threads: 2
# The same sizes as the other stages (tasks/train/ncd.yaml), and NCD's region.
model:
  light_decoder: true
  detector:
    local_channels: 64
    local_hidden: 32
    op_hidden: 128
  ncd_region: body
loss:
  lambda_grasp: 1.0
  lambda_collision: 1.0
  use_grasp: true
  use_collision: true
  use_regularizers: true
  ncd_label_fraction: 0.25
  ncd_candidate_fraction: 0.5
  regularizers:
    alpha: 0.1
    beta: 0.05
    c_f: 0.953
    d1: 0.02
    d2: 0.01
