"""The AI2-THOR backend's pure parts, and its plumbing against a fake ``ai2thor`` module."""

from __future__ import annotations

import importlib.util
import math
import sys
import types
import zlib
from typing import Any, ClassVar

import numpy as np
import pytest

from interactron.config import SimConfig
from interactron.sim.base import Action, Pose, apply_action
from interactron.sim.thor import (
    THOR_CATEGORIES,
    ThorSimulator,
    boxes_from_detections,
    category_of_object_id,
    pose_from_thor,
    pose_to_thor,
    thor_scene_ids,
    thor_scene_name,
)


# -- scenes ---------------------------------------------------------------------------------
def test_scene_splits() -> None:
    train, test = thor_scene_ids("train"), thor_scene_ids("test")
    assert len(train) == 100 and len(set(train)) == 100
    assert len(test) == 20 and len(set(test)) == 20
    assert not set(train) & set(test)
    assert train[:3] == [1, 2, 3] and train[24:26] == [25, 201]
    assert test == [26, 27, 28, 29, 30, 226, 227, 228, 229, 230, 326, 327, 328, 329, 330,
                    426, 427, 428, 429, 430]
    assert set(train) | set(test) == {b + n for b in (0, 200, 300, 400) for n in range(1, 31)}
    assert "FloorPlan26" in [thor_scene_name(i) for i in test]
    assert "FloorPlan201" in [thor_scene_name(i) for i in train]


def test_scene_names_and_errors() -> None:
    assert thor_scene_name(1) == "FloorPlan1"
    assert thor_scene_name(430) == "FloorPlan430"
    for bad in (0, 31, 200, 231, 431):
        with pytest.raises(ValueError, match="not an iTHOR FloorPlan"):
            thor_scene_name(bad)
    with pytest.raises(ValueError, match="train, test"):
        thor_scene_ids("val")


# -- poses ----------------------------------------------------------------------------------
def test_cardinal_headings() -> None:
    # THOR rotation.y: 0 faces +z (our +y), 90 faces +x (our 0), clockwise from above.
    for rot_y, yaw in ((0.0, 90.0), (90.0, 0.0), (180.0, 270.0), (270.0, 180.0)):
        pose = pose_from_thor({"x": 1.5, "y": 0.9, "z": -2.25}, rot_y)
        assert pose == Pose(1.5, -2.25, yaw)
        position, back = pose_to_thor(pose)
        assert position == {"x": 1.5, "z": -2.25}
        assert back == rot_y


def test_pose_round_trips() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        x, z, rot = rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(0, 360)
        pose = pose_from_thor({"x": x, "z": z}, rot)
        assert 0.0 <= pose.yaw < 360.0
        position, rot_back = pose_to_thor(pose)
        assert position == {"x": x, "z": z}
        assert rot_back == pytest.approx(rot, abs=1e-9)
        again = pose_from_thor(position, rot_back)
        assert (again.x, again.y) == (pose.x, pose.y)
        assert again.yaw == pytest.approx(pose.yaw, abs=1e-9)
    for k in range(12):  # rotate-step headings are exact both ways
        yaw = 30.0 * k
        position, rot = pose_to_thor(Pose(0.0, 0.0, yaw))
        assert pose_from_thor(position, rot).yaw == yaw
    assert pose_to_thor(Pose(0.0, 0.0, -1e-15))[1] == 90.0
    assert pose_from_thor({"x": 0.0, "z": 0.0}, 90.0 + 1e-15).yaw == 0.0  # never 360


def test_rotate_left_is_thor_minus() -> None:
    for yaw in (0.0, 90.0, 180.0, 330.0):
        pose = Pose(0.0, 0.0, yaw)
        _, rot = pose_to_thor(pose)
        _, rot_left = pose_to_thor(apply_action(pose, Action.ROTATE_LEFT, 0.25, 30.0))
        _, rot_right = pose_to_thor(apply_action(pose, Action.ROTATE_RIGHT, 0.25, 30.0))
        assert rot_left == (rot - 30.0) % 360.0
        assert rot_right == (rot + 30.0) % 360.0


