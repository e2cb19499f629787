"""interactron: embodied adaptive object detection (Kotar & Mottaghi, CVPR 2022)."""

__version__ = "0.1.0"
