"""The viewpoint-difficulty mechanisms: start offsets (data/collect.py) and half-height
partitions (sim/bullet/scene.py), each checked against what it is for."""

import dataclasses

import numpy as np
import pytest

from interactron.config import CollectConfig, Config, SimConfig
from interactron.data.collect import Unit, collect_task, find_view
from interactron.data.tree import follow
from interactron.sim.base import Action
from interactron.sim.bullet.rooms import segment_distance
from interactron.sim.bullet.scene import PARTITION_CLEARANCE, place_objects, plan_scene
from interactron.sim.bullet.simulator import BulletSimulator


@pytest.fixture(scope="module")
def sim() -> BulletSimulator:
    s = BulletSimulator(SimConfig(image_size=64))
    yield s
    s.close()


def _cfg(offset: list[str]) -> Config:
    return Config(sim=SimConfig(image_size=64),
                  collect=CollectConfig(depth=3, min_objects=3, start_offset=offset))


def test_backing_off_starts_farther_and_the_tree_holds_the_view_left(sim) -> None:
    """Two MoveBacks from a view of ≥ 3 objects: the task starts 0.5 m behind it, and the
    tree's MoveAhead, MoveAhead state is that view again."""
    cfg = _cfg(["back", "back"])
    frames, arrays, _ = collect_task(sim, cfg, Unit("test", 0, 1))
    start, ahead = arrays["poses"][0], arrays["poses"][follow(arrays["transitions"],
                                                               [Action.MOVE_AHEAD] * 2)[-1]]
    assert np.hypot(*(ahead[:2] - start[:2])) == pytest.approx(2 * sim.cfg.move_step)
    assert start[2] == ahead[2]  # the same heading
    back_at = follow(arrays["transitions"], [Action.MOVE_AHEAD] * 2)[-1]
    assert frames[back_at].num_objects >= cfg.collect.min_objects
    assert frames[0].num_objects >= 1


def test_turning_away_is_undone_by_one_rotation_back(sim) -> None:
    """One turn to a drawn side: one of the tree's rotations returns to a view of ≥ 3
    objects, and over several tasks both sides are drawn."""
    cfg = _cfg(["turn"])
    sides = set()
    for index in range(6):
        rng = np.random.default_rng([cfg.seed, 1, index])
        episode, pose, _ = find_view(sim, 2, rng, cfg, ["turn"])
        views = []
        for back in (Action.ROTATE_LEFT, Action.ROTATE_RIGHT):
            sim.reset(2, episode)
            sim.teleport(pose)
            sim.step(back)
            views.append(sim.observe().num_objects)
        assert max(views) >= cfg.collect.min_objects
        sides.add(int(np.argmax(views)))
    assert sides == {0, 1}


def test_no_offset_is_the_view_found(sim) -> None:
    """Without an offset the start is the first view with enough objects, as always (the
    offset draws nothing from the task's random stream then)."""
    cfg = _cfg([])
    a = find_view(sim, 1, np.random.default_rng(7), cfg)
    b = find_view(sim, 1, np.random.default_rng(7), cfg, [])
    assert a[:2] == b[:2] and a[2].num_objects >= 3
    c = find_view(sim, 1, np.random.default_rng(7), cfg, ["back"])
    assert c[1] != a[1]


def test_an_offset_longer_than_the_tree_is_refused() -> None:
    from interactron.config import ConfigError, load_config

    with pytest.raises(ConfigError, match="start_offset"):
        load_config(None, ["collect.depth=1", "collect.start_offset=[back,back]"])


def test_partitions_leave_the_rest_of_the_scene_as_it_was() -> None:
    """Partitions come from a seed stream of their own: furniture and objects are unchanged,
    and none stands within the clearance of a wall."""
    plain, walled = plan_scene(SimConfig(), 3), plan_scene(SimConfig(occluders=3), 3)
    assert len(plain.partitions) == 0 and len(walled.partitions) == 3
    assert [f.rect() for f in plain.furniture] == [f.rect() for f in walled.furniture]
    assert [o.size for o in plain.objects] == [o.size for o in walled.objects]
    ends = walled.partitions.reshape(-1, 2)
    assert segment_distance(ends, walled.layout.segments).min() >= PARTITION_CLEARANCE


