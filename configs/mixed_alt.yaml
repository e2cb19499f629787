# A world of the mixed pretraining (configs/mixed.yaml): the alt appearance domain in other
# scenes, with 100 categories the tasks never show; pretraining frames only.
extends: cpu.yaml
store: data/mixed_alt
sim:
  domain: alt
  world_seed: 1
  extra_categories: 100
collect:
  n_pretrain_frames: 20000
  n_train_tasks: 0
  n_test_tasks: 0
