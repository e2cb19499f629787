"""The object catalogue of the embedded simulator: categories, real sizes, how each is built.

Small objects are meshes shipped with pybullet_data (scaled to a plausible real size); furniture
is composed from primitives, one body per part, all parts sharing one instance id.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np
import pybullet_data

DATA = Path(pybullet_data.getDataPath())
HALF_PI = float(np.pi / 2)


@dataclass(frozen=True)
class MeshCategory:
    """A small object loaded from an OBJ (or a URDF for articulated toys)."""

    name: str
    file: str  # relative to pybullet_data
    size: float  # metres along the largest side
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)  # turns the mesh upright
    texture: str | None = None  # pybullet_data image, or "gen:<family>" for a generated one
    colours: tuple[tuple[float, float, float], ...] = ((1.0, 1.0, 1.0),)
    urdf: bool = False
    weight: float = 1.0  # relative frequency in scenes (articulated URDFs render slowly)
    stretch: tuple[float, float, float] = (1.0, 1.0, 1.0)  # mesh axes scaled before rpy
    marker: float = 0.0  # a dark cube this fraction of ``size`` on the side it faces (yaw 0)


@dataclass(frozen=True)
class Part:
    """One primitive of a piece of furniture, in the furniture's frame (metres)."""

    shape: str  # "box" or "cylinder"
    dims: tuple[float, ...]  # box: half extents; cylinder: (radius, length)
    pos: tuple[float, float, float]
    colour: int  # index into the furniture's colour pair


@dataclass(frozen=True)
class FurnitureCategory:
    """Furniture built from primitives; ``surfaces`` are heights small objects may rest on."""

    name: str
    footprint: tuple[float, float]  # (width along x, depth along y), metres
    height: float
    surfaces: tuple[float, ...] = ()
    against_wall: bool = True
    colours: tuple[tuple[float, float, float], ...] = field(default=((0.55, 0.35, 0.2),))


def _legs(w: float, d: float, h: float, t: float = 0.03) -> list[Part]:
    return [Part("box", (t, t, h / 2), (sx * (w / 2 - t), sy * (d / 2 - t), h / 2), 1)
            for sx in (-1, 1) for sy in (-1, 1)]


def furniture_parts(cat: FurnitureCategory, scale: np.ndarray) -> list[Part]:
    """The primitives of ``cat`` scaled by (sx, sy, sz)."""
    w, d = cat.footprint[0] * scale[0], cat.footprint[1] * scale[1]
    h = cat.height * scale[2]
    n = cat.name
    if n in ("table", "side_table"):
        top = 0.02
        return [Part("box", (w / 2, d / 2, top), (0, 0, h - top), 0), *_legs(w, d, h - 2 * top)]
    if n == "chair":
        seat = 0.45 * scale[2]
        return [Part("box", (w / 2, d / 2, 0.025), (0, 0, seat), 0), *_legs(w, d, seat),
                Part("box", (w / 2, 0.025, (h - seat) / 2), (0, d / 2 - 0.025, (h + seat) / 2), 0)]
    if n == "sofa":
        base = 0.42 * scale[2]
        return [Part("box", (w / 2, d / 2, base / 2), (0, 0, base / 2), 0),
                Part("box", (w / 2, 0.1, (h - base) / 2), (0, d / 2 - 0.1, (h + base) / 2), 0),
                Part("box", (0.1, d / 2, 0.12), (-w / 2 + 0.1, 0, base + 0.12), 1),
                Part("box", (0.1, d / 2, 0.12), (w / 2 - 0.1, 0, base + 0.12), 1)]
    if n == "bed":
        frame = 0.3 * scale[2]
        return [Part("box", (w / 2, d / 2, frame / 2), (0, 0, frame / 2), 0),
                Part("box", (w / 2 - 0.03, d / 2 - 0.03, 0.1), (0, 0, frame + 0.1), 1),
                Part("box", (w / 2, 0.04, h / 2), (0, d / 2 - 0.04, h / 2), 0)]
    if n == "cabinet":
        return [Part("box", (w / 2, d / 2, h / 2), (0, 0, h / 2), 0),
                Part("box", (0.01, 0.015, 0.08), (-0.06, -d / 2 - 0.015, h * 0.7), 1),
                Part("box", (0.01, 0.015, 0.08), (0.06, -d / 2 - 0.015, h * 0.7), 1)]
    if n == "shelf":
        t = 0.02
        parts = [Part("box", (t, d / 2, h / 2), (sx * (w / 2 - t), 0, h / 2), 0) for sx in (-1, 1)]
        parts.append(Part("box", (w / 2, t, h / 2), (0, d / 2 - t, h / 2), 0))
        for z in (0.05, *cat.surfaces):
            parts.append(Part("box", (w / 2, d / 2, t), (0, 0, z * scale[2] - t), 1))
        return parts
    if n == "lamp":
        return [Part("cylinder", (0.14 * scale[0], 0.03), (0, 0, 0.015), 1),
                Part("cylinder", (0.015, h - 0.25), (0, 0, (h - 0.25) / 2), 1),
                Part("cylinder", (0.2 * scale[0], 0.25), (0, 0, h - 0.125), 0)]
    raise ValueError(f"no parts defined for furniture '{n}'")


