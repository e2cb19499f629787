"""The AI2-THOR backend: iTHOR FloorPlans driven through ``ai2thor.controller.Controller``.

AI2-THOR is an optional extra (``pip install -e ".[thor]"``) and is imported only when a
:class:`ThorSimulator` is built. The module-level helpers (scene ids, pose and box conversion,
category mapping) are pure and need no ai2thor.

Conventions. THOR is left-handed with y up: an agent stands at (x, y, z) with heading
``rotation.y`` in degrees, 0 facing +z and growing clockwise seen from above (RotateRight adds).
Our :class:`Pose` lives on the floor plane with z up: our x is THOR x, our y is THOR z, and
``yaw = (90 - rotation.y) mod 360`` (counter-clockwise from +x), so both frames agree on what
"left" means. THOR's 2D detections are inclusive corner pixels; ours are exclusive edges.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from interactron.config import SimConfig
from interactron.sim.base import Action, Observation, Pose, SimulatorUnavailable

# iTHOR room types: the first FloorPlan number of each; every type has 30 scenes.
ROOM_BASES = {"kitchen": 0, "living_room": 200, "bedroom": 300, "bathroom": 400}
SCENES_PER_ROOM = 30
TRAIN_PER_ROOM = 25  # numbers 1..25 of each room type train, 26..30 test
SPLITS = ("train", "test")

# The iTHOR objectTypes used as detection classes. Left out on purpose: "Floor" (the ground
# plane fills most frames and is background, like the walls and ceiling, which THOR does not
# expose as objects at all), and the state variants (AppleSliced, BreadSliced, EggCracked, ...),
# which are counted as their base type (see category_of_object_id).
THOR_CATEGORIES: tuple[str, ...] = (
    "AlarmClock", "AluminumFoil", "Apple", "ArmChair", "BaseballBat", "BasketBall", "Bathtub",
    "BathtubBasin", "Bed", "Blinds", "Book", "Boots", "Bottle", "Bowl", "Box", "Bread",
    "ButterKnife", "Cabinet", "Candle", "CD", "CellPhone", "Chair", "Cloth", "CoffeeMachine",
    "CoffeeTable", "CounterTop", "CreditCard", "Cup", "Curtains", "Desk", "DeskLamp", "Desktop",
    "DiningTable", "DishSponge", "DogBed", "Drawer", "Dresser", "Dumbbell", "Egg", "Faucet",
    "FloorLamp", "Footstool", "Fork", "Fridge", "GarbageBag", "GarbageCan", "HandTowel",
    "HandTowelHolder", "HousePlant", "Kettle", "KeyChain", "Knife", "Ladle", "Laptop",
    "LaundryHamper", "Lettuce", "LightSwitch", "Microwave", "Mirror", "Mug", "Newspaper",
    "Ottoman", "Painting", "Pan", "PaperTowelRoll", "Pen", "Pencil", "PepperShaker", "Pillow",
    "Plate", "Plunger", "Poster", "Pot", "Potato", "RemoteControl", "RoomDecor", "Safe",
    "SaltShaker", "ScrubBrush", "Shelf", "ShelvingUnit", "ShowerCurtain", "ShowerDoor",
    "ShowerGlass", "ShowerHead", "SideTable", "Sink", "SinkBasin", "SoapBar", "SoapBottle",
    "Sofa", "Spatula", "Spoon", "SprayBottle", "Statue", "Stool", "StoveBurner", "StoveKnob",
    "TableTopDecor", "TeddyBear", "Television", "TennisRacket", "TissueBox", "Toaster", "Toilet",
    "ToiletPaper", "ToiletPaperHanger", "Tomato", "Towel", "TowelHolder", "TVStand",
    "VacuumCleaner", "Vase", "Watch", "WateringCan", "Window", "WineBottle",
)
_CATEGORY_INDEX = {name: i for i, name in enumerate(THOR_CATEGORIES)}

_THOR_ACTIONS = {
    Action.MOVE_AHEAD: "MoveAhead",
    Action.MOVE_BACK: "MoveBack",
    Action.ROTATE_LEFT: "RotateLeft",
    Action.ROTATE_RIGHT: "RotateRight",
}


# -- scenes ---------------------------------------------------------------------------------
def thor_scene_ids(split: str) -> list[int]:
    """FloorPlan numbers of a split: 'train' = 1-25 of each room type (100), 'test' = 26-30 (20)."""
    if split not in SPLITS:
        raise ValueError(f"unknown split '{split}'; use one of {', '.join(SPLITS)}")
    numbers = range(1, TRAIN_PER_ROOM + 1) if split == "train" else range(
        TRAIN_PER_ROOM + 1, SCENES_PER_ROOM + 1)
    return [base + n for base in ROOM_BASES.values() for n in numbers]


def thor_scene_name(scene_id: int) -> str:
    """The iTHOR scene name of a scene id (ids are FloorPlan numbers, e.g. 201 -> FloorPlan201)."""
    if not any(base < scene_id <= base + SCENES_PER_ROOM for base in ROOM_BASES.values()):
        raise ValueError(f"scene id {scene_id} is not an iTHOR FloorPlan; "
                         "use 1-30, 201-230, 301-330 or 401-430")
    return f"FloorPlan{scene_id}"


# -- poses ----------------------------------------------------------------------------------
def _wrap_deg(angle: float) -> float:
    """``angle`` folded into [0, 360) (``%`` alone can return 360.0 for tiny negatives)."""
    out = angle % 360.0
    return 0.0 if out >= 360.0 else out


def pose_from_thor(position: Mapping[str, float], rotation_y: float) -> Pose:
    """Our floor pose from a THOR agent position (keys x, z; y ignored) and ``rotation.y``."""
    return Pose(float(position["x"]), float(position["z"]), _wrap_deg(90.0 - float(rotation_y)))


def pose_to_thor(pose: Pose) -> tuple[dict[str, float], float]:
    """THOR position ``{x, z}`` and ``rotation.y`` of ``pose``; the caller supplies the height y."""
    return {"x": float(pose.x), "z": float(pose.y)}, _wrap_deg(90.0 - float(pose.yaw))


# -- categories and boxes -------------------------------------------------------------------
def category_of_object_id(object_id: str) -> int | None:
    """Index in THOR_CATEGORIES of a THOR objectId like ``"Mug|+01.23|+00.90|-00.45"``, or None.

    Child parts named after the coordinates count as their own type when it is a category
    (``"Sink|...|SinkBasin"`` -> SinkBasin); other children, such as slices
    (``"Apple|...|AppleSliced_0"``), count as the parent's type.
    """
    parts = object_id.split("|")
    if len(parts) > 4:
        stem, _, tail = parts[-1].rpartition("_")
        child = stem if stem and tail.isdigit() else parts[-1]
        if child in _CATEGORY_INDEX:
            return _CATEGORY_INDEX[child]
    return _CATEGORY_INDEX.get(parts[0])


def instance_id_of(object_id: str) -> int:
    """A stable non-negative integer for a THOR objectId (its CRC-32), the same in every frame."""
    return zlib.crc32(object_id.encode("utf-8"))


def boxes_from_detections(
    detections: Mapping[str, Sequence[float] | np.ndarray] | None,
    masks: Mapping[str, np.ndarray] | None,
    categories_of: Callable[[str], int | None],
    min_area: int,
    image_size: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Boxes, categories, instance ids and areas from THOR's inclusive ``[x1, y1, x2, y2]``.

    Boxes become exclusive edges clipped to the frame; areas are mask pixel counts where a mask
    is given, else box areas. Unknown categories and areas below ``min_area`` are dropped;
    rows are ordered by objectId.
    """
    dets = detections if detections is not None else {}
    rows: list[tuple[tuple[float, float, float, float], int, int, int]] = []
    for oid in sorted(dets):
        cat = categories_of(oid)
        if cat is None:
            continue
        x1, y1, x2, y2 = (float(v) for v in dets[oid])
        x0, y0 = min(max(x1, 0.0), image_size), min(max(y1, 0.0), image_size)
        xe, ye = min(max(x2 + 1.0, 0.0), image_size), min(max(y2 + 1.0, 0.0), image_size)
        if xe <= x0 or ye <= y0:
            continue
        mask = None if masks is None else masks.get(oid)
        area = (int(np.count_nonzero(mask)) if mask is not None
                else round((xe - x0) * (ye - y0)))
        if area < min_area:
            continue
        rows.append(((x0, y0, xe, ye), int(cat), instance_id_of(oid), area))
    boxes = np.array([r[0] for r in rows], np.float32).reshape(-1, 4)
    cats = np.array([r[1] for r in rows], np.int64)
    ids = np.array([r[2] for r in rows], np.int64)
    areas = np.array([r[3] for r in rows], np.int64)
    return boxes, cats, ids, areas


