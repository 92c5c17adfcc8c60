# The paper's recipe on real YCB-V, for GPUs (LW-DETR-tiny training recipe, see
# ../shared/reference/lwdetr-tiny.md section 6): AdamW, lr 1e-4 (encoder 1.5e-4 with layer-wise decay 0.8
# and component decay 0.7, decoder x0.7), weight decay 1e-4, clip 0.1, EMA 0.9997, constant lr, 13 groups,
# batch 32 in total (e.g. torchrun --nproc_per_node 8 with batch_size 4), 640 input, multi-scale like LW-DETR.
name: ycbv
epochs: 60
batch_size: 4  # per GPU: 8 GPUs x 4 = 32
accumulate: 1
sizes: [448, 512, 576, 640, 704, 768, 832, 896]
amp: true
device: auto
sync_bn: true
checkpoint_every_steps: 2000
model:
  preset: tiny
  input_height: 640
  input_width: 640
  group_detr: 13
init:
  kind: caev2
  path: pretrain_weights/caev2_tiny_300e_objects365.pth
data:
  root: data/ycbv
  train_splits: [train_real, train_synt]  # add train_pbr when it is downloaded
  val_split: test
  max_val_images: 2000
  workers: 8
  num_points: 512
optim:
  lr: 1.0e-4
  lr_encoder: 1.5e-4
  schedule: constant
  weight_decay: 1.0e-4
  clip_max_norm: 0.1
ema:
  enabled: true
  decay: 0.9997
