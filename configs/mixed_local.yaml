# A world of the mixed pretraining (configs/mixed.yaml): the local world's per-scene looks in
# other scenes, with the same 100 extra categories; pretraining frames only.
extends: cpu.yaml
store: data/mixed_local
sim:
  world: local
  world_seed: 2
  extra_categories: 100
collect:
  n_pretrain_frames: 20000
  n_train_tasks: 0
  n_test_tasks: 0
