# Viewpoint candidate: every task starts one rotation (30 deg, side drawn per task) away from a
# view of >= 3 objects, so they are cut by the image border or out of view at frame 0.
extends: ../cpu_val.yaml
store: data/viewpoint/turn
collect:
  start_offset: [turn]
