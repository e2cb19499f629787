# The paper's pretraining protocol on the CPU preset's world: the detector is pretrained on a
# mixture in which the task world is a minority (its 10,000 frames beside 40,000 of two other
# worlds that show 100 categories more: the paper's iTHOR + LVIS, 1235 classes of which 125
# are evaluated), then the methods train on the task world's 1000 tasks, as in the CPU preset.
# Collect the three stores (interactron collect -c configs/mixed_alt.yaml, mixed_local.yaml,
# and the CPU preset's), then pretrain -c configs/mixed.yaml.
extends: cpu.yaml
detector:
  num_classes: 125  # the head: the 25 task categories + sim.extra_categories of the mixture
pretrain:
  out: runs/mixed/detector
  iterations: 6000  # 54 min on one thread of a shared 2-core machine; test AP50 0.415
  mixture: [configs/mixed_alt.yaml, configs/mixed_local.yaml]
train:
  out: runs/mixed
  detector: runs/mixed/detector
