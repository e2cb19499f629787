"""The study's ablations, one module each (each an :class:`~interactron.reproduce.Ablation`),
and :data:`REGISTRY`: their ``--ablations`` names (:data:`~interactron.reproduce.ABLATIONS`)
to them, in the order ``interactron reproduce`` runs them."""

from interactron.ablations import (
    frames,
    headroom,
    in_domain,
    levers,
    no_train_at_test,
    pseudo_label,
    repeated_first_frame,
    tent,
    transfer,
    view_teacher,
)
from interactron.reproduce import Ablation

REGISTRY: dict[str, Ablation] = {module.ABLATION.name: module.ABLATION for module in (
    no_train_at_test, tent, pseudo_label, view_teacher, repeated_first_frame, in_domain, levers,
    frames, transfer, headroom)}
