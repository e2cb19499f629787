"""Simulators: the backend-agnostic interface and its backends."""

from __future__ import annotations

from interactron.config import SimConfig
from interactron.sim.base import ACTION_NAMES, Action, Observation, Pose, Simulator, apply_action

__all__ = ["ACTION_NAMES", "Action", "Observation", "Pose", "Simulator", "apply_action",
           "make_simulator", "scene_ids"]


def make_simulator(cfg: SimConfig) -> Simulator:
    """The backend ``cfg.backend`` names, imported lazily (AI2-THOR is an optional extra)."""
    if cfg.backend == "bullet":
        from interactron.sim.bullet.simulator import BulletSimulator

        return BulletSimulator(cfg)
    from interactron.sim.thor import ThorSimulator

    return ThorSimulator(cfg)


def scene_ids(cfg: SimConfig, split: str) -> list[int]:
    """Scene ids of a split: 'train' (pretraining and training tasks) or 'test'."""
    if cfg.backend == "thor":
        from interactron.sim.thor import thor_scene_ids

        return thor_scene_ids(split)
    if split == "train":
        return list(range(cfg.n_train_scenes))
    if split == "test":
        return list(range(cfg.n_train_scenes, cfg.n_train_scenes + cfg.n_test_scenes))
    raise ValueError(f"unknown split '{split}'; use 'train' or 'test'")
