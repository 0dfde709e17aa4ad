"""Procedural textures, made with numpy from a seed (same seed, same bytes).

All textures are tileable (the renderer wraps texture coordinates), RGB uint8, and built
from periodic value noise. Only elementwise numpy operations are used, so the result does
not depend on BLAS threads or CPU features.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


def _smooth(t: np.ndarray) -> np.ndarray:
    return t * t * (3.0 - 2.0 * t)


def tileable_noise(size: int, cells: int, rng: np.random.Generator) -> np.ndarray:
    """Periodic value noise in [0, 1], ``(size, size)``, with ``cells`` lattice cells per side."""
    cells = max(1, int(cells))
    grid = rng.random((cells, cells))
    coord = np.arange(size) * (cells / size)
    i0 = np.floor(coord).astype(int) % cells
    i1 = (i0 + 1) % cells
    f = _smooth(coord - np.floor(coord))
    rows0, rows1 = grid[i0], grid[i1]  # interpolate along the first axis
    col = rows0 * (1 - f)[:, None] + rows1 * f[:, None]
    return col[:, i0] * (1 - f)[None, :] + col[:, i1] * f[None, :]


def fbm(
    size: int, rng: np.random.Generator, base_cells: int = 4, octaves: int = 4, gain: float = 0.5
) -> np.ndarray:
    """Fractal sum of ``octaves`` noise layers, rescaled to [0, 1]."""
    total = np.zeros((size, size))
    amplitude, norm = 1.0, 0.0
    for k in range(octaves):
        total += amplitude * tileable_noise(size, base_cells * 2**k, rng)
        norm += amplitude
        amplitude *= gain
    total /= norm
    lo, hi = total.min(), total.max()
    return (total - lo) / (hi - lo + 1e-12)


def _to_uint8(rgb: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)


def _colour(c: Sequence[float]) -> np.ndarray:
    return np.asarray(c, dtype=float).reshape(1, 1, 3)


def surface(
    size: int,
    rng: np.random.Generator,
    colour: Sequence[float],
    *,
    blotch: float = 0.08,
    blotch_cells: int = 3,
    grain: float = 0.06,
    specks: float = 0.0,
    speck_colour: Sequence[float] = (1.0, 1.0, 1.0),
    streaks: float = 0.0,
    tint: Sequence[float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """A generic ground texture: base colour, large blotches, fine grain, sparse specks.

    Args:
        size: texture side in texels.
        colour: base RGB in [0, 1].
        blotch: relative brightness variation of the large-scale pattern.
        grain: per-texel brightness noise.
        specks: fraction of texels replaced by ``speck_colour`` (stones, aggregate).
        streaks: strength of lengthwise streaks (tyre polish on asphalt, furrows in soil),
            varying across the texture's v axis only.
        tint: how much the blotch pattern shifts the colour per channel.
    """
    big = fbm(size, rng, base_cells=blotch_cells, octaves=4) - 0.5
    fine = rng.random((size, size)) - 0.5
    shade = 1.0 + 2.0 * blotch * big + 2.0 * grain * fine
    if streaks:
        lines = tileable_noise(size, 24, rng)[:, :1]  # varies along rows only
        shade = shade + streaks * (lines - 0.5)
    rgb = _colour(colour) * shade[..., None] + _colour(tint) * big[..., None]
    if specks:
        mask = rng.random((size, size)) < specks
        speck = _colour(speck_colour) * (0.85 + 0.3 * rng.random((size, size)))[..., None]
        rgb = np.where(mask[..., None], speck, rgb)
    return _to_uint8(rgb)


def grass(size: int, rng: np.random.Generator, colour: Sequence[float]) -> np.ndarray:
    """Grass: green with patches of lighter and drier grass and darker blades."""
    patches = fbm(size, rng, base_cells=4, octaves=4)
    dry = np.clip((fbm(size, rng, base_cells=2, octaves=3) - 0.55) * 3.0, 0.0, 1.0)
    base = _colour(colour)
    dry_colour = _colour((0.55, 0.5, 0.3))
    rgb = base * (0.75 + 0.5 * patches)[..., None]
    rgb = rgb * (1 - 0.6 * dry[..., None]) + dry_colour * 0.6 * dry[..., None]
    blades = rng.random((size, size))
    rgb = rgb * (0.8 + 0.4 * blades)[..., None]
    return _to_uint8(rgb)


def palette(colours: Sequence[Sequence[float]], block: int = 4) -> tuple[np.ndarray, list]:
    """A small texture of solid colour blocks and the (u, v) at each block's centre.

    The renderer samples (u, v) with v = 0 at the bottom row of the image.
    """
    n = len(colours)
    side = int(np.ceil(np.sqrt(n)))
    size = side * block
    img = np.zeros((size, size, 3))
    uvs = []
    for k, c in enumerate(colours):
        r, q = divmod(k, side)
        img[r * block : (r + 1) * block, q * block : (q + 1) * block] = c
        uvs.append(((q + 0.5) * block / size, 1.0 - (r + 0.5) * block / size))
    return _to_uint8(img), uvs


def make_texture(
    kind: str, size: int, rng: np.random.Generator, options: Mapping[str, Any]
) -> np.ndarray:
    """A texture by kind name (``surface`` or ``grass``) with options from a scene spec."""
    opts = dict(options)
    colour = opts.pop("colour")
    if kind == "grass":
        return grass(size, rng, colour)
    if kind == "surface":
        return surface(size, rng, colour, **opts)
    raise ValueError(f"unknown texture kind {kind!r}")