WOODS = ((0.55, 0.35, 0.2), (0.7, 0.5, 0.3), (0.35, 0.22, 0.12), (0.85, 0.8, 0.72))
FABRICS = ((0.3, 0.35, 0.55), (0.55, 0.2, 0.2), (0.3, 0.5, 0.35), (0.6, 0.55, 0.5))

FURNITURE: tuple[FurnitureCategory, ...] = (
    FurnitureCategory("table", (1.3, 0.8), 0.76, surfaces=(0.76,), against_wall=False,
                      colours=WOODS),
    FurnitureCategory("side_table", (0.5, 0.5), 0.55, surfaces=(0.55,), colours=WOODS),
    FurnitureCategory("shelf", (0.9, 0.35), 1.4, surfaces=(0.5, 0.95, 1.4), colours=WOODS),
    FurnitureCategory("chair", (0.45, 0.45), 0.9, against_wall=False, colours=WOODS),
    FurnitureCategory("sofa", (1.9, 0.85), 0.85, colours=FABRICS),
    FurnitureCategory("bed", (1.5, 2.0), 0.7, colours=FABRICS),
    FurnitureCategory("cabinet", (0.8, 0.45), 0.9, surfaces=(0.9,), colours=WOODS),
    FurnitureCategory("lamp", (0.4, 0.4), 1.6, colours=((0.95, 0.9, 0.75), (0.2, 0.2, 0.2))),
)

BRIGHT = ((0.9, 0.2, 0.2), (0.2, 0.5, 0.9), (0.95, 0.8, 0.2), (0.25, 0.7, 0.3), (0.8, 0.4, 0.8))

MESHES: tuple[MeshCategory, ...] = (
    MeshCategory("mug", "objects/mug.obj", 0.15, colours=BRIGHT),
    MeshCategory("duck", "duck.obj", 0.25, rpy=(HALF_PI, 0, 0), texture="duckCM.png"),
    MeshCategory("teddy", "teddy2_VHACD_CHs.obj", 0.4, rpy=(HALF_PI, 0, 0),
                 colours=((0.6, 0.4, 0.25), (0.9, 0.75, 0.55), (0.95, 0.6, 0.65))),
    MeshCategory("ball", "sphere_smooth.obj", 0.24, colours=BRIGHT),
    MeshCategory("globe", "textured_sphere_smooth.obj", 0.32, texture="gen:globe"),
    MeshCategory("torus", "torus/torus_textured.obj", 0.3, rpy=(HALF_PI, 0, 0), colours=BRIGHT),
    MeshCategory("rock", "stone.obj", 0.35, colours=((0.5, 0.5, 0.5), (0.45, 0.4, 0.35))),
    MeshCategory("bunny", "bunny.obj", 0.28, rpy=(HALF_PI, 0, 0),
                 colours=((0.9, 0.9, 0.9), (0.7, 0.6, 0.5))),
    MeshCategory("shape_sorter", "toys/shape_sorter.obj", 0.25, colours=BRIGHT),
    MeshCategory("lego", "lego/lego.obj", 0.16, rpy=(HALF_PI, 0, 0), colours=BRIGHT),
    MeshCategory("domino", "domino/domino.obj", 0.2, texture="domino/domino.jpg"),
    MeshCategory("brick", "jenga/jenga.obj", 0.25, texture="jenga/jenga.png"),
    MeshCategory("tray", "tray/tray_textured.obj", 0.45, texture="tray/tray.jpg"),
    MeshCategory("box", "cube.obj", 0.4, texture="gen:cardboard"),
    MeshCategory("robot", "r2d2.urdf", 0.6, urdf=True, weight=0.6),
    MeshCategory("robot_arm", "kuka_iiwa/model.urdf", 0.9, urdf=True, weight=0.3),
    MeshCategory("toy_car", "racecar/racecar.urdf", 0.45, urdf=True, weight=0.3),
)

CATEGORIES: tuple[str, ...] = tuple(c.name for c in FURNITURE) + tuple(c.name for c in MESHES)
TRANSFER_CATEGORIES = CATEGORIES  # the alt domain shares every category
TWIN_STRETCH = 1.8  # a twin is its mesh this much longer along one horizontal axis
TWIN_SIZES = (0.12, 0.3)  # metres, the range a pair's size is drawn from


@cache
def twin_categories(pairs: int) -> tuple[MeshCategory, ...]:
    """``pairs`` look-alike pairs from pybullet_data's procedural ``random_urdfs`` meshes.

    Each pair is one mesh and the same mesh stretched along its y axis: alike from the front
    and from afar, told apart from the side or up close. The meshes and sizes are a fixed
    draw, the same in every world.
    """
    rng = np.random.default_rng(1000003)
    meshes = rng.permutation(1000)[:pairs]
    out: list[MeshCategory] = []
    for idx in meshes.tolist():
        file, size = f"random_urdfs/{idx:03d}/{idx:03d}.obj", float(rng.uniform(*TWIN_SIZES))
        out += [MeshCategory(f"blob{idx:03d}", file, size),
                MeshCategory(f"blob{idx:03d}_long", file, size, stretch=(1.0, TWIN_STRETCH, 1.0))]
    return tuple(out)


