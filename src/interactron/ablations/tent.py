"""TENT on the frozen detector: entropy minimisation at test time, a hand-designed peer."""

from interactron.ablations.evaluated import Evaluated

ABLATION = Evaluated("tent", "peers", "tent (single-frame + TENT)", start=None,
                     as_method="tent", adapt=True)
