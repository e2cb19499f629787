"""The local world: room types, and a look of its own for every category in every scene.

In the shared world (today's default) a category looks the same in every scene: one mesh, a
few colours. Nothing a scene shows is new to a detector pretrained on other scenes, so
adapting to a scene has nothing to learn. The local world follows AI2-THOR instead:

- each scene draws a **look** for each category (a pattern texture and its colours, or a
  colour pair for furniture); every instance of the category in that scene wears it, and no
  other scene does, so validation and test scenes show looks pretraining never rendered;
- each scene has a **room type** with its own furniture and its own frequencies of small
  objects.

A clear view of one mug in a later frame then says how the scene's mugs look, which is the
paper's premise (its Section 3). Everything here is a pure function of its seeds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROOM_TYPES: tuple[str, ...] = ("kitchen", "bathroom", "bedroom", "living_room")
ROOM_FURNITURE: dict[str, tuple[str, ...]] = {
    "kitchen": ("table", "chair", "cabinet", "shelf"),
    "bathroom": ("cabinet", "shelf", "side_table"),
    "bedroom": ("bed", "side_table", "lamp", "cabinet", "chair"),
    "living_room": ("sofa", "table", "chair", "lamp", "shelf", "side_table"),
}
HOME_WEIGHT, AWAY_WEIGHT = 1.0, 0.1  # a small category's frequency in its home room, elsewhere
PATTERNS: tuple[str, ...] = ("stripes", "checker", "wallpaper", "marble", "noise", "stone")
LOOK_SALT = 271828  # keeps look draws apart from every other draw of the scene


@dataclass(frozen=True)
class Look:
    """How one category appears in one scene: a pattern texture and two colours.

    ``key`` names the look uniquely (the scene and category it was drawn for), which is how
    the tests check that validation and test looks never reach pretraining.
    """

    key: tuple[int, int, str]  # (world_seed, scene_id, category)
    pattern: str
    seed: int
    colours: tuple[tuple[float, float, float], tuple[float, float, float]]


def home_rooms(categories: list[str]) -> dict[str, str]:
    """The room each small category belongs to: the catalogue dealt out in a fixed order."""
    order = np.random.default_rng(LOOK_SALT).permutation(len(categories))
    return {categories[int(k)]: ROOM_TYPES[i % len(ROOM_TYPES)] for i, k in enumerate(order)}


def room_weights(room: str, categories: list[str], base: np.ndarray) -> np.ndarray:
    """Frequencies of ``categories`` in a room of type ``room`` (``base``: catalogue weights)."""
    home = home_rooms(categories)
    w = np.array([HOME_WEIGHT if home[c] == room else AWAY_WEIGHT for c in categories])
    return w * base / (w * base).sum()


def scene_look(world_seed: int, scene_id: int, category: str) -> Look:
    """The look of ``category`` in scene ``scene_id``: drawn from (world, scene, category)."""
    digest = int.from_bytes(category.encode()[:16].ljust(16, b"\0"), "little") % (1 << 62)
    rng = np.random.default_rng([world_seed, scene_id, digest, LOOK_SALT])
    pattern = str(rng.choice(PATTERNS))
    # Saturated colours over the whole hue circle: a look says nothing about the category.
    hues = (rng.random() + np.array([0.0, rng.uniform(0.2, 0.8)])) % 1.0
    colours = tuple(_hsv(h, rng.uniform(0.4, 0.9), rng.uniform(0.45, 0.95)) for h in hues)
    return Look((world_seed, scene_id, category), pattern, int(rng.integers(1 << 30)),
                (colours[0], colours[1]))


def _hsv(h: float, s: float, v: float) -> tuple[float, float, float]:
    k = (np.array([5.0, 3.0, 1.0]) + h * 6) % 6
    rgb = v - v * s * np.clip(np.minimum(k, 4 - k), 0, 1)
    return tuple(float(c) for c in rgb)
