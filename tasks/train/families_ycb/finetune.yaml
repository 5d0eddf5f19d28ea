# Candidate weights on the families corpus and the YCB seen split, second recipe (issue 19;
# make train-families-ycb-finetune): the shipped weights (ncd_procedural.pt, the whole shipped
# chain) trained further on the new corpus with the third stage's losses, half of NCD's pairs
# from the shipped detector's own candidates on these scenes (ncd-bench mine, exact labels on
# the complete scenes), a quarter from the label grasps. Why: the one-stage recipe from scratch
# (stage1.yaml) stayed below the shipped weights after 12 epochs, and its NCD passed twice the
# colliding grasps; this one keeps what the shipped chain learned and adds the new shapes.
# Tried once for 2 epochs (docs/generalization.md, "Second candidate"): not shipped.
# Data: data/families_ycb/{families,ycb} (make train-families-ycb's datagen); never a novel
# YCB object nor a held-out family instance. The rest is stage 3's (base); paths are relative
# to this file.
base: ../ncd_stage3.yaml
data: [../../../data/families_ycb/families, ../../../data/families_ycb/ycb]
candidates: [../../../data/families_ycb/families-mined, ../../../data/families_ycb/ycb-mined]
init: ../../../ncd_bench/models/weights/ncd_procedural.pt
out: ../../../runs/families_ycb/finetune
val_scenes: 6
seed: 3
epochs: 2
