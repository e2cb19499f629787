"""Interactron-Rand: Interactron with the random policy P_rand instead of a learned one (no
policy tokens, no trajectory table); the same learned loss and meta-training."""

from __future__ import annotations

from interactron.methods.interactron import Interactron


class InteractronRand(Interactron):
    """Interactron's learned loss with the random policy P_rand."""

    name = "interactron-rand"
    learned_policy = False
