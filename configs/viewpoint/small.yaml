# Viewpoint candidate: objects 0.6x their size (sim.object_scale), small at frame 0 at 128 px
# and larger after MoveAhead.
extends: ../cpu_val.yaml
store: data/viewpoint/small
sim:
  object_scale: 0.6
