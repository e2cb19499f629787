# Held-out scenes: 200 tasks in scenes 140-159 of the CPU preset's world, used by nothing but
# the final report (no training, no choice of hyper-parameters or checkpoints).
extends: cpu.yaml
store: data/cpu_holdout
sim:
  n_train_scenes: 140  # the test split of this store is scenes 140-159
  n_test_scenes: 20
collect:
  n_pretrain_frames: 0
  n_train_tasks: 0
  n_test_tasks: 200