EXTRA_SIZES = (0.12, 0.35)  # metres, the range an extra category's size is drawn from
MAX_EXTRA = 500  # random_urdfs holds 1000 meshes: the first 500 of the draw are twins' only


@cache
def extra_categories(count: int) -> tuple[MeshCategory, ...]:
    """``count`` categories of pybullet_data's procedural ``random_urdfs`` meshes beyond the
    task vocabulary (``sim.extra_categories``): the wider vocabulary of a mixed pretraining,
    as LVIS's classes were beside iTHOR's. Drawn from the second half of the twins' fixed
    permutation, so that no extra category is ever a twin's mesh; sizes a fixed draw too."""
    meshes = np.random.default_rng(1000003).permutation(1000)[MAX_EXTRA:MAX_EXTRA + count]
    rng = np.random.default_rng(2000003)
    return tuple(MeshCategory(f"urdf{idx:03d}", f"random_urdfs/{idx:03d}/{idx:03d}.obj",
                              float(rng.uniform(*EXTRA_SIZES)), colours=BRIGHT)
                 for idx in meshes.tolist())


MARKER = 0.25  # a marked twin's cube, as a fraction of its size: a few pixels from afar
MARKER_COLOUR = (0.05, 0.05, 0.05)


def detail_categories(pairs: int) -> tuple[MeshCategory, ...]:
    """``sim.detail_pairs`` look-alikes of the task vocabulary's own meshes: the first
    ``pairs`` OBJ categories, each again with a small dark cube on one side. The looks the
    detector knows, told apart only up close and from that side."""
    plain = [m for m in MESHES if not m.urdf]
    if pairs > len(plain):
        raise ValueError(f"sim.detail_pairs is at most {len(plain)}, the OBJ categories")
    return tuple(dataclasses.replace(m, name=f"{m.name}_marked", marker=MARKER)
                 for m in plain[:pairs])


def small_objects(twin_pairs: int, extra: int = 0, detail: int = 0
                  ) -> tuple[MeshCategory, ...]:
    """The small-object catalogue with ``sim.twin_pairs`` look-alike pairs,
    ``sim.extra_categories`` further categories and ``sim.detail_pairs`` marked twins added
    (in that order)."""
    return MESHES + twin_categories(twin_pairs) + extra_categories(extra) + \
        detail_categories(detail)


def category_names(twin_pairs: int, extra: int = 0, detail: int = 0) -> list[str]:
    """Every category a world can show, in label order (furniture first)."""
    return [c.name for c in FURNITURE] + [c.name for c in small_objects(twin_pairs, extra,
                                                                        detail)]


@cache
def obj_vertices(file: str) -> np.ndarray:
    """The (N, 3) vertices of an OBJ file under pybullet_data, read once per process."""
    return np.array([[float(t) for t in line.split()[1:4]]
                     for line in (DATA / file).read_text().splitlines() if line.startswith("v ")])


def obj_extent(file: str, rpy: tuple[float, float, float],
               stretch: tuple[float, float, float] = (1.0, 1.0, 1.0)
               ) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) corners of an OBJ's vertices, scaled by ``stretch`` then rotated by ``rpy``."""
    verts = rotate(obj_vertices(file) * np.asarray(stretch), rpy)
    return verts.min(0), verts.max(0)


def rotate(points: np.ndarray, rpy: tuple[float, float, float]) -> np.ndarray:
    """Rotate (N, 3) points by roll-pitch-yaw (fixed axes x, y, z), as pybullet's Euler."""
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return points @ (rz @ ry @ rx).T


UV_REPEATS = 2.0  # pattern repeats across an object's largest side


def uv_obj(file: str) -> str:
    """OBJ text of ``file`` (under pybullet_data) with one texture coordinate a vertex, so a
    look's pattern can be drawn on meshes that ship without any. The coordinates project the
    mesh along the oblique direction (0.7, -1, 0.7), to which no axis-aligned face is edge-on.
    """
    verts = obj_vertices(file)
    span = float(np.ptp(verts, axis=0).max()) or 1.0
    rel = (verts - verts.min(0)) / span * UV_REPEATS
    u, v = rel[:, 0] + 0.7 * rel[:, 1], rel[:, 2] + 0.7 * rel[:, 1]
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in verts]
    lines += [f"vt {a:.5f} {b:.5f}" for a, b in zip(u, v, strict=True)]
    for line in (DATA / file).read_text().splitlines():
        if line.startswith("f "):
            ids = [tok.split("/")[0] for tok in line.split()[1:]]
            lines.append("f " + " ".join(f"{i}/{i}" for i in ids))
    return "\n".join(lines) + "\n"
