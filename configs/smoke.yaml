# A tiny configuration for tests and a first look: seconds, not minutes.
extends: cpu.yaml
store: data/smoke
sim:
  image_size: 64
  n_train_scenes: 3
  n_test_scenes: 2
collect:
  depth: 2
  n_pretrain_frames: 12
  n_train_tasks: 3
  n_test_tasks: 2
  pretrain_shard_frames: 4
detector:
  backbone_channels: [16, 32, 64, 64]
  d_model: 32
  n_heads: 4
  enc_layers: 1
  dec_layers: 2
  ffn_dim: 64
  num_queries: 8
pretrain:
  out: runs/smoke/detector
  iterations: 12
  batch_size: 4
  warmup: 2
  threads: 1
  log_every: 4
  eval_every: 6
  checkpoint_every: 6
supervisor:
  layers: 1
  n_heads: 2
  width: 32
  loss_dim: 16
train:
  out: runs/smoke
  detector: runs/smoke/detector
  epochs: 3
  batch_size: 2
  warmup: 1
  average_last: 2
  log_every: 1
  eval_every: 1
  checkpoint_every: 1
