"""Room layouts generated from a seed: rectangles, L-shapes and two rooms joined by a door.

A layout is a boolean grid of free floor cells; walls are the boundary edges of that grid,
merged into segments. The same segments serve rendering (textured OBJ quads with UVs in
metres, so textures tile) and agent collisions (circle-versus-segment distance).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

CELL = 0.25  # metres per grid cell
WALL_HEIGHT = 2.6  # metres


@dataclass
class Layout:
    """A room: free cells on a grid whose cell (0, 0) starts at the world origin."""

    free: np.ndarray  # (nx, ny) bool
    kind: str

    @property
    def size(self) -> tuple[float, float]:
        return self.free.shape[0] * CELL, self.free.shape[1] * CELL

    @cached_property
    def segments(self) -> np.ndarray:
        """Wall segments (S, 2, 2) in metres along the boundary of the free cells."""
        free = np.pad(self.free, 1)  # a ring of walls around everything
        segs: list[tuple[float, float, float, float]] = []
        nx, ny = free.shape
        # Edges between x-neighbours (vertical walls), merged along y.
        for i in range(1, nx):
            diff = free[i - 1].astype(int) - free[i].astype(int)  # +1: free on the -x side
            for sign in (1, -1):
                run = np.flatnonzero(diff == sign)
                for start, stop in _runs(run):
                    x = (i - 1) * CELL
                    y0, y1 = (start - 1) * CELL, (stop - 1) * CELL
                    segs.append((x, y0, x, y1) if sign == 1 else (x, y1, x, y0))
        for j in range(1, ny):
            diff = free[:, j - 1].astype(int) - free[:, j].astype(int)  # +1: free on -y side
            for sign in (1, -1):
                run = np.flatnonzero(diff == sign)
                for start, stop in _runs(run):
                    y = (j - 1) * CELL
                    x0, x1 = (start - 1) * CELL, (stop - 1) * CELL
                    segs.append((x1, y, x0, y) if sign == 1 else (x0, y, x1, y))
        return np.array(segs, np.float64).reshape(-1, 2, 2)

    def is_free_cell(self, x: float, y: float) -> bool:
        i, j = int(np.floor(x / CELL)), int(np.floor(y / CELL))
        nx, ny = self.free.shape
        return 0 <= i < nx and 0 <= j < ny and bool(self.free[i, j])


def _runs(indices: np.ndarray) -> list[tuple[int, int]]:
    """Consecutive runs in sorted ``indices`` as (first, last + 1)."""
    if len(indices) == 0:
        return []
    breaks = np.flatnonzero(np.diff(indices) > 1)
    starts = np.concatenate([[indices[0]], indices[breaks + 1]])
    ends = np.concatenate([indices[breaks], [indices[-1]]]) + 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def segment_distance(points: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Distance from each of (P, 2) points to the nearest of (S, 2, 2) segments."""
    a, b = segs[:, 0], segs[:, 1]
    ab = b - a
    t = np.einsum("psk,sk->ps", points[:, None, :] - a[None], ab) / np.maximum(
        (ab * ab).sum(-1), 1e-12
    )
    t = np.clip(t, 0.0, 1.0)
    nearest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - nearest, axis=-1).min(axis=1)


def _cells(metres: float) -> int:
    return round(metres / CELL)


def generate_layout(rng: np.random.Generator) -> Layout:
    """A random layout: 4-8 m rectangles, L-shapes, or two rooms connected by a door."""
    kind = rng.choice(["rect", "L", "two_rooms"], p=[0.4, 0.3, 0.3])
    dim = lambda lo, hi: _cells(rng.choice(np.arange(lo, hi + 1e-9, 0.5)))  # noqa: E731
    if kind == "rect":
        free = np.ones((dim(4, 8), dim(4, 8)), bool)
    elif kind == "L":
        w, h = dim(5, 8), dim(5, 8)
        free = np.ones((w, h), bool)
        cw, ch = dim(2, w * CELL / 2), dim(2, h * CELL / 2)
        corner = rng.integers(4)
        xs = slice(0, cw) if corner % 2 == 0 else slice(w - cw, w)
        ys = slice(0, ch) if corner < 2 else slice(h - ch, h)
        free[xs, ys] = False
    else:
        w1, w2, h = dim(3, 5), dim(3, 5), dim(4, 7)
        h2 = dim(3, h * CELL)
        free = np.zeros((w1 + 1 + w2, h), bool)
        free[:w1, :] = True
        off = int(rng.integers(0, h - h2 + 1))
        free[w1 + 1 :, off : off + h2] = True
        door = _cells(1.0)
        lo, hi = off, off + h2 - door
        d = int(rng.integers(lo, hi + 1))
        free[w1, d : d + door] = True
    return Layout(free=free, kind=str(kind))


def wall_obj(segs: np.ndarray, tile: float, height: float = WALL_HEIGHT) -> str:
    """OBJ text of two-sided vertical quads ``height`` tall for ``segs`` with UVs in units of
    ``tile`` metres."""
    lines, faces = [], []
    for k, ((x0, y0), (x1, y1)) in enumerate(segs):
        length = float(np.hypot(x1 - x0, y1 - y0))
        for x, y, z in ((x0, y0, 0), (x1, y1, 0), (x1, y1, height), (x0, y0, height)):
            lines.append(f"v {x:.4f} {y:.4f} {z:.4f}")
        for u, v in ((0, 0), (length / tile, 0), (length / tile, height / tile),
                     (0, height / tile)):
            lines.append(f"vt {u:.4f} {v:.4f}")
        b = 4 * k + 1
        faces += [f"f {b}/{b} {b + 1}/{b + 1} {b + 2}/{b + 2}",
                  f"f {b}/{b} {b + 2}/{b + 2} {b + 3}/{b + 3}",
                  f"f {b}/{b} {b + 2}/{b + 2} {b + 1}/{b + 1}",
                  f"f {b}/{b} {b + 3}/{b + 3} {b + 2}/{b + 2}"]
    return "\n".join(lines + faces) + "\n"


def plane_obj(size: tuple[float, float], z: float, tile: float) -> str:
    """OBJ text of a two-sided horizontal rectangle [0, w] x [0, h] at height ``z``."""
    w, h = size
    verts = [(0, 0), (w, 0), (w, h), (0, h)]
    lines = [f"v {x:.4f} {y:.4f} {z:.4f}" for x, y in verts]
    lines += [f"vt {x / tile:.4f} {y / tile:.4f}" for x, y in verts]
    lines += ["f 1/1 2/2 3/3", "f 1/1 3/3 4/4", "f 1/1 3/3 2/2", "f 1/1 4/4 3/3"]
    return "\n".join(lines) + "\n"
