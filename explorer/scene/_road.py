"""The GEM e2's world: a straight road along +x with its ego lane centred on y = 0.

Lanes are listed from right (negative y) to left; ``ego_lane`` is the index of the lane
the vehicle drives in. Lane boundaries carry 0.2 m markings: solid white at the two road
edges, dashed white between lanes, solid yellow on the ``centre_line`` boundary (the
divider between the two directions of a 4- or 6-lane road). Beyond the edges: shoulders,
then grass with a few roadside objects (trees, delineator posts, signs, far buildings).

The ground is cut into strips that do not overlap (markings are not drawn on top of the
asphalt), so nothing z-fights. Texture coordinates follow world metres, so the tileable
textures continue seamlessly across strips.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from explorer.scene._meshes import MeshBuilder
from explorer.scene._textures import make_texture, palette


def lane_boundaries(world: Mapping[str, Any]) -> np.ndarray:
    """y of each lane boundary (marking centre), right to left; the ego lane is centred."""
    widths = np.asarray(world["lanes"], dtype=float)
    ego = int(world["ego_lane"])
    edges = np.concatenate([[0.0], np.cumsum(widths)])
    return edges - (edges[ego] + widths[ego] / 2.0)


def marking_kinds(world: Mapping[str, Any]) -> list[str]:
    """Per boundary: ``"edge"`` (solid white), ``"dashed"`` (white) or ``"centre"`` (yellow)."""
    n = len(world["lanes"]) + 1
    centre = world.get("centre_line")
    kinds = []
    for k in range(n):
        if k in (0, n - 1):
            kinds.append("edge")
        elif centre is not None and k == int(centre):
            kinds.append("centre")
        else:
            kinds.append("dashed")
    return kinds


def _ground_quads(x_edges: np.ndarray, y0: float, y1: float) -> np.ndarray:
    """Quads ``(n, 4, 3)`` covering [x_k, x_k+1] x [y0, y1] at z = 0."""
    xa, xb = x_edges[:-1], x_edges[1:]
    z = np.zeros_like(xa)
    return np.stack(
        [
            np.stack([xa, np.full_like(xa, y0), z], 1),
            np.stack([xb, np.full_like(xa, y0), z], 1),
            np.stack([xb, np.full_like(xa, y1), z], 1),
            np.stack([xa, np.full_like(xa, y1), z], 1),
        ],
        axis=1,
    )


def _world_uv(quads: np.ndarray, metres_per_tile: float) -> np.ndarray:
    return quads[..., :2] / metres_per_tile


def _segments(x0: float, x1: float, step: float) -> np.ndarray:
    n = max(1, math.ceil((x1 - x0) / step))
    return np.linspace(x0, x1, n + 1)


def build_road(client: int, world: Mapping[str, Any], folder: Path) -> dict[str, Any]:
    """Create the road's bodies in pybullet ``client``; returns body ids and geometry."""
    import cv2
    import pybullet as p

    rng = np.random.default_rng(int(world.get("texture_seed", 0)))
    x0, x1 = (float(v) for v in world["length"])
    step = float(world.get("segment_m", 8.0))
    mark = world["marking"]
    mw = float(mark["width"])
    bounds = lane_boundaries(world)
    kinds = marking_kinds(world)

    def texture(name: str, section: Mapping[str, Any]) -> int:
        spec = dict(section["texture"])
        kind = spec.pop("kind", "surface")
        size = int(spec.pop("size", 512))
        img = make_texture(kind, size, rng, spec)
        path = folder / f"{name}.png"
        cv2.imwrite(str(path), img[:, :, ::-1])
        return p.loadTexture(str(path), physicsClientId=client)

    materials = {
        "asphalt": MeshBuilder(),
        "shoulder": MeshBuilder(),
        "grass": MeshBuilder(),
        "white": MeshBuilder(),
        "yellow": MeshBuilder(),
    }
    tile = {
        "asphalt": float(world["asphalt"]["tile_m"]),
        "shoulder": float(world["shoulder"]["tile_m"]),
        "grass": float(world["grass"]["tile_m"]),
        "white": 0.64,
        "yellow": 0.64,
    }  # paint: a 64-texel worn texture per 0.64 m
    xs = _segments(x0, x1, step)

    def strip(material: str, y0: float, y1: float, x_edges: np.ndarray = xs) -> None:
        quads = _ground_quads(x_edges, y0, y1)
        materials[material].quads(quads, _world_uv(quads, tile[material]))

    # markings and the asphalt between them
    for k, (y, kind) in enumerate(zip(bounds, kinds)):
        lo, hi = y - mw / 2, y + mw / 2
        if kind == "dashed":
            period = float(mark["dash"]) + float(mark["gap"])
            phase = float(mark.get("phase", 0.0))
            first = math.floor((x0 - phase) / period)
            dash_edges, gap_edges = [], []
            for j in range(first, math.ceil((x1 - phase) / period) + 1):
                a = phase + j * period
                b = a + float(mark["dash"])
                c = a + period
                if b > x0 and a < x1:
                    dash_edges.append((max(a, x0), min(b, x1)))
                if c > x0 and b < x1:
                    gap_edges.append((max(b, x0), min(c, x1)))
            for a, b in dash_edges:
                strip("white", lo, hi, np.array([a, b]))
            for a, b in gap_edges:
                strip("asphalt", lo, hi, np.array([a, b]))
        else:
            strip("yellow" if kind == "centre" else "white", lo, hi)
        if k + 1 < len(bounds):
            strip("asphalt", hi, bounds[k + 1] - mw / 2)
    shoulder = float(world["shoulder"]["width"])
    grass_w = float(world["grass"]["width"])
    right, left = bounds[0] - mw / 2, bounds[-1] + mw / 2
    strip("shoulder", right - shoulder, right)
    strip("shoulder", left, left + shoulder)
    grass_xs = _segments(x0, x1, 4 * step)
    strip("grass", right - shoulder - grass_w, right - shoulder, grass_xs)
    strip("grass", left + shoulder, left + shoulder + grass_w, grass_xs)

    bodies: dict[str, list[int]] = {}
    for name in ("asphalt", "shoulder", "grass"):
        bodies[name] = materials[name].bodies(client, texture(name, world[name]))
    # paint: a light, slightly worn texture
    white_tex = texture(
        "white",
        {
            "texture": {
                "kind": "surface",
                "colour": mark["white"],
                "size": 64,
                "grain": 0.05,
                "blotch": 0.05,
            }
        },
    )
    yellow_tex = texture(
        "yellow",
        {
            "texture": {
                "kind": "surface",
                "colour": mark["yellow"],
                "size": 64,
                "grain": 0.05,
                "blotch": 0.05,
            }
        },
    )
    bodies["white"] = materials["white"].bodies(client, white_tex)
    bodies["yellow"] = materials["yellow"].bodies(client, yellow_tex)
    bodies["marking"] = bodies["white"] + bodies["yellow"]
    bodies["objects"] = _objects(
        client, world, rng, folder, right - shoulder, left + shoulder, x0, x1
    )
    return {
        "bodies": bodies,
        "lane_boundaries": bounds.tolist(),
        "marking_kinds": kinds,
        "marking_width": mw,
    }


