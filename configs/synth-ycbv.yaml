# The embedded default: YCB-V objects on our synthetic data (`tinypose synth`), sized for a 2-core CPU.
# Choices, against configs/ycbv.yaml:
# * 384 input (multi-scale 320/384/448): a 640 step costs ~2 s per 2 images here, 384 about 2.8x less,
#   and the synthetic objects are rendered large enough to stay well above the 16 px patch size.
# * 4 query groups instead of 13: the decoder and matching costs scale with the groups, and with ~2000
#   images the extra one-to-many supervision of 13 groups buys little; 4 keeps most of the faster convergence.
# * batch 4 with 4-step accumulation = 16 images per optimiser step, lr scaled down from 1e-4 @ 32 to 1e-4
#   (AdamW is insensitive to this factor of 2), cosine decay with a short warm-up since the run is short.
# * EMA with a ramp (tau 500) so that it is useful within a few thousand steps.
# * all 21 objects: each class only costs a row of the class heads.
name: synth-ycbv
epochs: 30
batch_size: 4
accumulate: 4
sizes: [320, 384, 448]
amp: false
device: auto
checkpoint_every_steps: 200
model:
  preset: tiny
  input_height: 384
  input_width: 384
  group_detr: 4
data:
  root: data/synth-ycbv
  train_splits: [train_synt]
  val_split: val_synt
  max_val_images: 100
  workers: 1
  num_points: 512
optim:
  lr: 1.0e-4
  lr_encoder: 1.5e-4
  schedule: cosine
  warmup_steps: 100
ema:
  enabled: true
  decay: 0.9997
  tau: 500
