"""The AgBot's world: a crop field with rows along +x, the robot between two rows.

Rows stand at y = +-spacing/2, +-3 spacing/2, ... (``rows_each_side`` on each side), so the
row centre line the robot follows is y = 0. Plants are procedural meshes: a tapering stalk
and leaves as curved, double-sided ribbons, with per-plant random height, lean, leaf count,
leaf angles and shades from the field's ``texture_seed``.

Plant kinds:
    corn     long narrow leaves arching out and drooping, alternating on two sides;
             the adult stage carries a tassel.
    tobacco  broad oval leaves in a spiral (137.5 deg), held nearly flat; the late
             stage carries a cluster of pink flowers.

The plants repeat every ``period`` metres along x (the scene's ``render.x_period``), so the
field needs to be only ``period`` plus the viewing distance long. Stalks and leaves are
separate bodies (tests look for stalk bases along the rows).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from explorer.scene._meshes import MeshBuilder
from explorer.scene._textures import make_texture, palette


def row_positions(world: Mapping[str, Any]) -> np.ndarray:
    """y of each row (metres), right to left."""
    spacing = float(world["rows"]["spacing"])
    n = int(world["rows"]["each_side"])
    half = (np.arange(n) + 0.5) * spacing
    return np.concatenate([-half[::-1], half])


def _bezier(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - s) ** 2 * p0 + 2 * (1 - s) * s * p1 + s**2 * p2


def _leaf(
    mesh: MeshBuilder,
    base: np.ndarray,
    azimuth: float,
    length: float,
    width: float,
    elevation: float,
    droop: float,
    shape: str,
    uv,
    segments: int,
) -> None:
    """One leaf: a ribbon from ``base`` along ``azimuth``, rising at ``elevation`` (rad)."""
    h = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    p1 = base + 0.5 * length * (math.cos(elevation) * h + math.sin(elevation) * up)
    p2 = base + length * (0.85 * h + (0.55 * math.sin(elevation) - droop) * up)
    spine = _bezier(base, p1, p2, segments + 1)
    s = np.linspace(0.0, 1.0, segments + 1)
    if shape == "oval":
        widths = width * np.sqrt(np.clip(np.sin(math.pi * np.clip(s * 1.05, 0, 1)), 0, 1))
        widths[0] = 0.15 * width
    else:  # long and narrow, widest a third of the way out
        widths = width * np.clip(np.sin(math.pi * s) ** 0.5 * (1.15 - 0.6 * s), 0, None)
        widths[0] = 0.35 * width
    side = np.array([-math.sin(azimuth), math.cos(azimuth), 0.0])
    # leaves cup slightly: tilt the side vector up a little so the ribbon is not flat
    side = side + 0.15 * up
    side /= np.linalg.norm(side)
    mesh.strip(spine, widths, side, uv, double_sided=True)


def _plant(
    stalks: MeshBuilder,
    leaves: MeshBuilder,
    x: float,
    y: float,
    plant: Mapping[str, Any],
    rng: np.random.Generator,
    uv: Mapping[str, Any],
    detail: int,
) -> None:
    kind = plant["kind"]
    height = rng.uniform(*plant["height"])
    radius = float(plant["stalk_radius"]) * rng.uniform(0.85, 1.15)
    n_leaves = int(rng.integers(plant["leaves"][0], plant["leaves"][1] + 1))
    lean = rng.normal(0.0, float(plant.get("lean", 0.03)), size=2)
    top = np.array([x + lean[0] * height, y + lean[1] * height, height])
    base = np.array([x, y, 0.0])
    sides = 6 if detail else 4
    stalks.frustum(
        base, height, radius, radius * 0.45, uv["stalk"], sides=sides, phase=rng.uniform(0, 1)
    )
    if kind == "corn":
        azimuth0 = rng.uniform(0, 2 * math.pi)
        for k in range(n_leaves):
            t = (k + 1) / (n_leaves + 1)
            at = base + (top - base) * (0.08 + 0.85 * t)
            azimuth = azimuth0 + math.pi * k + rng.normal(0, 0.35)
            grow = math.sin(math.pi * (0.25 + 0.6 * t))  # middle leaves are the longest
            length = float(plant["leaf_length"]) * grow * rng.uniform(0.85, 1.15)
            width = float(plant["leaf_width"]) * rng.uniform(0.85, 1.15)
            elevation = math.radians(rng.uniform(*plant.get("leaf_elevation_deg", (35, 65))))
            droop = float(plant.get("droop", 0.3)) * length * rng.uniform(0.6, 1.2)
            shade = uv["leaf"][int(rng.integers(len(uv["leaf"])))]
            _leaf(
                leaves,
                at,
                azimuth,
                length,
                width,
                elevation,
                droop,
                "narrow",
                shade,
                segments=4 if detail else 1,
            )
        if plant.get("tassel"):
            for _ in range(5):
                _leaf(
                    stalks,
                    top - np.array([0, 0, 0.05]),
                    rng.uniform(0, 2 * math.pi),
                    0.3,
                    0.008,
                    math.radians(70),
                    0.02,
                    "narrow",
                    uv["tassel"],
                    segments=2,
                )
    else:  # tobacco
        azimuth0 = rng.uniform(0, 2 * math.pi)
        for k in range(n_leaves):
            t = k / max(1, n_leaves - 1)
            at = base + (top - base) * (0.05 + 0.85 * t)
            azimuth = azimuth0 + math.radians(137.5) * k + rng.normal(0, 0.15)
            length = float(plant["leaf_length"]) * (1.0 - 0.55 * t) * rng.uniform(0.85, 1.15)
            width = float(plant["leaf_width"]) * (1.0 - 0.45 * t) * rng.uniform(0.85, 1.15)
            elevation = math.radians(rng.uniform(*plant.get("leaf_elevation_deg", (10, 35))))
            droop = float(plant.get("droop", 0.2)) * length * rng.uniform(0.6, 1.2)
            shade = uv["leaf"][int(rng.integers(len(uv["leaf"])))]
            _leaf(
                leaves,
                at,
                azimuth,
                length,
                width,
                elevation,
                droop,
                "oval",
                shade,
                segments=3 if detail else 1,
            )
        if plant.get("flowers"):
            for _ in range(6):
                a = rng.uniform(0, 2 * math.pi)
                r = rng.uniform(0.02, 0.08)
                c = top + np.array([r * math.cos(a), r * math.sin(a), rng.uniform(0.0, 0.1)])
                stalks.frustum(c, 0.06, 0.018, 0.0, uv["flower"], sides=5)


def build_field(client: int, world: Mapping[str, Any], folder: Path) -> dict[str, Any]:
    """Create the field's bodies in pybullet ``client``; returns body ids and geometry."""
    import cv2
    import pybullet as p

    rng = np.random.default_rng(int(world.get("texture_seed", 0)))
    x0, x1 = (float(v) for v in world["length"])
    period = float(world["period"])
    plant = world["plant"]
    rows = row_positions(world)

    # plants: palette of shades
    greens = [tuple(c) for c in plant["leaf_colours"]]
    colours = greens + [tuple(plant["stalk_colour"]), (0.85, 0.75, 0.45), (0.9, 0.55, 0.65)]
    img, uvs = palette(colours)
    uv = {
        "leaf": uvs[: len(greens)],
        "stalk": uvs[len(greens)],
        "tassel": uvs[len(greens) + 1],
        "flower": uvs[len(greens) + 2],
    }
    path = folder / "plants.png"
    cv2.imwrite(str(path), img[:, :, ::-1])
    tex = p.loadTexture(str(path), physicsClientId=client)

    spacing = float(plant["spacing"])
    n_per_period = max(1, round(period / spacing))
    spacing = period / n_per_period
    detail_until = float(world.get("detail_until", x1))
    stalk_bodies, leaf_bodies, positions = [], [], []
    for y_row in sorted(rows, key=abs):  # near rows first: later, hidden pixels skip shading
        # one period of plants, then copies: the field is periodic along x
        offsets = rng.uniform(-0.25, 0.25, n_per_period) * spacing * float(plant.get("jitter", 0.3))
        lateral = rng.normal(0.0, float(plant.get("row_jitter", 0.015)), n_per_period)
        seeds = rng.integers(0, 2**31, n_per_period)
        missing = rng.random(n_per_period) < float(plant.get("missing", 0.0))
        stalks, leaves = MeshBuilder(), MeshBuilder()
        cache: dict[tuple[int, int], tuple[MeshBuilder, MeshBuilder]] = {}
        for k in range(math.floor(x0 / period), math.ceil(x1 / period) + 1):
            for j in range(n_per_period):
                x = k * period + (j + 0.5) * spacing + offsets[j]
                if not x0 <= x <= x1 or missing[j]:
                    continue
                detail = int(x <= detail_until and abs(y_row) < 1.2)
                if (j, detail) not in cache:  # each plant is built once per detail level
                    parts = (MeshBuilder(), MeshBuilder())
                    _plant(
                        *parts,
                        x - k * period,
                        y_row + lateral[j],
                        plant,
                        np.random.default_rng(int(seeds[j])),
                        uv,
                        detail,
                    )
                    cache[(j, detail)] = parts
                part_stalk, part_leaves = cache[(j, detail)]
                stalks.extend(part_stalk, (k * period, 0.0, 0.0))
                leaves.extend(part_leaves, (k * period, 0.0, 0.0))
                positions.append((x, y_row + lateral[j]))
        stalk_bodies += stalks.bodies(client, tex)
        leaf_bodies += leaves.bodies(client, tex)
    bodies: dict[str, list[int]] = {
        "stalk": stalk_bodies,
        "leaf": leaf_bodies,
        "plant": stalk_bodies + leaf_bodies,
    }

    # soil, created last: TinyRenderer draws in creation order, and the plants in front
    # then hide most of it from the (costly) shading of the depth test survivors
    soil = MeshBuilder()
    width = float(world["soil"]["width"])
    step = float(world.get("segment_m", 4.0))
    xs = np.linspace(x0, x1, max(1, math.ceil((x1 - x0) / step)) + 1)
    ys = np.linspace(-width / 2, width / 2, max(1, math.ceil(width / step)) + 1)
    quads = []
    for i in range(len(xs) - 1):
        for j in range(len(ys) - 1):
            quads.append(
                [
                    (xs[i], ys[j], 0.0),
                    (xs[i + 1], ys[j], 0.0),
                    (xs[i + 1], ys[j + 1], 0.0),
                    (xs[i], ys[j + 1], 0.0),
                ]
            )
    quads = np.asarray(quads)
    soil.quads(quads, quads[..., :2] / float(world["soil"]["tile_m"]))
    spec = dict(world["soil"]["texture"])
    kind = spec.pop("kind", "surface")
    size = int(spec.pop("size", 512))
    path = folder / "soil.png"
    cv2.imwrite(str(path), make_texture(kind, size, rng, spec)[:, :, ::-1])
    bodies["soil"] = soil.bodies(client, p.loadTexture(str(path), physicsClientId=client))

    return {"bodies": bodies, "rows": rows.tolist(), "plants": positions}
