"""Collection of pretraining frames and action-tree tasks, and the on-disk store."""
