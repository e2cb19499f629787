"""The embedded simulator: procedurally generated rooms rendered by pybullet's TinyRenderer.

One pybullet DIRECT connection per simulator (and so per process). Scenes are built from a
:class:`ScenePlan`; ``reset`` re-places the small objects for each episode. Boxes come from
the instance-segmentation mask, so they cover only the visible part of each object.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from interactron import atomic, cache_home
from interactron.config import SimConfig
from interactron.sim.base import Action, Observation, Pose, apply_action, boxes_from_segmentation
from interactron.sim.bullet.assets import (
    DATA,
    MARKER_COLOUR,
    MeshCategory,
    category_names,
    furniture_parts,
    obj_extent,
    uv_obj,
)
from interactron.sim.bullet.looks import Look
from interactron.sim.bullet.quiet import pybullet as pb
from interactron.sim.bullet.quiet import quiet_fds
from interactron.sim.bullet.rooms import WALL_HEIGHT, plane_obj, segment_distance, wall_obj
from interactron.sim.bullet.scene import (
    PARTITION_HEIGHT,
    ObjectPose,
    ScenePlan,
    place_objects,
    plan_scene,
)
from interactron.sim.bullet.textures import look_file, texture_file

NEAR, FAR = 0.05, 30.0


@dataclass
class _Loaded:
    """A small object as loaded: its body, scale, footprint radius and lowest point."""

    uid: int
    category: MeshCategory
    scale: float
    radius: float  # metres, footprint (for placement and collisions)
    low: float  # height of the lowest point above the body origin (URDFs, at load)
    size: float  # metres along the largest side: a sphere this big around it holds it all
    marker: int | None = None  # the body of a marked twin's cube (MeshCategory.marker)


def asset_cache() -> Path:
    """Where generated textures and room meshes live (``INTERACTRON_CACHE`` overrides)."""
    return cache_home() / "assets"


class BulletSimulator:
    """The :class:`~interactron.sim.base.Simulator` backed by pybullet."""

    def __init__(self, cfg: SimConfig, cache: Path | None = None) -> None:
        self.cfg = cfg
        self.categories: list[str] = category_names(cfg.twin_pairs, cfg.extra_categories,
                                                       cfg.detail_pairs)
        self._cat_index = {c: i for i, c in enumerate(self.categories)}
        self._cache = cache or asset_cache()
        with quiet_fds():
            self._cid = pb.connect(pb.DIRECT)
        self._plan: ScenePlan | None = None
        self._pose = Pose(0.0, 0.0, 0.0)
        self._proj = pb.computeProjectionMatrixFOV(cfg.fov_deg, 1.0, NEAR, FAR)
        self._uid_instance: np.ndarray = np.zeros(0, np.int64)
        self.cull = True  # skip objects outside the field of view when rendering
        self._instance_category: dict[int, int] = {}
        self._look_textures: dict[tuple[int, int, str], int] = {}  # a look's, loaded once a scene

    # -- scene building -------------------------------------------------------------------
    def _texture(self, family: str, seed: int) -> int:
        path = texture_file(self._cache, family, seed, self.cfg.domain)
        return pb.loadTexture(str(path), physicsClientId=self._cid)

    def _mesh_body(self, obj_text: str, name: str, texture: int) -> int:
        path = self._cache / f"{name}.obj"
        if not path.exists() or path.read_text() != obj_text:
            atomic.write_bytes(path, obj_text.encode())
        vis = pb.createVisualShape(pb.GEOM_MESH, fileName=str(path), physicsClientId=self._cid)
        uid = pb.createMultiBody(0, -1, vis, physicsClientId=self._cid)
        pb.changeVisualShape(uid, -1, textureUniqueId=texture, rgbaColor=(1, 1, 1, 1),
                             physicsClientId=self._cid)
        return uid

    def load_plan(self, plan: ScenePlan) -> None:
        """Build the scene ``plan`` describes (objects unplaced until ``set_object_poses``)."""
        cid = self._cid
        with quiet_fds():
            pb.resetSimulation(physicsClientId=cid)
            self._look_textures = {}  # the reset dropped the textures
            tex = {s: self._texture(f, seed) for s, (f, seed) in plan.textures.items()}
            tag = f"{self.cfg.domain}_{self.cfg.world_seed}_{plan.scene_id}"
            size = plan.layout.size
            self._mesh_body(plane_obj(size, 0.0, plan.tile["floor"]), f"floor_{tag}", tex["floor"])
            self._mesh_body(plane_obj(size, WALL_HEIGHT, plan.tile["ceiling"]), f"ceil_{tag}",
                            tex["ceiling"])
            self._mesh_body(wall_obj(plan.layout.segments, plan.tile["wall"]), f"walls_{tag}",
                            tex["wall"])
            if len(plan.partitions):  # named by content: each count of them its own file
                obj = wall_obj(plan.partitions, plan.tile["wall"], PARTITION_HEIGHT)
                digest = hashlib.sha256(obj.encode()).hexdigest()[:12]
                self._mesh_body(obj, f"partitions_{tag}_{digest}", tex["wall"])
            uid_instance: dict[int, int] = {}
            self._instance_category = {}
            instance = 0
            for furn in plan.furniture:
                instance += 1
                self._instance_category[instance] = self._cat_index[furn.category.name]
                orn = pb.getQuaternionFromEuler((0, 0, furn.yaw))
                c, s = math.cos(furn.yaw), math.sin(furn.yaw)
                for part in furniture_parts(furn.category, furn.scale):
                    px, py, pz = part.pos
                    pos = (furn.x + c * px - s * py, furn.y + s * px + c * py, pz)
                    colour = (*furn.colours[part.colour], 1.0)
                    if part.shape == "box":
                        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=part.dims,
                                                   rgbaColor=colour, physicsClientId=cid)
                    else:
                        vis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=part.dims[0],
                                                   length=part.dims[1], rgbaColor=colour,
                                                   physicsClientId=cid)
                    uid = pb.createMultiBody(0, -1, vis, pos, orn, physicsClientId=cid)
                    uid_instance[uid] = instance
            self._objects: list[_Loaded] = []
            for spec in plan.objects:
                instance += 1
                loaded = self._load_object(spec.category, spec.size, spec.colour, spec.look)
                self._instance_category[instance] = self._cat_index[spec.category.name]
                uid_instance[loaded.uid] = instance
                if loaded.marker is not None:  # the cube's pixels are the object's
                    uid_instance[loaded.marker] = instance
                self._objects.append(loaded)
        lut = np.zeros(max(uid_instance, default=0) + 2, np.int64)  # index uid + 1; -1 = sky
        for uid, inst in uid_instance.items():
            lut[uid + 1] = inst
        self._uid_instance = lut
        self._plan = plan

    def _load_object(self, cat: MeshCategory, size: float, colour: tuple[float, float, float],
                     look: Look | None = None) -> _Loaded:
        """Create one small object, scaled so its largest side measures ``size`` metres; a
        local-world ``look`` replaces its texture and colours."""
        cid = self._cid
        if cat.urdf:
            uid = pb.loadURDF(str(DATA / cat.file), useFixedBase=True, physicsClientId=cid)
            lo, hi = _body_aabb(uid, cid)
            scale = size / float(max(hi - lo))
            pb.removeBody(uid, physicsClientId=cid)
            uid = pb.loadURDF(str(DATA / cat.file), useFixedBase=True, globalScaling=scale,
                              physicsClientId=cid)
            lo, hi = _body_aabb(uid, cid)
            if look is not None:
                for link in range(-1, pb.getNumJoints(uid, physicsClientId=cid)):
                    pb.changeVisualShape(uid, link, rgbaColor=(*look.colours[link % 2], 1.0),
                                         physicsClientId=cid)
            return _Loaded(uid, cat, scale, float(max(hi[:2] - lo[:2]) / 2), float(lo[2]), size)
        lo, hi = obj_extent(cat.file, cat.rpy, cat.stretch)
        scale = size / float(max(hi - lo))
        file = DATA / cat.file
        if look is not None:  # a copy with texture coordinates, so the look's pattern shows
            file = self._cache / f"uv_{cat.file.replace('/', '_')}"
            if not file.exists():
                atomic.write_bytes(file, uv_obj(cat.file).encode())
        vis = pb.createVisualShape(pb.GEOM_MESH, fileName=str(file),
                                   meshScale=[scale * k for k in cat.stretch],
                                   rgbaColor=(*colour, 1.0), physicsClientId=cid)
        uid = pb.createMultiBody(0, -1, vis, physicsClientId=cid)
        if look is not None:
            if look.key not in self._look_textures:
                self._look_textures[look.key] = pb.loadTexture(
                    str(look_file(self._cache, look)), physicsClientId=cid)
            pb.changeVisualShape(uid, -1, textureUniqueId=self._look_textures[look.key],
                                 rgbaColor=(1, 1, 1, 1), physicsClientId=cid)
        elif cat.texture is not None:
            if cat.texture.startswith("gen:"):
                tex = self._texture(cat.texture[4:], 0)
            else:
                tex = pb.loadTexture(str(DATA / cat.texture), physicsClientId=cid)
            pb.changeVisualShape(uid, -1, textureUniqueId=tex, rgbaColor=(1, 1, 1, 1),
                                 physicsClientId=cid)
        radius = float(np.hypot(*(hi[:2] - lo[:2])) / 2 * scale)  # stretch and rpy included
        marker = None
        if cat.marker > 0:
            half = cat.marker * size / 2
            mark = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[half] * 3,
                                        rgbaColor=(*MARKER_COLOUR, 1.0), physicsClientId=cid)
            marker = pb.createMultiBody(0, -1, mark, physicsClientId=cid)
        return _Loaded(uid, cat, scale, radius, float(lo[2] * scale), size, marker)

    def set_object_poses(self, poses: list[ObjectPose | None]) -> None:
        """Put each small object of the scene at its pose (None: out of sight)."""
        self._floor_obstacles = []
        self._placed: list[tuple[int, tuple, tuple, float, float, float, float]] = []
        for obj, pose in zip(self._objects, poses, strict=True):
            uid, cat = obj.uid, obj.category
            if pose is None:  # could not be placed: park it out of sight under the floor
                for body in (uid, obj.marker):
                    if body is not None:
                        pb.resetBasePositionAndOrientation(body, (0, 0, -50), (0, 0, 0, 1),
                                                           physicsClientId=self._cid)
                continue
            rpy = (cat.rpy[0] + (math.pi / 2 if pose.on_side else 0.0), cat.rpy[1], pose.yaw)
            orn = pb.getQuaternionFromEuler(rpy)
            if cat.urdf:
                z = pose.z - obj.low
                pb.resetBasePositionAndOrientation(uid, (pose.x, pose.y, z),
                                                   pb.getQuaternionFromEuler((0, 0, pose.yaw)),
                                                   physicsClientId=self._cid)
            else:
                lo, hi = obj_extent(cat.file, rpy, cat.stretch)
                cx, cy = (lo[:2] + hi[:2]) / 2 * obj.scale
                pb.resetBasePositionAndOrientation(
                    uid, (pose.x - cx, pose.y - cy, pose.z - lo[2] * obj.scale), orn,
                    physicsClientId=self._cid)
                if obj.marker is not None:
                    self._place_marker(obj, pose, (hi - lo) * obj.scale)
            if pose.support < 0:
                self._floor_obstacles.append((pose.x, pose.y, obj.radius))
            pos, orn = pb.getBasePositionAndOrientation(uid, physicsClientId=self._cid)
            self._placed.append((uid, pos, orn, pose.x, pose.y, pose.z, obj.size))

    def _place_marker(self, obj: _Loaded, pose: ObjectPose, extent: np.ndarray) -> None:
        """A marked twin's cube, half sunk into the side its yaw faces, at mid height
        (``extent``: the object's axis-aligned size as placed)."""
        d = np.array([math.cos(pose.yaw), math.sin(pose.yaw)])
        reach = float(abs(d[0]) * extent[0] + abs(d[1]) * extent[1]) / 2
        x, y = np.array([pose.x, pose.y]) + d * reach
        pb.resetBasePositionAndOrientation(
            obj.marker, (float(x), float(y), pose.z + float(extent[2]) / 2),
            pb.getQuaternionFromEuler((0, 0, pose.yaw)), physicsClientId=self._cid)

    # -- the Simulator interface ----------------------------------------------------------
    def reset(self, scene_id: int, episode_seed: int) -> None:
        """Load ``scene_id`` if needed and re-place its small objects for ``episode_seed``."""
        if self._plan is None or self._plan.scene_id != scene_id:
            self.load_plan(plan_scene(self.cfg, scene_id))
        assert self._plan is not None
        radii = [o.radius for o in self._objects]
        with quiet_fds():
            self.set_object_poses(place_objects(self._plan, radii, episode_seed,
                                             self.cfg.world_seed))
        self._episode = episode_seed

    def is_free(self, x: float, y: float) -> bool:
        """Whether the agent's disc fits at (x, y): inside the room, off walls and furniture."""
        assert self._plan is not None, "call reset() first"
        r = self.cfg.agent_radius
        if not self._plan.layout.is_free_cell(x, y):
            return False
        if segment_distance(np.array([[x, y]]), self._plan.layout.segments)[0] < r:
            return False
        partitions = self._plan.partitions
        if len(partitions) and segment_distance(np.array([[x, y]]), partitions)[0] < r:
            return False
        for furn in self._plan.furniture:
            x0, y0, x1, y1 = furn.rect()
            if math.hypot(x - min(max(x, x0), x1), y - min(max(y, y0), y1)) < r:
                return False
        return all(math.hypot(x - ox, y - oy) >= r + orad for ox, oy, orad in
                   self._floor_obstacles)

    def sample_pose(self, rng: np.random.Generator) -> Pose:
        assert self._plan is not None, "call reset() first"
        steps = round(360 / self.cfg.rotate_step_deg)
        for _ in range(10000):
            x, y = rng.uniform((0, 0), self._plan.layout.size)
            if self.is_free(x, y):
                yaw = float(rng.integers(steps) * self.cfg.rotate_step_deg)
                return Pose(float(x), float(y), yaw)
        raise RuntimeError(f"scene {self._plan.scene_id} has no free floor for the agent")

    def teleport(self, pose: Pose) -> bool:
        if not self.is_free(pose.x, pose.y):
            return False
        self._pose = pose
        return True

    def step(self, action: Action) -> bool:
        nxt = apply_action(self._pose, Action(action), self.cfg.move_step,
                           self.cfg.rotate_step_deg)
        if (nxt.x, nxt.y) != (self._pose.x, self._pose.y) and not self.is_free(nxt.x, nxt.y):
            return False
        self._pose = nxt
        return True

    @property
    def pose(self) -> Pose:
        return self._pose

    def observe(self) -> Observation:
        assert self._plan is not None, "call reset() first"
        cfg, plan, pose = self.cfg, self._plan, self._pose
        size = cfg.image_size
        yaw, pitch = math.radians(pose.yaw), math.radians(cfg.camera_pitch_deg)
        eye = (pose.x, pose.y, cfg.camera_height)
        fwd = (math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), math.sin(pitch))
        view = pb.computeViewMatrix(eye, [e + f for e, f in zip(eye, fwd, strict=True)],
                                    (0, 0, 1))
        hidden = self._hide_unseen(pose) if self.cull and not cfg.shadows else []
        az = plan.light["azimuth"]
        _, _, rgba, zbuf, seg = pb.getCameraImage(
            size, size, view, self._proj, renderer=pb.ER_TINY_RENDERER,
            shadow=int(cfg.shadows), lightDirection=(math.cos(az), math.sin(az), 2.0),
            lightColor=plan.light["colour"], lightDistance=5.0,
            lightAmbientCoeff=plan.light["ambient"], lightDiffuseCoeff=plan.light["diffuse"],
            lightSpecularCoeff=plan.light["specular"], physicsClientId=self._cid)
        for uid, pos, orn in hidden:
            pb.resetBasePositionAndOrientation(uid, pos, orn, physicsClientId=self._cid)
        rgb = np.asarray(rgba, np.uint8).reshape(size, size, 4)[..., :3]
        if cfg.domain == "alt":
            lin = (rgb.astype(np.float32) / 255.0) @ plan.colour_matrix.T.astype(np.float32)
            rgb = (np.clip(lin, 0, 1) ** plan.gamma * 255 + 0.5).astype(np.uint8)
        seg = np.asarray(seg, np.int64).reshape(size, size)
        seg = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)  # drop link bits, if any
        inst = self._uid_instance[np.clip(seg + 1, 0, len(self._uid_instance) - 1)]
        boxes, cats, ids, areas = boxes_from_segmentation(inst, self._instance_category,
                                                          cfg.min_box_area)
        zbuf = np.asarray(zbuf, np.float64).reshape(size, size)  # OpenGL's [0, 1] z buffer
        depth = (FAR * NEAR / (FAR - (FAR - NEAR) * zbuf)).astype(np.float32)
        return Observation(np.ascontiguousarray(rgb), boxes, cats, ids, areas, depth)

    def _hide_unseen(self, pose: Pose) -> list[tuple[int, tuple, tuple]]:
        """Move objects wholly outside the view frustum out of the renderer's way.

        TinyRenderer rasterises every triangle, also those behind the camera, so this saves
        time; each object is bounded by a sphere (1.2 x its size, about its middle) tested
        against the four side planes, so no visible pixel can change (tested). Skipped when
        shadows are on, since an unseen object may cast a shadow into view.
        """
        cfg = self.cfg
        yaw, pitch = math.radians(pose.yaw), math.radians(cfg.camera_pitch_deg)
        fwd = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch),
                        math.sin(pitch)])
        right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
        up = np.cross(right, fwd)
        eye = np.array([pose.x, pose.y, cfg.camera_height])
        half = math.radians(cfg.fov_deg) / 2
        ch, sh = math.cos(half), math.sin(half)
        hidden = []
        for uid, pos, orn, ox, oy, oz, size in self._placed:
            rel = np.array([ox, oy, oz + size / 2]) - eye
            x, y, z = rel @ right, rel @ up, rel @ fwd
            radius = 1.2 * size
            if z < -radius or max(abs(x), abs(y)) * ch - z * sh > radius:
                pb.resetBasePositionAndOrientation(uid, (0, 0, -50), orn,
                                                   physicsClientId=self._cid)
                hidden.append((uid, pos, orn))
        return hidden

    def close(self) -> None:
        if getattr(self, "_cid", None) is not None:
            with contextlib.suppress(pb.error):
                pb.disconnect(physicsClientId=self._cid)
            self._cid = None


def _body_aabb(uid: int, cid: int) -> tuple[np.ndarray, np.ndarray]:
    """Union of the AABBs of a body's base and links."""
    boxes = [pb.getAABB(uid, link, physicsClientId=cid)
             for link in range(-1, pb.getNumJoints(uid, physicsClientId=cid))]
    lo = np.min([b[0] for b in boxes], axis=0)
    hi = np.max([b[1] for b in boxes], axis=0)
    return lo, hi
