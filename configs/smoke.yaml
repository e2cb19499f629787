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
