import math
import subprocess
import sys

import numpy as np
import pytest

from interactron.config import SimConfig
from interactron.sim.base import Action, Pose, boxes_from_segmentation
from interactron.sim.bullet.assets import CATEGORIES, MESHES
from interactron.sim.bullet.quiet import pybullet as pb
from interactron.sim.bullet.scene import ObjectPose, ObjectSpec, plan_scene
from interactron.sim.bullet.simulator import BulletSimulator


def test_boxes_from_a_hand_made_mask() -> None:
    seg = np.full((8, 10), -1)
    seg[1:4, 2:6] = 7  # 3 x 4 block
    seg[6, 9] = 7  # a stray visible pixel widens the box
    seg[5:8, 0:2] = 9  # 6 pixels, below min_area
    seg[0, 0] = 3  # not an object (e.g. a wall)
    boxes, cats, ids, areas = boxes_from_segmentation(seg, {7: 4, 9: 1}, min_area=8)
    assert boxes.tolist() == [[2.0, 1.0, 10.0, 7.0]]
    assert cats.tolist() == [4] and ids.tolist() == [7] and areas.tolist() == [13]


@pytest.fixture(scope="module")
def sim() -> BulletSimulator:
    s = BulletSimulator(SimConfig(image_size=128))
    yield s
    s.close()


def _single_box_scene(sim: BulletSimulator, pitch: float = 0.0) -> tuple[Pose, float]:
    """An empty room with one 0.4 m cube 2 m ahead of the camera, level with it."""
    sim.cfg.camera_pitch_deg = pitch
    plan = plan_scene(sim.cfg, 0)
    plan.furniture = []
    box = next(m for m in MESHES if m.name == "box")
    plan.objects = [ObjectSpec(box, 0.4, (1.0, 1.0, 1.0))]
    plan.scene_id = -1  # not a generated scene: force a rebuild on the next reset
    sim.load_plan(plan)
    sim.set_object_poses([None])
    pose = next(Pose(x, y, 0.0) for x in np.arange(0.5, 3, 0.25) for y in np.arange(0.5, 3, 0.25)
                if sim.is_free(x, y) and sim.is_free(x + 2.5, y))
    z = sim.cfg.camera_height - 0.2  # cube centred on the optical axis
    sim.set_object_poses([ObjectPose(pose.x + 2.0, pose.y, z, 0.0, False, -1)])
    sim.teleport(pose)
    return pose, 0.4


def test_box_of_a_known_object_matches_its_projection(sim: BulletSimulator) -> None:
    pose, side = _single_box_scene(sim)
    obs = sim.observe()
    assert obs.num_objects == 1 and CATEGORIES[obs.categories[0]] == "box"
    w = sim.cfg.image_size
    # Front face at distance 2 - side/2; focal length = (w/2) / tan(fov/2).
    half = (side / 2) / (2.0 - side / 2) * (w / 2) / math.tan(math.radians(45))
    x0, y0, x1, y1 = obs.boxes[0]
    assert x0 == pytest.approx(w / 2 - half, abs=1.0) and x1 == pytest.approx(w / 2 + half, abs=1.0)
    assert y0 == pytest.approx(w / 2 - half, abs=1.0) and y1 == pytest.approx(w / 2 + half, abs=1.0)
    # Turning left moves the cube right until the image border cuts it: the box then ends
    # at the border and shrinks with the visible part.
    sim.teleport(Pose(pose.x, pose.y, 30.0))
    inside = sim.observe()
    sim.teleport(Pose(pose.x, pose.y, 43.0))
    cut = sim.observe()
    sim.teleport(Pose(pose.x, pose.y, 47.0))
    more_cut = sim.observe()
    assert inside.boxes[0][2] < w and cut.boxes[0][2] == w and more_cut.boxes[0][2] == w
    assert more_cut.areas[0] < cut.areas[0]