# -- categories -----------------------------------------------------------------------------
def test_categories() -> None:
    assert len(THOR_CATEGORIES) == len(set(THOR_CATEGORIES)) == 117
    assert "Floor" not in THOR_CATEGORIES
    mug, apple = THOR_CATEGORIES.index("Mug"), THOR_CATEGORIES.index("Apple")
    assert category_of_object_id("Mug|+01.23|+00.90|-00.45") == mug
    assert category_of_object_id("Apple|+1|+2|+3|AppleSliced_0") == apple
    assert category_of_object_id("Egg|+1|+2|+3|EggCracked_0") == THOR_CATEGORIES.index("Egg")
    assert (category_of_object_id("Sink|-01.99|+01.14|-00.98|SinkBasin")
            == THOR_CATEGORIES.index("SinkBasin"))
    assert (category_of_object_id("Bathtub|+1|+2|+3|BathtubBasin")
            == THOR_CATEGORIES.index("BathtubBasin"))
    assert category_of_object_id("TVStand|+1|+2|+3") == THOR_CATEGORIES.index("TVStand")
    assert category_of_object_id("Floor|+00.00|+00.00|+00.00") is None
    assert category_of_object_id("Spaceship|+1|+2|+3") is None
    assert category_of_object_id("Foo|+1|+2|+3|FooSliced_1") is None
    assert category_of_object_id("wall_12") is None
    assert category_of_object_id("") is None


# -- boxes ----------------------------------------------------------------------------------
def test_boxes_inclusive_to_exclusive_with_masks() -> None:
    size = 64
    mug, cup = "Mug|+1|+2|+3", "Cup|+4|+5|+6"
    mask = np.zeros((size, size), bool)
    mask[20:40, 10:30] = True
    mask[20:25, 10:15] = False  # 400 - 25 visible pixels
    detections: dict[str, Any] = {
        mug: [10, 20, 29, 39],
        cup: (50, 0, 70, 5),  # runs off the right edge: clipped to 64
        "Floor|+0|+0|+0": [0, 0, 63, 63],  # not a category: dropped
        "Apple|+0|+0|+0": [0, 0, 1, 1],  # area 4 < min_area: dropped
    }
    boxes, cats, ids, areas = boxes_from_detections(
        detections, {mug: mask}, category_of_object_id, min_area=5, image_size=size)
    assert boxes.dtype == np.float32 and boxes.shape == (2, 4)
    assert cats.dtype == ids.dtype == areas.dtype == np.int64
    # ordered by objectId: "Cup|..." < "Mug|..."
    np.testing.assert_array_equal(boxes, [[50, 0, 64, 6], [10, 20, 30, 40]])
    np.testing.assert_array_equal(cats, [THOR_CATEGORIES.index("Cup"),
                                         THOR_CATEGORIES.index("Mug")])
    np.testing.assert_array_equal(ids, [zlib.crc32(cup.encode()), zlib.crc32(mug.encode())])
    np.testing.assert_array_equal(areas, [14 * 6, 375])


def test_boxes_area_thresholds_and_empty() -> None:
    dets = {"Mug|+1|+2|+3": [0, 0, 3, 3], "Cup|+1|+2|+3": [-5, -5, 10, 2]}  # 16 px; 11*3 px
    boxes, _, _, areas = boxes_from_detections(dets, None, category_of_object_id, 16, 32)
    np.testing.assert_array_equal(boxes, [[0, 0, 11, 3], [0, 0, 4, 4]])
    np.testing.assert_array_equal(areas, [33, 16])
    _, _, _, areas = boxes_from_detections(dets, None, category_of_object_id, 17, 32)
    np.testing.assert_array_equal(areas, [33])
    tiny = {"Mug|+1|+2|+3": np.zeros((32, 32), bool)}  # mask wins over the box: 0 pixels
    assert boxes_from_detections(dets, tiny, category_of_object_id, 1, 32)[0].shape == (1, 4)
    outside = {"Mug|+1|+2|+3": [40, 40, 50, 50]}
    assert boxes_from_detections(outside, None, category_of_object_id, 1, 32)[0].shape == (0, 4)
    for empty in (None, {}):
        boxes, cats, ids, areas = boxes_from_detections(empty, None, category_of_object_id, 1, 32)
        assert boxes.shape == (0, 4) and boxes.dtype == np.float32
        assert cats.shape == ids.shape == areas.shape == (0,)
        assert cats.dtype == ids.dtype == areas.dtype == np.int64


# -- construction errors --------------------------------------------------------------------
def _one_line(exc: pytest.ExceptionInfo[RuntimeError]) -> str:
    message = str(exc.value)
    assert "\n" not in message
    return message


@pytest.mark.skipif(importlib.util.find_spec("ai2thor") is not None, reason="ai2thor installed")
def test_missing_ai2thor_says_how_to_install() -> None:
    with pytest.raises(RuntimeError) as exc:
        ThorSimulator(SimConfig(backend="thor"))
    assert '.[thor]' in _one_line(exc)


