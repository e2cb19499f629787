"""Procedural, tileable surface textures (wood, tile, carpet, wallpaper, concrete, ...).

Each texture is a pure function of (family, seed, domain), so every process that asks for it
gets the same pixels; files are written atomically so concurrent workers never read a
half-written PNG.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path

import numpy as np
from PIL import Image

from interactron import atomic
from interactron.sim.bullet.looks import Look

SIZE = 64  # texels per side; one texture tile spans TILE_METRES on a surface

DEFAULT_FAMILIES = {
    "floor": ("wood", "tile", "carpet", "parquet"),
    "wall": ("wallpaper", "plaster", "stripes", "concrete"),
    "ceiling": ("plaster", "concrete"),
}
ALT_FAMILIES = {
    "floor": ("marble", "stone", "checker"),
    "wall": ("brick", "noise", "checker"),
    "ceiling": ("noise", "stone"),
}


def _smooth_noise(rng: np.random.Generator, cells: int) -> np.ndarray:
    """Tileable value noise in [0, 1] at SIZE x SIZE, ``cells`` lattice cells per side."""
    lattice = rng.random((cells, cells))
    t = np.arange(SIZE) * cells / SIZE
    i0 = np.floor(t).astype(int)
    f = t - i0
    f = f * f * (3 - 2 * f)
    i1 = (i0 + 1) % cells
    rows = lattice[i0][:, i0] * (1 - f)[None, :] + lattice[i0][:, i1] * f[None, :]
    rows2 = lattice[i1][:, i0] * (1 - f)[None, :] + lattice[i1][:, i1] * f[None, :]
    return rows * (1 - f)[:, None] + rows2 * f[:, None]


def _fractal(rng: np.random.Generator) -> np.ndarray:
    out = sum(_smooth_noise(rng, c) / (k + 1) for k, c in enumerate((4, 8, 16, 32)))
    return (out - out.min()) / (np.ptp(out) + 1e-9)


def _colour(rng: np.random.Generator, domain: str) -> np.ndarray:
    if domain == "alt":  # cooler, more saturated palette
        base = rng.uniform([0.1, 0.2, 0.35], [0.6, 0.8, 0.95])
    else:  # warm, muted indoor palette
        base = rng.uniform([0.45, 0.35, 0.25], [0.95, 0.85, 0.7])
    return base


def make_texture(family: str, seed: int, domain: str = "default",
                 colours: tuple[tuple[float, float, float], ...] | None = None) -> np.ndarray:
    """A SIZE x SIZE x 3 uint8 tileable texture of ``family``; ``colours`` (two RGB triples)
    replace the domain's palette, as a local-world look does."""
    rng = np.random.default_rng([seed, hash_family(family)])
    yy, xx = np.mgrid[0:SIZE, 0:SIZE] / SIZE
    c1, c2 = _colour(rng, domain), _colour(rng, domain)
    if colours is not None:
        c1, c2 = (np.array(c) for c in colours)
    n = _fractal(rng)
    if family == "wood":
        grain = 0.5 + 0.5 * np.sin(2 * np.pi * (yy * 8 + 1.5 * n))
        plank = (np.floor(xx * 4) % 2)[..., None]
        mix = (0.6 + 0.4 * grain)[..., None] * (0.85 + 0.15 * plank)
        img = c1 * 0.6 * mix + 0.05
    elif family == "parquet":
        block = ((np.floor(xx * 4) + np.floor(yy * 4)) % 2).astype(bool)
        stripes = np.where(block, np.sin(2 * np.pi * xx * 16), np.sin(2 * np.pi * yy * 16))
        img = c1[None, None] * (0.55 + 0.15 * stripes[..., None] + 0.2 * n[..., None])
    elif family == "tile":
        grout = ((xx * 4) % 1 < 0.06) | ((yy * 4) % 1 < 0.06)
        img = np.where(grout[..., None], 0.85, c1 * (0.85 + 0.15 * n[..., None]))
    elif family == "carpet":
        fine = rng.random((SIZE, SIZE))
        img = c1 * (0.55 + 0.25 * n[..., None] + 0.2 * fine[..., None])
    elif family == "wallpaper":
        motif = np.sin(2 * np.pi * xx * 4) * np.sin(2 * np.pi * yy * 4) > 0.5
        img = np.where(motif[..., None], c2 * 0.9, c1) * (0.92 + 0.08 * n[..., None])
    elif family == "stripes":
        band = (np.floor(xx * 6) % 2).astype(bool)
        img = np.where(band[..., None], c1, c2) * (0.95 + 0.05 * n[..., None])
    elif family == "plaster":
        img = np.full((SIZE, SIZE, 3), 0.8) * (0.9 + 0.1 * n[..., None]) * (0.8 + 0.2 * c1)
    elif family == "concrete":
        grey = 0.45 + 0.3 * n + 0.1 * rng.random((SIZE, SIZE))
        img = np.repeat(grey[..., None], 3, axis=2)
    elif family == "marble":
        vein = np.abs(np.sin(2 * np.pi * (xx * 2 + yy + 3 * n)))
        img = c1 * (0.6 + 0.4 * vein[..., None])
    elif family == "stone":
        img = c1 * (0.3 + 0.7 * (n[..., None] ** 2))
    elif family == "brick":
        row = np.floor(yy * 8)
        shift = (row % 2) * 0.125
        mortar = ((yy * 8) % 1 < 0.12) | (((xx + shift) * 4) % 1 < 0.06)
        img = np.where(mortar[..., None], 0.75, c1 * (0.7 + 0.3 * n[..., None]))
    elif family == "noise":
        img = c1 * 0.5 + c2 * 0.5 * rng.random((SIZE, SIZE))[..., None]
    elif family == "globe":  # oceans and continents
        land = _fractal(rng) > 0.55
        img = np.where(land[..., None], (0.3, 0.6, 0.25), (0.15, 0.3, 0.75))
        img = img * (0.85 + 0.15 * n[..., None])
    elif family == "cardboard":
        tape = np.abs(xx - 0.5) < 0.08
        img = np.where(tape[..., None], (0.8, 0.75, 0.6), (0.6, 0.45, 0.28))
        img = img * (0.9 + 0.1 * n[..., None])
    elif family == "checker":
        check = ((np.floor(xx * 4) + np.floor(yy * 4)) % 2).astype(bool)
        img = np.where(check[..., None], c1, c2)
    else:
        raise ValueError(f"unknown texture family '{family}'")
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def hash_family(family: str) -> int:
    """A stable (process-independent) integer for a family name."""
    return int.from_bytes(family.encode()[:8].ljust(8, b"\0"), "little")


def texture_file(cache: Path, family: str, seed: int, domain: str) -> Path:
    """Path of the PNG for (family, seed, domain), generating it once if missing."""
    return _png(cache / f"tex_{domain}_{family}_{seed}.png",
                lambda: make_texture(family, seed, domain))


def look_file(cache: Path, look: Look) -> Path:
    """Path of the PNG of a local-world look, generating it once if missing."""
    return _png(cache / f"look_{look.pattern}_{look.seed}.png",
                lambda: make_texture(look.pattern, look.seed, colours=look.colours))


def _png(path: Path, pixels: Callable[[], np.ndarray]) -> Path:
    if not path.exists():
        buf = io.BytesIO()
        Image.fromarray(pixels()).save(buf, format="PNG")
        atomic.write_bytes(path, buf.getvalue())
    return path
