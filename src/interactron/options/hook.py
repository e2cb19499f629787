"""What every hook of :mod:`interactron.options` has: a step before training
(:meth:`Hook.prepare`), which the training set-up runs for each hook of a method, so an option
that needs something done before the first step does it itself and the trainer names none."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # types only: the hooks need no data layer to run
    from torch import Tensor

    from interactron.data.features import FeatureCache
    from interactron.data.store import Store
    from interactron.models.detr.detector import Detector


@dataclass(frozen=True)
class TrainingSetup:
    """What a hook may read or fill before a fresh run's first step."""

    stores: list[Store]  # the training stores, in the order their tasks are numbered
    caches: list[FeatureCache]  # each store's training feature cache, in the same order
    detector: Detector  # the method's detector (θ as training starts)
    cost_table: Tensor | None  # the learned policy's trajectory costs (None: no learned policy)
    progress: bool  # whether a long preparation may show a progress bar


class Hook:
    """One hook of Algorithm 1 that an option overrides."""

    def prepare(self, setup: TrainingSetup) -> None:
        """Before a fresh run's first step (a resumed run's state already holds what it
        filled): nothing, unless the option needs it."""