def test_unimportable_ai2thor_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ai2thor", None)  # makes `import ai2thor...` fail
    monkeypatch.setitem(sys.modules, "ai2thor.controller", None)
    with pytest.raises(RuntimeError) as exc:
        ThorSimulator(SimConfig(backend="thor"))
    assert 'pip install -e ".[thor]"' in _one_line(exc)


def test_missing_executable_is_reported_first(tmp_path: Any) -> None:
    cfg = SimConfig(backend="thor", thor_executable=str(tmp_path / "no-thor.x86_64"))
    with pytest.raises(RuntimeError) as exc:
        ThorSimulator(cfg)
    message = _one_line(exc)
    assert "thor_executable" in message and "no-thor.x86_64" in message


# -- plumbing against a fake controller -----------------------------------------------------
class _Event:
    def __init__(self, metadata: dict[str, Any], size: int, detections: Any, masks: Any):
        self.metadata = metadata
        self.frame = np.full((size, size, 3), 7, np.uint8)
        self.instance_detections2D = detections
        self.instance_masks = masks


class _FakeController:
    """Enough of THOR's semantics: clockwise rotation.y, 0 facing +z, reachable cells."""

    instances: ClassVar[list[_FakeController]] = []
    fail: ClassVar[Exception | None] = None

    def __init__(self, **kwargs: Any) -> None:
        if _FakeController.fail is not None:
            raise _FakeController.fail
        self.kwargs = kwargs
        self.calls: list[dict[str, Any]] = []
        self.position = {"x": 0.0, "y": 0.9, "z": 0.0}
        self.rot, self.horizon = 0.0, 30.0
        self.stopped = False
        self.detections: Any = {"Mug|+1|+2|+3": [10, 20, 29, 39], "Floor|+0|+0|+0": [0, 0, 5, 5]}
        self.last_event = self._event(True)
        _FakeController.instances.append(self)

    def _event(self, ok: bool, ret: Any = None) -> _Event:
        meta = {"lastActionSuccess": ok, "actionReturn": ret,
                "agent": {"position": dict(self.position), "rotation": {"x": 0, "y": self.rot,
                                                                        "z": 0}}}
        size = self.kwargs["width"]
        return _Event(meta, size, self.detections, None)

    def reset(self, scene: str) -> _Event:
        self.calls.append({"action": "reset", "scene": scene})
        self.last_event = self._event(True)
        return self.last_event

    def step(self, action: str, **args: Any) -> _Event:
        self.calls.append({"action": action, **args})
        ok, ret = True, None
        if action == "GetReachablePositions":
            ret = [{"x": 1.0, "y": 0.9, "z": 2.0}, {"x": 1.25, "y": 0.9, "z": 2.0}]
        elif action == "TeleportFull":
            ok = args["x"] < 5.0  # beyond x = 5 is a wall
            if ok:
                self.position = {"x": args["x"], "y": args["y"], "z": args["z"]}
                self.rot, self.horizon = args["rotation"]["y"], args["horizon"]
        elif action in ("MoveAhead", "MoveBack"):
            sign = 1.0 if action == "MoveAhead" else -1.0
            rad = math.radians(self.rot)
            x = self.position["x"] + sign * args["moveMagnitude"] * math.sin(rad)
            z = self.position["z"] + sign * args["moveMagnitude"] * math.cos(rad)
            ok = x < 5.0
            if ok:
                self.position = {"x": x, "y": self.position["y"], "z": z}
        elif action in ("RotateLeft", "RotateRight"):
            turn = args["degrees"] if action == "RotateRight" else -args["degrees"]
            self.rot = (self.rot + turn) % 360.0
        self.last_event = self._event(ok, ret)
        return self.last_event

    def stop(self) -> None:
        self.stopped = True


@pytest.fixture
def fake_thor(monkeypatch: pytest.MonkeyPatch) -> type[_FakeController]:
    package = types.ModuleType("ai2thor")
    controller = types.ModuleType("ai2thor.controller")
    controller.Controller = _FakeController  # type: ignore[attr-defined]
    package.controller = controller  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "ai2thor", package)
    monkeypatch.setitem(sys.modules, "ai2thor.controller", controller)
    monkeypatch.setattr(_FakeController, "instances", [])
    monkeypatch.setattr(_FakeController, "fail", None)
    return _FakeController


