# More training scenes: 1000 tasks in scenes 0-99 of another world (world_seed 1), same
# settings. `train.extra_stores=[data/cpu_more]` appends them to the CPU preset's 1000 tasks
# of world 0, so a run trains on 200 scenes (docs/notebook/headroom.md (b′)).
extends: cpu.yaml
store: data/cpu_more
sim:
  world_seed: 1
collect:
  n_pretrain_frames: 0
  n_train_tasks: 1000
  n_test_tasks: 0
