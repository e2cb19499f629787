"""Single-frame baseline: the pretrained detector on frame 0, no movement, no adaptation."""

from __future__ import annotations

from interactron.methods.base import Method


class SingleFrame(Method):
    """The pretrained detector on frame 0."""

    name = "single-frame"
    does = "the detector on frame 0 alone"
