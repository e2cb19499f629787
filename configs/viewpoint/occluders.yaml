# Viewpoint candidate: four half-height partitions a room (sim.occluders), unlabelled, which
# hide what stands behind them from some viewpoints.
extends: ../cpu_val.yaml
store: data/viewpoint/occluders
sim:
  occluders: 4
