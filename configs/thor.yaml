# The paper's data on AI2-THOR (optional extra: pip install -e ".[thor]"): 300 px, iTHOR
# FloorPlan splits, 10k pretraining frames, 1000 train and 100 test tasks, depth-4 trees.
extends: cpu.yaml
store: data/thor
sim:
  backend: thor
  image_size: 300
  min_box_area: 1
  camera_pitch_deg: 0.0
collect:
  workers: 1
