"""The 3D viewer's static world: its colours and look, the road or field, the unsafe bands
and the partition laid on the ground before the start line.

World frame as ``explorer.scene``: x along the road (row), y to the left, z up, metres.
The world is simple geometry (ground strips, markings, crop rows as stalks), not the
PyBullet meshes: it is for seeing where things are. Everything here is drawn once, when
``Viewer3D`` starts; what changes from cell to cell is in ``viewer_layers``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from explorer.report.heatmap import OUTLINE_RGB
from explorer.systems import System
from explorer.ui.images import world_lines

COLOURS = {
    "perfect": (31, 119, 180),
    # a deep orange: viser's lighting brightens line colours, and (255, 127, 14) showed as
    # pale yellow (231, 198, 98) beside the yellow centre line (235, 200, 40)
    "cnn": (220, 60, 0),
    "worst_case": (123, 63, 181),
    "unsafe": (214, 39, 40),
    "inside": (44, 160, 44),
    "outside": (214, 39, 40),
    "no_ball": (150, 150, 150),  # a pose of a cell without a ball: nothing to be inside of
}

MAP_BOARD_RGB = (236, 240, 248)
"""The partition map's board (pale blue-grey)."""
MAP_LINE_RGB = (60, 100, 190)
"""The partition map's cell lines (blue: a chart's grid, not road paint)."""

AMBIENT_LIGHT = 1.8
"""Strength of the ambient light that stands in for viser's environment map (about the
same brightness of the ground and the road)."""


@dataclass(frozen=True)
class Look:
    """How the viewer draws a kind of world (sizes in metres)."""

    world: str  # the scene's world type ("road", "field"), or "schematic" without a scene
    body: tuple[float, float, float]  # vehicle box (length, width, height)
    back: float  # box centre behind the state's reference point
    lift: float  # trajectories above the ground
    line: float  # trajectory thickness
    frustum: float  # camera frustum size
    frustum_line: float
    axes: tuple[float, float]  # origin frame (length, radius)
    camera_home: tuple[tuple[float, float, float], tuple[float, float, float]]
    unsafe_width: float  # width of the drawn unsafe bands
    scale: float = 1.0  # lane-marking and margin scale


# By the scene file's world type: a road is drawn at car size, a field at robot size.
LOOKS = {
    "road": Look("road", (2.6, 1.3, 0.25), 0.0, 0.35, 0.12, 1.2, 0.03, (0.5, 0.02),
                 ((-7.0, -8.0, 9.0), (12.0, 0.0, 0.0)), 4.0),
    "field": Look("field", (0.5, 0.3, 0.06), 0.0, 0.08, 0.02, 0.25, 0.006, (0.15, 0.008),
                  ((-2.0, -2.2, 2.6), (4.0, 0.0, 0.0)), 0.35),
}


def look_of(system: System) -> Look:
    """The look of ``system``'s world: its scene's, or a schematic lane at its own size."""
    if system.scene is not None:
        from explorer.scene import load_spec

        world = load_spec(system.scene).base.get("world", {}).get("type")
        look = LOOKS.get(world)
        if look is not None:
            # a wheel base L puts the reference point on the front axle: the body sits behind
            return replace(look, back=float(system.constants.get("L", 0.0)) / 2.0)
    # no scene: the road's look scaled to the system's lateral size (its unsafe limit)
    half = next((b.limit for b in system.unsafe if b.variable == "y"),
                max(abs(v) for v in system.domain.get("y", (-2.0, 2.0))))
    k = half / 2.0
    road = LOOKS["road"]
    return Look(
        "schematic", tuple(k * v for v in road.body), 0.0, k * road.lift, k * road.line,
        k * road.frustum, k * road.frustum_line, (k * road.axes[0], k * road.axes[1]),
        tuple(tuple(k * v for v in p) for p in road.camera_home), k * road.unsafe_width, k,
    )


def _schematic_lines(system: System) -> tuple[tuple[float, str], ...]:
    """A scene-less system's lane: its centre line and the unsafe limits across y."""
    limits = [b.limit for b in system.unsafe if b.variable == "y"]
    half = limits[0] if limits else max(abs(v) for v in system.domain.get("y", (-1.0, 1.0)))
    return ((-half, "edge"), (0.0, "centre"), (half, "edge"))