@pytest.mark.parametrize("text", [
    "No build exists for arch=Linux platforms=Linux64\nmore text",
    "Invalid commit_id: 5e43486351ac6339c399c199e601c9dd18daecc3 - no build exists for "
    "arch=Linux platforms=CloudRendering"])
def test_missing_build_says_plainly_what_is_missing(fake_thor: type[_FakeController],
                                                    text: str) -> None:
    fake_thor.fail = ValueError(text)
    with pytest.raises(RuntimeError) as exc:
        ThorSimulator(SimConfig(backend="thor"))
    message = _one_line(exc)
    assert "installed but its Unity simulator is not" in message
    assert "commit_id" not in message and "arch=" not in message  # ai2thor's words, not ours
    assert "Controller(download_only=True)" in message and "~/.ai2thor" in message
    assert "sim.thor_executable" in message and "local_executable_path" in message


def test_other_start_failures_are_quoted(fake_thor: type[_FakeController]) -> None:
    fake_thor.fail = RuntimeError("display :0 not found\nmore text")
    with pytest.raises(RuntimeError) as exc:
        ThorSimulator(SimConfig(backend="thor"))
    assert "could not start (RuntimeError: display :0 not found)" in _one_line(exc)


def test_simulator_against_fake(fake_thor: type[_FakeController], tmp_path: Any) -> None:
    exe = tmp_path / "thor.x86_64"
    exe.write_text("")
    cfg = SimConfig(backend="thor", image_size=64, thor_executable=str(exe))
    sim = ThorSimulator(cfg)
    ctrl = fake_thor.instances[0]
    assert ctrl.kwargs == dict(
        agentMode="default", gridSize=0.25, rotateStepDegrees=30.0, snapToGrid=False,
        renderInstanceSegmentation=True, width=64, height=64, fieldOfView=90.0,
        local_executable_path=str(exe))
    assert sim.categories == list(THOR_CATEGORIES)

    sim.reset(301, episode_seed=7)
    assert [c["action"] for c in ctrl.calls] == ["reset", "InitialRandomSpawn",
                                                 "GetReachablePositions", "TeleportFull"]
    assert ctrl.calls[0]["scene"] == "FloorPlan301"
    assert ctrl.calls[1] == {"action": "InitialRandomSpawn", "randomSeed": 7,
                             "forceVisible": True, "numPlacementAttempts": 5,
                             "placeStationary": True}
    assert ctrl.horizon == 20.0 and ctrl.calls[3]["standing"] is True
    ctrl.calls.clear()
    sim.reset(301, episode_seed=8)  # same scene: reloaded (reproducible), reachable cached
    assert [c["action"] for c in ctrl.calls] == ["reset", "InitialRandomSpawn", "TeleportFull"]

    rng = np.random.default_rng(0)
    for _ in range(20):
        pose = sim.sample_pose(rng)
        assert (pose.x, pose.y) in ((1.0, 2.0), (1.25, 2.0)) and pose.yaw % 30.0 == 0.0
    assert sim.teleport(Pose(1.0, 2.0, 0.0))
    assert ctrl.position == {"x": 1.0, "y": 0.9, "z": 2.0} and ctrl.rot == 90.0
    assert sim.pose == Pose(1.0, 2.0, 0.0)
    assert not sim.teleport(Pose(6.0, 2.0, 0.0)) and sim.pose == Pose(1.0, 2.0, 0.0)

    for action in (Action.ROTATE_LEFT, Action.MOVE_AHEAD, Action.ROTATE_RIGHT,
                   Action.ROTATE_RIGHT, Action.MOVE_BACK, Action.MOVE_AHEAD):
        before = sim.pose
        assert sim.step(action)
        expect = apply_action(before, action, cfg.move_step, cfg.rotate_step_deg)
        np.testing.assert_allclose(sim.pose.as_array(), expect.as_array(), atol=1e-12)
    assert sim.teleport(Pose(4.9, 0.0, 0.0))
    assert not sim.step(Action.MOVE_AHEAD) and sim.pose == Pose(4.9, 0.0, 0.0)

    obs = sim.observe()
    assert obs.rgb.shape == (64, 64, 3) and obs.rgb.dtype == np.uint8
    np.testing.assert_array_equal(obs.boxes, [[10, 20, 30, 40]])
    np.testing.assert_array_equal(obs.categories, [THOR_CATEGORIES.index("Mug")])
    np.testing.assert_array_equal(obs.areas, [400])
    ctrl.detections = None
    sim.step(Action.ROTATE_LEFT)
    assert sim.observe().num_objects == 0

    sim.close()
    sim.close()
    assert ctrl.stopped
