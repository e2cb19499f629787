"""interactron: embodied adaptive object detection (Kotar & Mottaghi, CVPR 2022)."""

import os
from pathlib import Path

__version__ = "0.1.0"


def cache_home() -> Path:
    """Where interactron keeps what it can rebuild (generated assets, feature caches of shipped
    detectors): ``INTERACTRON_CACHE``, else ``$XDG_CACHE_HOME/interactron`` (~/.cache)."""
    default = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "interactron"
    return Path(os.environ.get("INTERACTRON_CACHE", default))