# -- the simulator --------------------------------------------------------------------------
def _first_line(exc: BaseException) -> str:
    """``Type: first line of the message`` of an exception, for one-line errors."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _no_build(exc: Exception) -> bool:
    """Whether ai2thor failed because no Unity build was found or could be downloaded (it
    says "Invalid commit_id ... no build exists for arch=..." or "No build exists ...")."""
    text = str(exc).lower()
    return "no build exists" in text or "invalid commit_id" in text


class ThorSimulator:
    """The :class:`~interactron.sim.base.Simulator` backed by AI2-THOR (iTHOR, default agent).

    THOR fixes the agent's camera height, so ``cfg.camera_height`` is not used; the pitch is
    set through the horizon on every teleport.
    """

    def __init__(self, cfg: SimConfig) -> None:
        self.cfg = cfg
        self.categories: list[str] = list(THOR_CATEGORIES)
        exe = Path(cfg.thor_executable).expanduser() if cfg.thor_executable else None
        if exe is not None and not exe.is_file():
            raise SimulatorUnavailable(
                f"sim.thor_executable is {cfg.thor_executable!r} but no such file exists; point "
                "it at the AI2-THOR Unity executable or unset it")
        try:
            from ai2thor.controller import Controller
        except ImportError as exc:
            raise SimulatorUnavailable("sim.backend 'thor' needs AI2-THOR, which is not installed; "
                               'install it with `pip install -e ".[thor]"`') from exc
        settings: dict[str, Any] = dict(
            agentMode="default", gridSize=cfg.move_step, rotateStepDegrees=cfg.rotate_step_deg,
            snapToGrid=False, renderInstanceSegmentation=True, width=cfg.image_size,
            height=cfg.image_size, fieldOfView=cfg.fov_deg)
        if exe is not None:
            settings["local_executable_path"] = str(exe)
        try:
            self._controller: Any = Controller(**settings)
        except Exception as exc:
            if exe is not None:
                raise SimulatorUnavailable(
                    f"AI2-THOR could not start sim.thor_executable {str(exe)!r} "
                    f"({_first_line(exc)})") from exc
            get = ("run `ai2thor.controller.Controller(download_only=True)` on a connected "
                   "machine and copy ~/.ai2thor to this one, or set sim.thor_executable to a "
                   "Unity executable (passed as local_executable_path)")
            if _no_build(exc):
                raise SimulatorUnavailable(
                    "AI2-THOR is installed but its Unity simulator is not: ai2thor downloads "
                    "a build for this platform into ~/.ai2thor when it first starts, and none "
                    f"could be had here; {get}") from exc
            raise SimulatorUnavailable(
                f"AI2-THOR could not start ({_first_line(exc)}); if its Unity build is "
                f"missing, {get}") from exc
        self._event: Any = self._controller.last_event
        self._scene_id: int | None = None
        self._reachable: dict[int, list[tuple[float, float]]] = {}

    def _success(self) -> bool:
        return bool(self._event.metadata["lastActionSuccess"])

    def reset(self, scene_id: int, episode_seed: int) -> None:
        """Reload ``scene_id`` and re-spawn its objects with seed ``episode_seed``.

        The scene is reloaded every time so that the same (scene, seed) always gives the same
        layout: InitialRandomSpawn starts from the current layout, not the scene's default.
        """
        self._event = self._controller.reset(scene=thor_scene_name(scene_id))
        self._scene_id = scene_id
        self._event = self._controller.step(
            action="InitialRandomSpawn", randomSeed=int(episode_seed) % 2**31, forceVisible=True,
            numPlacementAttempts=5, placeStationary=True)
        if scene_id not in self._reachable:
            event = self._controller.step(action="GetReachablePositions")
            self._reachable[scene_id] = [(float(p["x"]), float(p["z"]))
                                         for p in event.metadata["actionReturn"] or []]
            self._event = event
        self.teleport(self.pose)  # applies the configured camera pitch

    def sample_pose(self, rng: np.random.Generator) -> Pose:
        """A random reachable position with a heading that is a multiple of the rotate step."""
        assert self._scene_id is not None, "call reset() first"
        cells = self._reachable[self._scene_id]
        if not cells:
            raise RuntimeError(f"{thor_scene_name(self._scene_id)} has no reachable positions")
        x, z = cells[int(rng.integers(len(cells)))]
        steps = round(360 / self.cfg.rotate_step_deg)
        return Pose(x, z, float(rng.integers(steps) * self.cfg.rotate_step_deg))

    def teleport(self, pose: Pose) -> bool:
        """``TeleportFull`` to ``pose`` at the agent's current height; False if THOR refuses."""
        position, rotation_y = pose_to_thor(pose)
        height = float(self._event.metadata["agent"]["position"]["y"])
        self._event = self._controller.step(
            action="TeleportFull", x=position["x"], y=height, z=position["z"],
            rotation={"x": 0.0, "y": rotation_y, "z": 0.0}, horizon=-self.cfg.camera_pitch_deg,
            standing=True)
        return self._success()

    def step(self, action: Action) -> bool:
        """Take ``action``; THOR leaves a blocked agent in place and reports the failure."""
        name = _THOR_ACTIONS[Action(action)]
        if name in ("MoveAhead", "MoveBack"):
            self._event = self._controller.step(action=name, moveMagnitude=self.cfg.move_step)
        else:
            self._event = self._controller.step(action=name, degrees=self.cfg.rotate_step_deg)
        return self._success()

    @property
    def pose(self) -> Pose:
        """The agent's pose from the last event's metadata."""
        agent = self._event.metadata["agent"]
        return pose_from_thor(agent["position"], agent["rotation"]["y"])

    def observe(self) -> Observation:
        """The last event's frame with boxes from THOR's instance detections and masks."""
        event = self._event
        rgb = np.ascontiguousarray(np.asarray(event.frame, dtype=np.uint8)[..., :3])
        boxes, cats, ids, areas = boxes_from_detections(
            event.instance_detections2D, event.instance_masks, category_of_object_id,
            self.cfg.min_box_area, self.cfg.image_size)
        return Observation(rgb, boxes, cats, ids, areas)

    def close(self) -> None:
        """Stop the Unity process (safe to call twice)."""
        controller = getattr(self, "_controller", None)
        if controller is not None:
            controller.stop()
            self._controller = None


__all__ = [
    "THOR_CATEGORIES", "ThorSimulator", "boxes_from_detections", "category_of_object_id",
    "instance_id_of", "pose_from_thor", "pose_to_thor", "thor_scene_ids", "thor_scene_name",
]
