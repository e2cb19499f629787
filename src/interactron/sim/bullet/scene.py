"""Scene plans: everything about a scene decided from its id, before pybullet is touched.

``plan_scene`` fixes the room, its textures and lighting, the furniture (placed once per
scene) and the set of small objects; ``place_objects`` re-places the small objects for an
episode, like AI2-THOR's InitialRandomSpawn. Both are pure functions of their seeds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from interactron.config import SimConfig
from interactron.sim.bullet.assets import (
    FURNITURE,
    FurnitureCategory,
    MeshCategory,
    small_objects,
)
from interactron.sim.bullet.looks import ROOM_FURNITURE, ROOM_TYPES, Look, room_weights, scene_look
from interactron.sim.bullet.rooms import CELL, Layout, generate_layout, segment_distance
from interactron.sim.bullet.textures import ALT_FAMILIES, DEFAULT_FAMILIES


@dataclass
class FurniturePlacement:
    category: FurnitureCategory
    x: float
    y: float
    yaw: float  # radians, a multiple of pi/2
    scale: np.ndarray  # (3,)
    colours: tuple[tuple[float, float, float], tuple[float, float, float]]

    def rect(self) -> tuple[float, float, float, float]:
        """Axis-aligned footprint (x0, y0, x1, y1)."""
        w = self.category.footprint[0] * self.scale[0]
        d = self.category.footprint[1] * self.scale[1]
        if round(self.yaw / (np.pi / 2)) % 2:
            w, d = d, w
        return self.x - w / 2, self.y - d / 2, self.x + w / 2, self.y + d / 2


@dataclass
class ObjectSpec:
    category: MeshCategory
    size: float  # metres along the largest side, this instance
    colour: tuple[float, float, float]
    look: Look | None = None  # the local world's: this scene's look of the category


@dataclass
class ScenePlan:
    scene_id: int
    layout: Layout
    textures: dict[str, tuple[str, int]]  # surface -> (family, seed)
    tile: dict[str, float]  # surface -> metres per texture repeat
    furniture: list[FurniturePlacement]
    objects: list[ObjectSpec]
    light: dict[str, float | list[float]]
    colour_matrix: np.ndarray = field(default_factory=lambda: np.eye(3))
    gamma: float = 1.0
    room: str = ""  # the local world's room type ("" in the shared world)
    # ``sim.occluders``' half-height partitions (K, 2, 2), unlabelled like the walls
    partitions: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))


def _rect_free(layout: Layout, rect: tuple[float, float, float, float]) -> bool:
    x0, y0, x1, y1 = rect
    i0, j0 = int(np.floor(x0 / CELL)), int(np.floor(y0 / CELL))
    i1, j1 = int(np.ceil(x1 / CELL)), int(np.ceil(y1 / CELL))
    nx, ny = layout.free.shape
    if i0 < 0 or j0 < 0 or i1 > nx or j1 > ny:
        return False
    return bool(layout.free[i0:i1, j0:j1].all())


def _overlaps(a: tuple[float, ...], b: tuple[float, ...], margin: float) -> bool:
    return not (a[2] + margin <= b[0] or b[2] + margin <= a[0] or
                a[3] + margin <= b[1] or b[3] + margin <= a[1])


def _place_furniture(rng: np.random.Generator, layout: Layout, segs: np.ndarray,
                     cat: FurnitureCategory, placed: list[FurniturePlacement]
                     ) -> FurniturePlacement | None:
    colours = cat.colours[int(rng.integers(len(cat.colours)))]
    pair = (colours, cat.colours[int(rng.integers(len(cat.colours)))])
    for _ in range(60):
        scale = rng.uniform(0.85, 1.15, size=3)
        if cat.against_wall:
            a, b = segs[int(rng.integers(len(segs)))]
            length = float(np.linalg.norm(b - a))
            u = (b - a) / length
            normal = np.array([-u[1], u[0]])
            if not layout.is_free_cell(*((a + b) / 2 + normal * CELL / 2)):
                normal = -normal
            depth = cat.footprint[1] * scale[1]
            t = rng.uniform(0, length)
            centre = a + u * t + normal * (depth / 2 + 0.03)
            yaw = float(np.arctan2(normal[0], -normal[1]))
            yaw = round(yaw / (np.pi / 2)) * (np.pi / 2)
        else:
            centre = rng.uniform((0, 0), layout.size)
            yaw = float(rng.integers(4)) * np.pi / 2
        cand = FurniturePlacement(cat, float(centre[0]), float(centre[1]), yaw, scale, pair)
        rect = cand.rect()
        if _rect_free(layout, rect) and not any(_overlaps(rect, p.rect(), 0.3) for p in placed):
            return cand
    return None


def plan_scene(cfg: SimConfig, scene_id: int) -> ScenePlan:
    """The full, deterministic description of scene ``scene_id`` in ``cfg.domain``."""
    domain_flag = 1 if cfg.domain == "alt" else 0
    rng = np.random.default_rng([cfg.world_seed, scene_id, 7919])
    layout = generate_layout(rng)
    # Appearance (the only part the domain changes, so scenes keep their geometry).
    arng = np.random.default_rng([cfg.world_seed, scene_id, domain_flag, 104729])
    families = ALT_FAMILIES if cfg.domain == "alt" else DEFAULT_FAMILIES
    textures = {s: (str(arng.choice(f)), int(arng.integers(1 << 30))) for s, f in families.items()}
    tile = {"floor": float(arng.uniform(0.8, 1.6)), "wall": float(arng.uniform(1.0, 2.0)),
            "ceiling": 2.0}
    if cfg.domain == "alt":
        light = {"ambient": float(arng.uniform(0.35, 0.55)),
                 "diffuse": float(arng.uniform(0.5, 0.8)),
                 "specular": float(arng.uniform(0.1, 0.3)),
                 "colour": arng.uniform([0.7, 0.75, 0.9], [0.9, 0.95, 1.0]).tolist()}
        tint = arng.uniform([0.75, 0.9, 1.0], [0.9, 1.05, 1.2])
        mix = np.full((3, 3), 0.08) + np.eye(3) * 0.76
        colour_matrix = mix * tint[:, None]
        gamma = float(arng.uniform(1.2, 1.5))
    else:
        light = {"ambient": float(arng.uniform(0.55, 0.75)),
                 "diffuse": float(arng.uniform(0.3, 0.5)),
                 "specular": float(arng.uniform(0.0, 0.1)),
                 "colour": arng.uniform([0.95, 0.9, 0.8], [1.0, 1.0, 0.95]).tolist()}
        colour_matrix, gamma = np.eye(3), 1.0
    light["azimuth"] = float(arng.uniform(0, 2 * np.pi))
    area = float(layout.free.sum()) * CELL * CELL
    if cfg.world == "local":
        room, furniture, objects = _local_contents(cfg, scene_id, rng, layout, area)
    else:
        room, furniture, objects = "", *_shared_contents(cfg, rng, layout, area)
    partitions = place_partitions(cfg, scene_id, layout, furniture)
    return ScenePlan(scene_id, layout, textures, tile, furniture, objects, light,
                     colour_matrix, gamma, room, partitions)


PARTITION_HEIGHT = 1.1  # metres: below the camera, above the tables' tops
PARTITION_LENGTH = (0.8, 1.6)  # metres
PARTITION_CLEARANCE = 0.5  # metres kept free around a partition (walls, furniture, others)


def place_partitions(cfg: SimConfig, scene_id: int, layout: Layout,
                     furniture: list[FurniturePlacement]) -> np.ndarray:
    """``cfg.occluders`` free-standing half-height partitions (K, 2, 2) on free floor, each
    axis-aligned and clear of the walls, the furniture and each other, so that the agent can
    walk round them and what stands behind one is hidden from some viewpoints only. Drawn from
    a seed stream of their own: a world without them is the world it always was."""
    if cfg.occluders == 0:
        return np.zeros((0, 2, 2))
    rng = np.random.default_rng([cfg.world_seed, scene_id, 65537])
    placed: list[np.ndarray] = []
    for _ in range(40 * cfg.occluders):
        if len(placed) == cfg.occluders:
            break
        half = rng.uniform(*PARTITION_LENGTH) / 2
        c = rng.uniform((0, 0), layout.size)
        d = np.array([half, 0.0]) if rng.random() < 0.5 else np.array([0.0, half])
        seg = np.stack([c - d, c + d])
        pts = seg[0] + np.linspace(0, 1, 9)[:, None] * (seg[1] - seg[0])
        m = PARTITION_CLEARANCE
        box = (*(seg.min(0) - m), *(seg.max(0) + m))
        if (all(layout.is_free_cell(x, y) for x, y in pts)
                and segment_distance(pts, layout.segments).min() >= m
                and not any(_overlaps(box, f.rect(), 0.0) for f in furniture)
                and (not placed or segment_distance(pts, np.stack(placed)).min() >= m)):
            placed.append(seg)
    return np.stack(placed) if placed else np.zeros((0, 2, 2))


def _shared_contents(cfg: SimConfig, rng: np.random.Generator, layout: Layout, area: float
                     ) -> tuple[list[FurniturePlacement], list[ObjectSpec]]:
    """The shared world's furniture and small objects: any kind in any room, one palette."""
    segs = layout.segments
    # Furniture: more in larger rooms.
    n_furniture = int(min(8, 3 + area // 10))
    kinds = rng.choice(len(FURNITURE), size=n_furniture, replace=True)
    furniture: list[FurniturePlacement] = []
    for k in kinds:
        placed = _place_furniture(rng, layout, segs, FURNITURE[int(k)], furniture)
        if placed is not None:
            furniture.append(placed)
    # Small objects: a clutter-scaled count drawn from the mesh catalogue.
    meshes = small_objects(cfg.twin_pairs, cfg.extra_categories, cfg.detail_pairs)
    n_objects = max(1, round(cfg.clutter * (5 + 0.3 * area)))
    objects = []
    weights = np.array([m.weight for m in meshes])
    for k in rng.choice(len(meshes), size=n_objects, replace=True, p=weights / weights.sum()):
        cat = meshes[int(k)]
        colour = cat.colours[int(rng.integers(len(cat.colours)))]
        if cfg.domain == "alt":
            colour = tuple(float(c) for c in np.clip(np.array(colour)[[2, 0, 1]] * 0.9, 0, 1))
        objects.append(ObjectSpec(cat, cat.size * cfg.object_scale * rng.uniform(0.85, 1.15),
                                  colour))
    return furniture, objects


def _local_contents(cfg: SimConfig, scene_id: int, rng: np.random.Generator, layout: Layout,
                    area: float) -> tuple[str, list[FurniturePlacement], list[ObjectSpec]]:
    """The local world's: a room type picks the furniture and the small objects' frequencies,
    and every category wears this scene's look of it (looks.py)."""
    room = ROOM_TYPES[int(rng.integers(len(ROOM_TYPES)))]
    kinds = [f for f in FURNITURE if f.name in ROOM_FURNITURE[room]]
    n_furniture = int(min(8, 3 + area // 10))
    furniture: list[FurniturePlacement] = []
    for k in rng.choice(len(kinds), size=n_furniture, replace=True):
        cat = kinds[int(k)]
        placed = _place_furniture(rng, layout, layout.segments, cat, furniture)
        if placed is not None:  # both of its colours are the scene's look of the kind
            placed.colours = scene_look(cfg.world_seed, scene_id, cat.name).colours
            furniture.append(placed)
    meshes = small_objects(cfg.twin_pairs, cfg.extra_categories, cfg.detail_pairs)
    base = np.array([m.weight for m in meshes])
    p = room_weights(room, [m.name for m in meshes], base)
    n_objects = max(1, round(cfg.clutter * (5 + 0.3 * area)))
    objects = [ObjectSpec(meshes[int(k)], meshes[int(k)].size * cfg.object_scale
                          * rng.uniform(0.85, 1.15), (1.0, 1.0, 1.0),
                          scene_look(cfg.world_seed, scene_id, meshes[int(k)].name))
               for k in rng.choice(len(meshes), size=n_objects, replace=True, p=p)]
    return room, furniture, objects


@dataclass
class ObjectPose:
    x: float
    y: float
    z: float  # height of the supporting surface
    yaw: float
    on_side: bool  # lying on its side: an odd viewing angle
    support: int  # -1 floor, else index of the furniture it rests on


def place_objects(plan: ScenePlan, radii: list[float], episode_seed: int, world_seed: int
                  ) -> list[ObjectPose | None]:
    """Random placement of the small objects for one episode; None = could not be placed."""
    rng = np.random.default_rng([world_seed, plan.scene_id, episode_seed, 15485863])
    segs = plan.layout.segments
    surfaces = [(i, f, h) for i, f in enumerate(plan.furniture)
                for h in f.category.surfaces]
    taken: list[tuple[int, float, float, float]] = []  # (support, x, y, r)
    poses: list[ObjectPose | None] = []
    for r in radii:
        pose = None
        for _ in range(40):
            on_surface = surfaces and rng.random() < 0.45
            if on_surface:
                idx, furn, h = surfaces[int(rng.integers(len(surfaces)))]
                x0, y0, x1, y1 = furn.rect()
                if x1 - x0 < 2 * r or y1 - y0 < 2 * r:
                    continue
                x, y = rng.uniform(x0 + r, x1 - r), rng.uniform(y0 + r, y1 - r)
                support, z = idx, h * furn.scale[2]
            else:
                x, y = rng.uniform((0, 0), plan.layout.size)
                if not plan.layout.is_free_cell(x, y):
                    continue
                if segment_distance(np.array([[x, y]]), segs)[0] < r + 0.02:
                    continue
                if any(_overlaps((x - r, y - r, x + r, y + r), f.rect(), 0.02)
                       for f in plan.furniture):
                    continue
                if (len(plan.partitions) and segment_distance(np.array([[x, y]]),
                                                              plan.partitions)[0] < r + 0.02):
                    continue
                support, z = -1, 0.0
            if any(s == support and np.hypot(x - tx, y - ty) < r + tr + 0.02
                   for s, tx, ty, tr in taken):
                continue
            pose = ObjectPose(float(x), float(y), float(z), float(rng.uniform(0, 2 * np.pi)),
                              bool(rng.random() < 0.12), support)
            taken.append((support, x, y, r))
            break
        poses.append(pose)
    return poses
