# Meta-training scenes the detector never saw: 600 tasks in scenes 0-99 of another world
# (world_seed 1), same settings. The detector is pretrained on world 0's scenes 0-99, where it
# is already better than on new scenes, so a second stage trained on those tasks may learn to
# correct a detector that is more often right than it will be at test time.
# The view_fusion experiment tested this with `--train-store data/cpu_meta` (a tie; its code
# is gone since commit 786775e: docs/notebook/headroom.md (e)).
extends: cpu.yaml
store: data/cpu_meta
sim:
  world_seed: 1
collect:
  n_pretrain_frames: 0
  n_train_tasks: 600
  n_test_tasks: 0
