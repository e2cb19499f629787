"""The multi-frame run fitted at test time to its own confident detections (pseudo-labels)."""

from interactron.ablations.evaluated import Evaluated

ABLATION = Evaluated("pseudo-label", "peers", "multi-frame + pseudo-labels",
                     start="multi-frame", as_method="multi-frame-pseudo-label", adapt=True)
