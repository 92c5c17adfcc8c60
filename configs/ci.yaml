# Tiny and fast: a shrunken network on a few 128x128 images, for tests and smoke runs on a CPU.
# Point data.root at any BOP dataset (tests write one with tests/bop_fixtures.py: 3 objects).
name: ci
epochs: 2
batch_size: 2
sizes: [128]
amp: false
device: cpu
log_every: 1
model:
  preset: tiny
  num_classes: 3
  class_names: [obj_1, obj_2, obj_3]
  input_height: 128
  input_width: 128
  num_queries: 10
  group_detr: 2
  num_select: 10
  encoder: {embed_dim: 48, depth: 2, num_heads: 3, window_block_indexes: [0], out_feature_indexes: [0, 1]}
  decoder: {hidden_dim: 64, num_layers: 2, self_attn_heads: 4, cross_attn_heads: 4, ffn_dim: 128}
data:
  root: data/ci
  train_splits: [train]
  val_split: train
  workers: 0
  num_points: 128
  augment: false
optim:
  lr: 1.0e-3
  lr_encoder: 1.0e-3
ema:
  enabled: false
