# Validation scenes: 200 tasks in scenes 120-139 of the CPU preset's world (never trained on,
# never the test split). Hyper-parameters and checkpoints are chosen here.
extends: cpu.yaml
store: data/cpu_val
sim:
  n_train_scenes: 120  # the test split of this store is scenes 120-139
  n_test_scenes: 20
collect:
  n_pretrain_frames: 0
  n_train_tasks: 0
  n_test_tasks: 200
