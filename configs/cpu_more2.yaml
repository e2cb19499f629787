# Still more training scenes: 1000 tasks in scenes 0-99 of a third world (world_seed 2), same
# settings; with configs/cpu_more.yaml, `train.extra_stores=[data/cpu_more, data/cpu_more2]`
# trains on 300 scenes (docs/notebook/headroom.md (b′)).
extends: cpu_more.yaml
store: data/cpu_more2
sim:
  world_seed: 2
