"""Interactron with its test-time step switched off: what the adaptation itself adds."""

from interactron.ablations.evaluated import Evaluated

ABLATION = Evaluated("no-train-at-test", "no-train", "interactron (no train at test)",
                     start="interactron", as_method=None, adapt=False)
