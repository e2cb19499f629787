"""The camera geometry of sim/camera.py against the embedded simulator's own renders."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from interactron.config import SimConfig
from interactron.models.detr.box_ops import pairwise_iou
from interactron.sim.base import Action
from interactron.sim.camera import camera_basis, floor_depth, project_boxes

SIZE = 64


def test_a_pose_maps_to_itself_and_a_pure_turn_does_not_depend_on_depth() -> None:
    sim, depths = SimConfig(), np.array([0.7, 2.0, 6.0])
    boxes = np.array([[10.0, 20.0, 30.0, 40.0], [40.0, 5.0, 60.0, 50.0]])
    pose = np.array([1.0, -2.0, 60.0])
    same = project_boxes(boxes, pose, pose, sim, SIZE, depths)
    assert np.allclose(same, boxes[:, None], atol=1e-9)
    turned = project_boxes(boxes, pose, pose + np.array([0.0, 0.0, 30.0]), sim, SIZE, depths)
    assert np.allclose(turned, turned[:, :1], atol=1e-6)  # the same box at every depth
    assert not np.allclose(turned, same)
    ahead = pose + np.array([0.25 * np.cos(np.pi / 3), 0.25 * np.sin(np.pi / 3), 0.0])  # yaw 60
    moved = project_boxes(boxes, pose, ahead, sim, SIZE, depths)
    width = moved[..., 2] - moved[..., 0]
    assert (np.diff(width, axis=1) < 0).all(), "moving ahead enlarges near objects the most"
    assert (width[:, 0] > boxes[:, 2] - boxes[:, 0]).all()


def test_floor_depth_is_the_depth_of_the_floor_point_under_a_box() -> None:
    sim = SimConfig()
    point = np.array([3.0, 0.4, 0.0])  # on the floor, in front of a camera at the origin
    right, up, fwd = camera_basis(0.0, sim.camera_pitch_deg)
    rel = point - np.array([0.0, 0.0, sim.camera_height])
    f = (SIZE / 2) / np.tan(np.radians(sim.fov_deg) / 2)
    u, v = SIZE / 2 + f * (rel @ right) / (rel @ fwd), SIZE / 2 - f * (rel @ up) / (rel @ fwd)
    box = np.array([[u - 3.0, v - 10.0, u + 3.0, v]])
    assert np.allclose(floor_depth(box, sim, SIZE), rel @ fwd)


def test_boxes_seen_before_a_turn_land_on_the_same_objects_after_it(smoke_store: Path) -> None:
    """Every object seen at the start and after one turn: its box, projected through the two
    stored poses, overlaps its rendered box; projected through the wrong turn, it does not."""
    import torch

    from interactron.data.store import Store

    store = Store(smoke_store)
    sim = SimConfig(**{k: v for k, v in store.manifest["identity"]["sim"].items()
                       if k in SimConfig.__dataclass_fields__})
    right, wrong = [], []
    size = store.image_size

    def inside(b: np.ndarray) -> bool:  # not cut by the image border
        return b[0] > 1 and b[1] > 1 and b[2] < size - 2 and b[3] < size - 2

    for split in ("train", "test"):
        for i in range(store.num_tasks(split)):
            task = store.task(split, i)
            f0 = task.frame(0)
            for turn, other in ((Action.ROTATE_LEFT, Action.ROTATE_RIGHT),
                                (Action.ROTATE_RIGHT, Action.ROTATE_LEFT)):
                s = int(task.transitions[0, turn])
                fk = task.frame(s)
                for j, iid in enumerate(f0.instance_ids):
                    k = np.nonzero(fk.instance_ids == iid)[0]
                    if not len(k) or not inside(f0.boxes[j]) or not inside(fk.boxes[k[0]]):
                        continue
                    box, target = f0.boxes[j:j + 1].astype(float), fk.boxes[k[0]:k[0] + 1]
                    for out, pose in ((right, task.poses[s]),
                                      (wrong, task.poses[int(task.transitions[0, other])])):
                        shown = project_boxes(box, task.poses[0], pose, sim, size,
                                              np.array([2.0]))[0]  # any depth: a pure turn
                        iou = pairwise_iou(torch.as_tensor(np.nan_to_num(shown, nan=-1.0)),
                                           torch.as_tensor(target, dtype=torch.float64))[0]
                        out.append(float(iou[0, 0]))
    assert len(right) >= 5, "the smoke store has objects seen on both sides of a turn"
    # visible-pixel boxes change with occlusion, so a right projection overlaps ~0.7, not 1
    assert np.median(right) > 0.5 and np.median(wrong) < 0.2, (np.median(right), np.median(wrong))
