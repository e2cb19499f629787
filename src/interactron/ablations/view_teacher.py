"""The frozen detector taught at test time by its detections in the trajectory's later views."""

from interactron.ablations.evaluated import Evaluated

ABLATION = Evaluated("view-teacher", "peers", "view teacher (single-frame + later views)",
                     start=None, as_method="view-teacher", adapt=True)