def _objects(
    client: int,
    world: Mapping[str, Any],
    rng: np.random.Generator,
    folder: Path,
    y_right: float,
    y_left: float,
    x0: float,
    x1: float,
) -> list[int]:
    """Trees, delineator posts, signs and far buildings; one body, palette-coloured."""
    import cv2
    import pybullet as p

    spec = world.get("objects", {})
    colours = {
        "trunk": (0.35, 0.25, 0.15),
        "leaves": (0.16, 0.33, 0.12),
        "leaves2": (0.22, 0.4, 0.16),
        "post": (0.92, 0.92, 0.9),
        "reflector": (0.95, 0.5, 0.1),
        "sign": (0.1, 0.4, 0.2),
        "metal": (0.55, 0.55, 0.58),
        "wall": (0.72, 0.66, 0.56),
        "wall2": (0.6, 0.6, 0.62),
        "roof": (0.45, 0.2, 0.15),
    }
    img, uvs = palette(list(colours.values()))
    uv = dict(zip(colours, uvs))
    path = folder / "objects.png"
    cv2.imwrite(str(path), img[:, :, ::-1])
    tex = p.loadTexture(str(path), physicsClientId=client)
    mesh = MeshBuilder()
    # trees on the grass, both sides
    for _ in range(int(spec.get("trees", 0))):
        side = rng.choice([-1.0, 1.0])
        offset = rng.uniform(*spec.get("tree_offset", (6.0, 35.0)))
        y = (y_left + offset) if side > 0 else (y_right - offset)
        x = rng.uniform(x0, x1)
        h = rng.uniform(4.0, 9.0)
        r = rng.uniform(1.2, 2.5)
        mesh.frustum((x, y, 0.0), 0.35 * h, 0.18, 0.14, uv["trunk"], sides=6)
        crown = uv["leaves"] if rng.random() < 0.5 else uv["leaves2"]
        mesh.frustum((x, y, 0.3 * h), 0.45 * h, r, 0.0, crown, sides=8, phase=rng.uniform(0, 1))
        mesh.frustum(
            (x, y, 0.55 * h), 0.45 * h, 0.75 * r, 0.0, crown, sides=8, phase=rng.uniform(0, 1)
        )
    # delineator posts along both shoulders
    spacing = float(spec.get("post_spacing", 0.0))
    if spacing > 0:
        for x in np.arange(x0 + spacing / 2, x1, spacing):
            for y in (y_right - 0.3, y_left + 0.3):
                mesh.box((x - 0.05, y - 0.05, 0.0), (x + 0.05, y + 0.05, 1.0), uv["post"])
                mesh.box((x - 0.055, y - 0.055, 0.8), (x + 0.055, y + 0.055, 0.9), uv["reflector"])
    # signs: a post and a panel facing oncoming traffic
    for _ in range(int(spec.get("signs", 0))):
        x = rng.uniform(x0 + 10, x1)
        y = (y_right - 1.0) if rng.random() < 0.7 else (y_left + 1.0)
        mesh.frustum((x, y, 0.0), 2.6, 0.04, 0.04, uv["metal"], sides=6)
        w, h = rng.uniform(0.8, 1.6), rng.uniform(0.6, 1.2)
        mesh.quads(
            [
                [
                    (x - 0.06, y + w / 2, 2.0),
                    (x - 0.06, y - w / 2, 2.0),
                    (x - 0.06, y - w / 2, 2.0 + h),
                    (x - 0.06, y + w / 2, 2.0 + h),
                ]
            ],
            uv["sign"],
            double_sided=True,
        )
    # far buildings
    for _ in range(int(spec.get("buildings", 0))):
        side = rng.choice([-1.0, 1.0])
        offset = rng.uniform(*spec.get("building_offset", (35.0, 55.0)))
        y = (y_left + offset) if side > 0 else (y_right - offset)
        x = rng.uniform(x0 + 20, x1)
        sx, sy, sz = rng.uniform(6, 14), rng.uniform(6, 12), rng.uniform(4, 9)
        wall = uv["wall"] if rng.random() < 0.5 else uv["wall2"]
        mesh.box((x, y - sy / 2, 0.0), (x + sx, y + sy / 2, sz), wall)
        mesh.box(
            (x - 0.2, y - sy / 2 - 0.2, sz), (x + sx + 0.2, y + sy / 2 + 0.2, sz + 0.4), uv["roof"]
        )
    return mesh.bodies(client, tex) if mesh.n_vertices else []