def test_partitions_block_the_agent_and_hide_what_stands_behind_them() -> None:
    """The same scene and object poses rendered with and without its partitions: an object
    is never more visible with them, some are less, and the agent cannot stand on one."""
    cfg = SimConfig(image_size=64, occluders=4)
    plan = plan_scene(cfg, 1)
    bare = dataclasses.replace(plan, partitions=np.zeros((0, 2, 2)))
    walled, open_ = BulletSimulator(cfg), BulletSimulator(cfg)
    try:
        walled.load_plan(plan)
        open_.load_plan(bare)
        poses = place_objects(plan, [o.radius for o in walled._objects], 3, cfg.world_seed)
        walled.set_object_poses(poses)
        open_.set_object_poses(poses)
        assert not walled.is_free(*plan.partitions[0].mean(0))
        rng, less = np.random.default_rng(0), 0
        for _ in range(40):
            pose = walled.sample_pose(rng)
            walled.teleport(pose)
            open_.teleport(pose)
            a, b = walled.observe(), open_.observe()
            seen = dict(zip(a.instance_ids.tolist(), a.areas.tolist(), strict=True))
            for i, area in zip(b.instance_ids.tolist(), b.areas.tolist(), strict=True):
                assert seen.get(i, 0) <= area
                less += seen.get(i, 0) < area
        assert less > 0
    finally:
        walled.close()
        open_.close()


def test_a_marked_twin_differs_only_up_close_and_from_its_marked_side() -> None:
    """``sim.detail_pairs``: the mug and its marked twin rendered alone at the same pose, level
    with the camera. From the side the cube is on they differ in many pixels at 0.6 m and in
    almost none at 3 m; from the other side in almost none at any distance."""
    from interactron.sim.base import Pose
    from interactron.sim.bullet.assets import MESHES, detail_categories
    from interactron.sim.bullet.scene import ObjectPose, ObjectSpec

    cfg = SimConfig(image_size=128, detail_pairs=1)
    sim = BulletSimulator(cfg)
    try:
        assert "mug_marked" in sim.categories
        plan = plan_scene(cfg, 0)
        plan.furniture, plan.scene_id = [], -1
        plain, marked = MESHES[0], detail_categories(1)[0]
        assert marked.name == "mug_marked" and marked.file == plain.file
        plan.objects = [ObjectSpec(plain, 0.3, (0.9, 0.2, 0.2)),
                        ObjectSpec(marked, 0.3, (0.9, 0.2, 0.2))]
        sim.load_plan(plan)
        sim.set_object_poses([None, None])
        at = next(Pose(float(x), float(y), 0.0) for x in np.arange(0.5, 3, 0.25)
                  for y in np.arange(0.5, 3, 0.25) if sim.is_free(x, y) and sim.is_free(x + 3.5, y))
        z = cfg.camera_height - 0.15

        def seen(which: int, dist: float, yaw: float) -> np.ndarray:
            poses: list = [None, None]
            poses[which] = ObjectPose(at.x + dist, at.y, z, yaw, False, -1)
            sim.set_object_poses(poses)
            sim.teleport(at)
            return sim.observe().rgb

        def differ(dist: float, yaw: float) -> int:
            return int((seen(0, dist, yaw) != seen(1, dist, yaw)).any(-1).sum())

        facing, away = np.pi, 0.0  # the cube on the side towards the camera, or away from it
        close, far, behind = differ(0.6, facing), differ(3.0, facing), differ(0.6, away)
        assert close >= 40, close
        assert far <= close / 8 and behind <= close / 8, (close, far, behind)
    finally:
        sim.close()
