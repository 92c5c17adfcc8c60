# The embedded default: YCB-V objects on our synthetic data (`tinypose synth`), sized for a 2-core CPU.
# This is the recipe of the bundled model (model/weights/, see its MODEL_CARD.md). Data:
#   tinypose synth --out data/synth-ycbv --objects ycbv:2,4,5,12,14,15 --scenes 40 --images-per-scene 100 \
#       --seed 1 --workers 2 --objects-per-image 3,5 --split train_synt
#   tinypose synth --out data/synth-ycbv --objects ycbv:2,4,5,12,14,15 --scenes 2 --images-per-scene 50 \
#       --seed 2 --workers 2 --objects-per-image 3,5 --split val_synt
# Choices against configs/ycbv.yaml (the paper's GPU recipe), each forced by the CPU budget:
# * 6 of the 21 YCB-V objects (cracker box, tomato soup can, mustard bottle, bleach cleanser, mug, power
#   drill): with a few hours of CPU training each object needs enough views; these six span boxes,
#   cylinders, bottles and handled shapes. Add objects with data.objects and model.num_classes/class_names.
# * 256x320 input: exactly half the 640x480 YCB-V frame (letterboxed to 240 + 2 x 8 rows of padding), so
#   objects stay 50-125 px tall, 3-8 patches; 5x fewer tokens than 640x640.
# * 4 query groups instead of 13: the decoder and matching costs scale with the groups; 4 keeps most of
#   group DETR's faster convergence.
# * From scratch (no weights can be downloaded here), so a higher learning rate than the fine-tuning recipe,
#   with a warm-up and a constant rate (LW-DETR's own schedule), which lets the run be stopped and resumed
#   or fine-tuned (init.kind=checkpoint) at any point without a schedule to finish.
# * EMA with a ramp (tau 500) so that it is useful within a few thousand steps.
name: synth-ycbv
epochs: 20
batch_size: 4
accumulate: 2
sizes: []
amp: false
device: auto
checkpoint_every_steps: 50
log_every: 10
model:
  preset: tiny
  num_classes: 6
  class_names: [003_cracker_box, 005_tomato_soup_can, 006_mustard_bottle, 021_bleach_cleanser, 025_mug, 035_power_drill]
  input_height: 256
  input_width: 320
  group_detr: 4
data:
  root: data/synth-ycbv
  train_splits: [train_synt]
  val_split: val_synt
  objects: [2, 4, 5, 12, 14, 15]
  max_val_images: 100
  workers: 1
  num_points: 512
optim:
  lr: 2.0e-4
  lr_encoder: 3.0e-4
  schedule: constant
  warmup_steps: 100
ema:
  enabled: true
  decay: 0.9997
  tau: 500
