# Validation scenes of the local world: 200 tasks in scenes 120-139 (never trained on, never
# the test split). The gate and every hyper-parameter are chosen here.
extends: local.yaml
store: data/local_val
sim:
  n_train_scenes: 120  # the test split of this store is scenes 120-139
  n_test_scenes: 20
collect:
  n_pretrain_frames: 0
  n_train_tasks: 0
  n_test_tasks: 200