def box_mesh(length: float, width: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (8, 3) and faces (12, 3) of a box centred at the origin."""
    hx, hy, hz = length / 2, width / 2, height / 2
    v = np.array(
        [[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
        dtype=np.float32,
    )
    f = np.array(
        [
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ],
        dtype=np.uint32,
    )
    return v, f


def _cylinder_mesh(radius: float, height: float, sides: int = 8) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.column_stack([radius * np.cos(a), radius * np.sin(a)])
    v = np.vstack(
        [
            np.column_stack([ring, np.zeros(sides)]),
            np.column_stack([ring, np.full(sides, height)]),
            [[0, 0, height]],
        ]
    ).astype(np.float32)
    faces = []
    for k in range(sides):
        n = (k + 1) % sides
        faces += [[k, n, sides + k], [n, sides + n, sides + k], [sides + k, sides + n, 2 * sides]]
    return v, np.array(faces, dtype=np.uint32)


def yaw_wxyz(theta: np.ndarray) -> np.ndarray:
    theta = np.asarray(theta, dtype=float)
    return np.column_stack(
        [np.cos(theta / 2), np.zeros_like(theta), np.zeros_like(theta), np.sin(theta / 2)]
    ).astype(np.float32)


def path_segments(path: np.ndarray, z: float) -> np.ndarray:
    """(T, 3) states -> (T-1, 2, 3) line segments on the ground at height z."""
    pts = np.column_stack([path[:, 0], path[:, 1], np.full(len(path), z)])
    return np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)


def add_world(server: Any, system: System, look: Look, env: str | None) -> None:
    """The static world on ``server``: ground, lane markings or crop rows, the unsafe bands
    with their label, the origin frame, and the initial camera (``look.camera_home``).
    ``env``: the environment whose road or field is drawn (None: the scene's base)."""
    scene = server.scene
    scene.set_up_direction("+z")
    # Nothing here casts a shadow, but the default lights render three shadow-map
    # cascades every frame: most of a frame in software WebGL (headless Chromium).
    scene.configure_default_lights(cast_shadow=False)
    # The default environment map (image-based light) costs every pixel of every frame:
    # in software WebGL about a second a frame on a shared 2-core machine, and a click's
    # text waited for the frame under way. An ambient light gives the fill light instead.
    scene.configure_environment_map(None)
    scene.add_light_ambient("/world/ambient", intensity=AMBIENT_LIGHT)
    s = system
    x0, x1 = -10.0, max(s.x_range[1], 30.0) + 20.0
    length, mid = x1 - x0, 0.5 * (x0 + x1)
    unsafe_y = next((b.limit for b in s.unsafe if b.variable == "y"), None)
    if look.world == "field":
        _ground(server, mid, 0.0, length, 6.0, (120, 92, 62))
        stalk_v, stalk_f = _cylinder_mesh(0.03, 0.6)
        xs = np.arange(x0, x1, 0.30)
        rows = [y for y, _ in world_lines(s.scene, env)]
        pos = np.array([[x, y, 0.0] for y in rows for x in xs], dtype=np.float32)
        wxyz = np.tile(np.array([[1.0, 0, 0, 0]], np.float32), (len(pos), 1))
        scene.add_batched_meshes_simple(
            "/world/stalks",
            stalk_v,
            stalk_f,
            wxyz,
            pos,
            batched_colors=(60, 150, 50),
            lod="off",
            cast_shadow=False,
            receive_shadow=False,
        )
    else:
        lines = (world_lines(s.scene, env) if look.world == "road"
                 else _schematic_lines(s))
        ys = [y for y, _ in lines]
        lo, hi = min(ys) - look.scale, max(ys) + look.scale
        _ground(server, mid, 0.0, length, max(60.0 * look.scale, 3 * (hi - lo)), (86, 125, 70))
        _ground(server, mid, 0.5 * (lo + hi), length, hi - lo, (80, 80, 84), z=0.005)
        marking = 0.2 * look.scale
        for k, (y, kind) in enumerate(lines):
            colour = (235, 200, 40) if kind == "centre" else (240, 240, 240)
            if kind == "dashed":
                centres = np.arange(x0, x1, 6.0) + 1.5
                pos = np.column_stack(
                    [centres, np.full_like(centres, y), np.full_like(centres, 0.01)]
                ).astype(np.float32)
                v, f = box_mesh(3.0, marking, 0.01)
                wxyz = np.tile(np.array([[1.0, 0, 0, 0]], np.float32), (len(pos), 1))
                scene.add_batched_meshes_simple(
                    f"/world/marking_{k}",
                    v,
                    f,
                    wxyz,
                    pos,
                    batched_colors=colour,
                    lod="off",
                    cast_shadow=False,
                    receive_shadow=False,
                )
            else:
                scene.add_box(
                    f"/world/marking_{k}",
                    color=colour,
                    dimensions=(length, marking, 0.01),
                    position=(mid, y, 0.01),
                    cast_shadow=False,
                    receive_shadow=False,
                )
    if unsafe_y is not None:
        for sign, name in ((1, "left"), (-1, "right")):
            scene.add_box(
                f"/unsafe/{name}",
                color=COLOURS["unsafe"],
                dimensions=(length, look.unsafe_width, 0.04),
                opacity=0.35,
                position=(mid, sign * (unsafe_y + look.unsafe_width / 2), 0.03),
                cast_shadow=False,
                receive_shadow=False,
            )
        # behind the start line, beside the band: the poses start at x = 0
        scene.add_label(
            "/unsafe/label", f"unsafe |y| > {unsafe_y:g} m",
            position=(x0 + 2.0 * look.scale, unsafe_y + look.unsafe_width, 0.2),
        )
    scene.add_frame("/world/origin", axes_length=look.axes[0], axes_radius=look.axes[1])
    position, look_at = look.camera_home
    server.initial_camera.position = position
    server.initial_camera.look_at = look_at


def _ground(server: Any, x: float, y: float, length: float, width: float, colour: tuple,
            z: float = 0.0) -> None:
    server.scene.add_box(
        f"/world/ground_{y:.2f}_{z:.3f}",
        color=colour,
        dimensions=(length, width, 0.01),
        position=(x, y, z - 0.005),
        cast_shadow=False,
        receive_shadow=False,
    )


def map_point(abstraction: Any, y: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Ground-plane (x, y) of partition points (y, theta): the map lies before the start
    line, y at its true lateral place, theta along the road (low theta farthest back)."""
    (ylo, yhi), (tlo, thi) = abstraction.domain["y"], abstraction.domain["theta"]
    length = 3.0 * (yhi - ylo)
    x_end = -0.5 * (yhi - ylo)
    x = x_end - length + (np.asarray(theta) - tlo) / (thi - tlo) * length
    return np.stack([x, np.asarray(y, float)], axis=-1)


def _flat(points: np.ndarray, z: float) -> np.ndarray:
    """Segments (N - 1, 2, 3) joining ground points (N, 2) at height z."""
    p = np.column_stack([points, np.full(len(points), z)]).astype(np.float32)
    return np.stack([p[:-1], p[1:]], axis=1)


def cell_outline(abstraction: Any, cell: Any, z: float) -> np.ndarray:
    """The segments of ``cell``'s outline on the partition map, at height z."""
    (ylo, yhi), (tlo, thi) = cell.bounds["y"], cell.bounds["theta"]
    ring = map_point(abstraction, np.array([ylo, yhi, yhi, ylo, ylo]),
                     np.array([tlo, tlo, thi, thi, tlo]))
    return _flat(ring, z)


def add_partition_map(server: Any, abstraction: Any, look: Look) -> Any:
    """The partition laid on the ground (cell outlines), and for a sublevel-form
    abstraction its level set V(m*(x)) = c as a line over it.

    Returns the level set's node (None without one)."""
    from explorer.report.precision_maps import LEVEL_SET_COLOUR, level_set_lines

    scene = server.scene
    z = 2 * look.lift / 3
    # Thin blue cell lines on a pale board above the road: a chart lying there, not road
    # paint (grey lines straight on the asphalt read as a crosswalk).
    (ylo, yhi), (tlo, thi) = abstraction.domain["y"], abstraction.domain["theta"]
    corners = map_point(abstraction, np.array([ylo, yhi]), np.array([tlo, thi]))
    (xa, ya), (xb, yb) = corners.min(axis=0), corners.max(axis=0)
    margin = 0.05 * (yb - ya)
    scene.add_box("/map/board", color=MAP_BOARD_RGB,
                  dimensions=(xb - xa + 2 * margin, yb - ya + 2 * margin, 0.01),
                  position=(0.5 * (xa + xb), 0.5 * (ya + yb), z - 0.02), opacity=0.8,
                  cast_shadow=False, receive_shadow=False)
    outlines = np.concatenate([cell_outline(abstraction, c, z) for c in abstraction.cells])
    scene.add_line_segments("/map/cells", outlines, MAP_LINE_RGB, thickness=look.line / 4)
    level_set = None
    lines = level_set_lines(abstraction.data)
    if lines:
        segments = np.concatenate([
            _flat(map_point(abstraction, line[:, 0], line[:, 1]), z + 0.01) for line in lines])
        level_set = scene.add_line_segments(
            "/map/level_set", segments, _rgb(LEVEL_SET_COLOUR), thickness=look.line)
    (_, yhi), (tlo, thi) = abstraction.domain["y"], abstraction.domain["theta"]
    corner = map_point(abstraction, np.array([yhi]), np.array([tlo]))[0]
    scene.add_label("/map/label", "partition: y across, theta along the road "
                    f"({math.degrees(tlo):+.0f} to {math.degrees(thi):+.0f} deg)",
                    position=(float(corner[0]), float(corner[1]) + 0.2, 0.3))
    return level_set


def map_cell_outline(abstraction: Any, cell: Any, look: Look) -> tuple[np.ndarray, np.ndarray]:
    """(segments, colours) of the current cell's outline on the map, above the others."""
    outline = cell_outline(abstraction, cell, 2 * look.lift / 3 + 0.02)
    return outline, np.tile(np.array(OUTLINE_RGB, np.uint8), (len(outline), 2, 1))


def _rgb(hex_colour: str) -> tuple[int, int, int]:
    return tuple(int(hex_colour[k:k + 2], 16) for k in (1, 3, 5))

