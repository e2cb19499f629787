# Viewpoint candidate: every task starts two MoveBacks (0.5 m) behind a view of >= 3 objects,
# so the tree's MoveAhead, MoveAhead returns to it. Validation scenes of the shared world.
extends: ../cpu_val.yaml
store: data/viewpoint/back2
collect:
  start_offset: [back, back]
