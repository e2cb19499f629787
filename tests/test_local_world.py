"""The local world (sim.world: local): per-scene looks, room types, look-alike twins."""

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from interactron.config import SimConfig, load_config
from interactron.data.collect import plan_units
from interactron.data.store import keyed_identity, store_identity
from interactron.sim import scene_ids
from interactron.sim.bullet.assets import (
    CATEGORIES,
    TWIN_STRETCH,
    category_names,
    obj_extent,
    small_objects,
    uv_obj,
)
from interactron.sim.bullet.looks import ROOM_FURNITURE, home_rooms, scene_look
from interactron.sim.bullet.scene import plan_scene
from interactron.sim.bullet.simulator import BulletSimulator

ROOT = Path(__file__).resolve().parents[1]
LOCAL = SimConfig(world="local", twin_pairs=24)


def _looks(cfg: SimConfig, scene: int) -> list[tuple]:
    """Every look scene ``scene`` shows: furniture colours and small objects' looks."""
    plan = plan_scene(cfg, scene)
    looks = [("furniture", f.category.name, f.colours) for f in plan.furniture]
    return looks + [(o.category.name, o.look.pattern, o.look.seed, o.look.colours)
                    for o in plan.objects]


def test_a_scenes_looks_are_a_function_of_its_seeds() -> None:
    assert _looks(LOCAL, 3) == _looks(SimConfig(world="local", twin_pairs=24), 3)
    assert _looks(LOCAL, 3) != _looks(LOCAL, 4)
    assert _looks(LOCAL, 3) != _looks(SimConfig(world="local", twin_pairs=24, world_seed=1), 3)


def test_every_instance_of_a_category_in_a_scene_wears_the_scenes_look() -> None:
    plan = plan_scene(LOCAL, 5)
    by_category: dict[str, set] = {}
    for o in plan.objects:
        by_category.setdefault(o.category.name, set()).add((o.look.seed, o.look.colours))
    assert max(Counter(o.category.name for o in plan.objects).values()) > 1  # a real check
    assert all(len(v) == 1 for v in by_category.values())


def _shown(cfg: SimConfig, scenes: set[int]) -> set[tuple]:
    """The looks scenes show, as (pattern, texture seed, colours); furniture has colours only."""
    out: set[tuple] = set()
    for s in scenes:
        plan = plan_scene(cfg, s)
        out |= {(None, None, f.colours) for f in plan.furniture}
        out |= {(o.look.pattern, o.look.seed, o.look.colours) for o in plan.objects}
    return out


def test_validation_and_test_looks_never_reach_the_pretraining_frames() -> None:
    cfg = load_config(ROOT / "configs/local.yaml")
    val = load_config(ROOT / "configs/local_val.yaml")
    pretrain_scenes = {u.scene for u in plan_units(cfg) if u.split == "pretrain"}
    assert pretrain_scenes == set(scene_ids(cfg.sim, "train"))
    seen = _shown(cfg.sim, pretrain_scenes)
    seen_colours = {c for _, _, pair in seen for c in pair}
    for held in (set(scene_ids(cfg.sim, "test")), set(scene_ids(val.sim, "test"))):
        assert held and not held & pretrain_scenes
        shown = _shown(cfg.sim, held)
        assert len(shown) > 10 * len(held)  # every scene shows many looks
        assert not {(p, k) for p, k, _ in shown if p} & {(p, k) for p, k, _ in seen if p}
        assert not {c for _, _, pair in shown for c in pair} & seen_colours
    # and what a scene shows is what scene_look drew for it
    s = min(scene_ids(val.sim, "test"))
    assert all(o.look == scene_look(val.sim.world_seed, s, o.category.name)
               for o in plan_scene(val.sim, s).objects)


def test_a_room_type_sets_the_furniture_and_favours_its_own_small_objects() -> None:
    meshes = [m.name for m in small_objects(LOCAL.twin_pairs)]
    home = home_rooms(meshes)
    at_home, away = 0, 0
    for scene in range(40):
        plan = plan_scene(LOCAL, scene)
        assert {f.category.name for f in plan.furniture} <= set(ROOM_FURNITURE[plan.room])
        for o in plan.objects:
            at_home += home[o.category.name] == plan.room
            away += home[o.category.name] != plan.room
    # a quarter of the catalogue lives in each room, at 10x the weight elsewhere: ~77 % home
    assert at_home > 2 * away


def test_twins_are_their_mesh_stretched_along_one_side() -> None:
    names = category_names(3)
    assert names[: len(CATEGORIES)] == list(CATEGORIES) and len(names) == len(CATEGORIES) + 6
    base, twin = small_objects(3)[-2:]
    assert twin.name == base.name + "_long" and twin.file == base.file
    lo, hi = obj_extent(base.file, base.rpy, base.stretch)
    tlo, thi = obj_extent(twin.file, twin.rpy, twin.stretch)
    assert np.allclose((thi - tlo) / (hi - lo), (1.0, TWIN_STRETCH, 1.0))


def test_uv_copy_keeps_the_mesh_and_gives_each_vertex_a_texture_coordinate() -> None:
    file = small_objects(1)[-1].file
    src = Path(__import__("pybullet_data").getDataPath(), file).read_text().splitlines()
    out = uv_obj(file).splitlines()
    n_v = sum(line.startswith("v ") for line in src)
    assert sum(line.startswith("v ") for line in out) == n_v
    assert sum(line.startswith("vt ") for line in out) == n_v
    assert sum(line.startswith("f ") for line in out) == sum(line.startswith("f ") for line in src)


def test_the_local_world_renders_a_scenes_looks(tmp_path: Path) -> None:
    cfg = SimConfig(world="local", twin_pairs=4, image_size=64)
    sim = BulletSimulator(cfg, cache=tmp_path)
    try:
        sim.reset(0, 1)
        assert sim.categories == category_names(4)
        rng = np.random.default_rng(0)
        for _ in range(200):
            sim.teleport(sim.sample_pose(rng))
            obs = sim.observe()
            if obs.num_objects >= 2:
                break
        assert obs.num_objects >= 2 and obs.categories.max() < len(sim.categories)
        assert list(tmp_path.glob("look_*.png")) and list(tmp_path.glob("uv_*.obj"))
    finally:
        sim.close()


def test_a_shared_world_store_keeps_its_identity() -> None:
    """The two world settings are left out of a store's keyed identity at their defaults, so
    every store collected before they existed keeps its keys."""
    cfg = load_config(ROOT / "configs/cpu.yaml").to_dict()
    assert "world" not in keyed_identity(store_identity(cfg))["sim"]
    assert "twin_pairs" not in keyed_identity(store_identity(cfg))["sim"]
    local = load_config(ROOT / "configs/local.yaml").to_dict()
    assert keyed_identity(store_identity(local))["sim"]["world"] == "local"


def test_thor_refuses_the_embedded_worlds_settings() -> None:
    with pytest.raises(Exception, match="twin_pairs"):
        load_config(ROOT / "configs/thor.yaml", ["sim.world=local"])
