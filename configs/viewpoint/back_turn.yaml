# Viewpoint candidate: one MoveBack and one rotation away from a view of >= 3 objects.
extends: ../cpu_val.yaml
store: data/viewpoint/back_turn
collect:
  start_offset: [back, turn]
