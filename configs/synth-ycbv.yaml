# The embedded default: the six YCB-V objects of the bundled model on textured synthetic data
# (`tinypose synth --models`), sized for a 2-core CPU. This is the recipe of the bundled model
# (model/weights/, see its MODEL_CARD.md). Data: the splits of configs/synth-ycbv-splits.txt (seed, focal
# jitter, size, distractor models and camera of each), rendered with the YCB textured scans in YCB_MODELS
# (one folder per object, e.g. 025_mug/textured.obj; or BOP's ycbv_models/models) by
#   YCB_MODELS=... scripts/render_synth_ycbv.sh [SPLIT ...]
# which runs, per split, `tinypose synth --out data/synth-ycbv-tex --models $YCB_MODELS
# --objects ycbv:2,4,5,12,14,15 --workers 2 --objects-per-image 3,5 --scenes SCENES --images-per-scene 100
# --seed SEED [--camera CAMERA] --camera-jitter JITTER --model-distractors MAX --split NAME`.
# The other fifteen YCB-V objects of the models folder appear as unannotated distractors. The splits made
# with --camera-jitter 0.3 widen the focal jitter from +-20 % to +-30 %, and those with another camera
# (f = 760 px +-25 %) reach the wider fields of view of common RGB-D cameras, so that cameras other than
# YCB-V's are covered.
# Splits of 3,000 images: rendering one takes a third of one training pass over it or less, so a run sees
# each image once or twice instead of memorising fewer.
# Choices against configs/ycbv.yaml (the paper's GPU recipe), each forced by the CPU budget:
# * 6 of the 21 YCB-V objects (cracker box, tomato soup can, mustard bottle, bleach cleanser, mug, power
#   drill): each object needs enough views in a few hours of CPU training; these six span boxes,
#   cylinders, bottles and handled shapes. Add objects with data.objects and model.num_classes/class_names.
# * 256x320 input: exactly half the 640x480 YCB-V frame (letterboxed to 240 + 2 x 8 rows of padding), so
#   objects stay 50-125 px tall, 3-8 patches; 5x fewer tokens than 640x640.
# * Fine-tuned from the bundled checkpoint (no pretrained encoder can be downloaded here; the checkpoint
#   knows the objects' geometry from untextured data) with one query group: 40 % cheaper steps than four,
#   and the checkpoint's exported group is the one that trains. The bundled model itself is this config
#   run from the previous version's checkpoint on eight new splits, half of them through the wider camera,
#   at a quarter of the rate (init.path, data.train_splits=[train_synt48,...,train_synt55], optim.lr*,
#   epochs, optim.lr_drop_step, seed), its end averaged with its start (`tinypose average`): the commands
#   are in its model card.
# * A constant rate (LW-DETR's own schedule) and a drop to a tenth at optim.lr_drop_step, which lets the
#   run be stopped, resumed (`--resume`) and lengthened at any point.
name: synth-ycbv
epochs: 1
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
  group_detr: 1
init:
  kind: checkpoint
  path: model/weights/tinydetr_pose_synth_ycbv.pt
data:
  root: data/synth-ycbv-tex
  train_splits: [train_synt, train_synt2, train_synt3, train_synt4]
  val_split: val_synt
  objects: [2, 4, 5, 12, 14, 15]
  max_val_images: 60
  workers: 1
  num_points: 512
optim:
  lr: 2.0e-4
  lr_encoder: 3.0e-4
  schedule: constant
  warmup_steps: 50
  lr_drop_step: 1150
ema:
  enabled: true
  decay: 0.996
  tau: 0
