"""Models: the DETR detector (and, later, the supervisor)."""