def test_depth_is_the_distance_along_the_view_axis(sim: BulletSimulator) -> None:
    """The depth frame: the cube's front face 2 - side/2 ahead of a level camera, and with the
    camera pitched down, the floor under the image's bottom row where floor_depth puts it."""
    from interactron.sim.camera import floor_depth

    _, side = _single_box_scene(sim)
    obs = sim.observe()
    x0, y0, x1, y1 = obs.boxes[0].astype(int)
    assert obs.depth is not None and obs.depth.shape == obs.rgb.shape[:2]
    face = obs.depth[y0 + 2:y1 - 2, x0 + 2:x1 - 2]
    assert np.allclose(face, 2.0 - side / 2, atol=0.01), (face.min(), face.max())
    assert obs.depth[(y0 + y1) // 2, x0 - 3] > 2.4  # beside it: the free floor is 2.5 m deep
    _single_box_scene(sim, pitch=-30.0)
    depth, w = sim.observe().depth, sim.cfg.image_size
    bottom = np.array([[w / 2 - 0.5, w - 2.0, w / 2 + 0.5, w - 0.5]])  # row w-1's centre
    assert depth[w - 1, w // 2] == pytest.approx(floor_depth(bottom, sim.cfg, w)[0], rel=0.01)


def test_rendering_is_deterministic_within_and_across_processes(sim: BulletSimulator) -> None:
    sim.cfg.camera_pitch_deg = -20.0
    sim.reset(4, 11)
    pose = sim.sample_pose(np.random.default_rng(3))
    sim.teleport(pose)
    first = sim.observe()
    assert np.array_equal(first.rgb, sim.observe().rgb)
    code = (
        "import hashlib, numpy as np\n"
        "from interactron.config import SimConfig\n"
        "from interactron.sim.base import Pose\n"
        "from interactron.sim.bullet.simulator import BulletSimulator\n"
        "s = BulletSimulator(SimConfig(image_size=128))\n"
        "s.reset(2, 5); s.reset(4, 11)\n"
        f"s.teleport(Pose({pose.x!r}, {pose.y!r}, {pose.yaw!r}))\n"
        "o = s.observe()\n"
        "print(hashlib.sha256(o.rgb.tobytes() + o.boxes.tobytes()).hexdigest())\n"
    )
    import hashlib

    expected = hashlib.sha256(first.rgb.tobytes() + first.boxes.tobytes()).hexdigest()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == expected


def test_moves_stop_at_walls_and_leave_the_agent_in_place(sim: BulletSimulator) -> None:
    sim.reset(1, 0)
    sim.teleport(sim.sample_pose(np.random.default_rng(0)))
    for _ in range(200):  # rooms are at most a few metres: a wall or furniture must stop us
        before = sim.pose
        if not sim.step(Action.MOVE_AHEAD):
            assert sim.pose == before
            break
    else:
        pytest.fail("the agent walked 50 m without hitting anything")
    assert sim.step(Action.ROTATE_LEFT) and sim.pose.yaw == (before.yaw + 30) % 360
    # Inside a piece of furniture is never free.
    furn = sim._plan.furniture[0]
    assert not sim.is_free(furn.x, furn.y)
    assert not sim.teleport(Pose(furn.x, furn.y, 0.0))


def test_episodes_reshuffle_objects_but_not_the_room(sim: BulletSimulator) -> None:
    sim.reset(2, 1)
    pose = sim.sample_pose(np.random.default_rng(1))
    sim.teleport(pose)
    a = sim.observe()
    sim.reset(2, 2)
    sim.teleport(pose)
    b = sim.observe()
    sim.reset(2, 1)
    sim.teleport(pose)
    assert not np.array_equal(a.rgb, b.rgb)
    assert np.array_equal(a.rgb, sim.observe().rgb)


def test_alt_domain_changes_appearance_not_geometry() -> None:
    cfg = SimConfig(image_size=64)
    base, alt = plan_scene(cfg, 3), plan_scene(SimConfig(image_size=64, domain="alt"), 3)
    assert np.array_equal(base.layout.free, alt.layout.free)
    assert [f.category.name for f in base.furniture] == [f.category.name for f in alt.furniture]
    assert base.textures != alt.textures
    s = BulletSimulator(SimConfig(image_size=64, domain="alt"))
    d = BulletSimulator(cfg)
    try:
        for x in (s, d):
            x.reset(3, 0)
        pose = d.sample_pose(np.random.default_rng(0))
        s.teleport(pose)
        d.teleport(pose)
        ra, rd = s.observe().rgb.astype(float), d.observe().rgb.astype(float)
        assert np.abs(ra.mean((0, 1)) - rd.mean((0, 1))).max() > 5  # colour statistics differ
    finally:
        s.close()
        d.close()


def test_at_least_twenty_categories() -> None:
    assert len(CATEGORIES) >= 20 and len(set(CATEGORIES)) == len(CATEGORIES)


def test_culling_unseen_objects_changes_no_pixel(sim: BulletSimulator) -> None:
    sim.cfg.camera_pitch_deg = -20.0
    rng = np.random.default_rng(7)
    hidden_any = False
    for scene in (5, 6):
        sim.reset(scene, 3)
        for _ in range(15):
            sim.teleport(sim.sample_pose(rng))
            sim.cull = False
            full = sim.observe()
            sim.cull = True
            culled = sim.observe()
            assert np.array_equal(full.rgb, culled.rgb)
            assert np.array_equal(full.boxes, culled.boxes)
            hidden = sim._hide_unseen(sim.pose)
            hidden_any |= bool(hidden)
            for uid, pos, orn in hidden:
                pb.resetBasePositionAndOrientation(uid, pos, orn, physicsClientId=sim._cid)
    assert hidden_any, "some object should have been outside the view"
