"""Camera images of samples, re-rendered from their records, with the percept drawn on them.

A sample's record (state, env, seed) is enough to re-render its image exactly
(``explorer.scene.render_sample``). On top of it the explorer draws what the perception
said: the lane boundaries (GEM) or the row centre (AgBot) as they would lie if the vehicle
were where the percept puts it, ``y = -d``, ``theta = -psi`` (the project's convention
m*(x) = (-y, -theta)). Lines of the true pose are drawn thin for comparison.

Two image sources share one small interface (``render(record) -> (H, W, 3) uint8``):

* ``SceneImages``: the project's PyBullet scene (exact re-render).
* ``SchematicImages``: a flat-shaded pinhole drawing of the same road or field in numpy and
  OpenCV, for machines without the scene module, for synthetic data, and for speed.

``default_images(system)`` picks the scene when it imports, otherwise the schematic.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from explorer.systems import System

# Overlay colours (RGB).
PERCEIVED = (255, 40, 200)  # magenta: what the perception saw
DETECTED = (255, 140, 0)  # orange: the lane boundaries the lane pipeline fitted
TRUE_POSE = (40, 220, 255)  # cyan: where the lines really are
ROW_CENTRE = (255, 230, 0)


class ImageSource(Protocol):
    """Something that re-renders a sample's camera image from its record."""

    name: str

    def render(self, record: Mapping[str, Any]) -> np.ndarray:  # (H, W, 3) uint8
        ...

    def camera(self, record: Mapping[str, Any]) -> Any:  # has .project, .position, .R, .spec
        ...


# --------------------------------------------------------------------------- cameras
def image_label(k: int) -> str:
    """How image ``k`` (0-based) of a cell is called, in the notebook and the viewer alike."""
    return f"image {k + 1}"


def camera_spec(system: str) -> Any:
    """The system's camera specification (``scenes/SYSTEM.json``)."""
    from explorer.scene import load_spec

    return load_spec(system).camera


def posed_camera(spec: Any, state: npt.ArrayLike) -> Any:
    """The scene's ``Camera`` (``explorer.scene``) of a vehicle in ``state``."""
    return spec.at(state)


def camera_wxyz(camera: Any) -> np.ndarray:
    """Quaternion (w, x, y, z) of the camera-to-world rotation (OpenCV camera axes)."""
    return rotation_to_wxyz(np.asarray(camera.R).T)


def rotation_to_wxyz(m: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit quaternion (w, x, y, z)."""
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = math.sqrt(trace + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


# --------------------------------------------------------------------------- world lines
def _env_values(env: str | None) -> dict[str, str]:
    out: dict[str, str] = {}
    for pair in str(env or "").split(","):
        name, sep, value = pair.partition("=")
        if sep:
            out[name.strip()] = value.strip()
    return out


def world_config(scene: str) -> dict[str, Any]:
    """The base world of ``scenes/<scene>.json`` (its ``type`` is "road" or "field")."""
    from explorer.scene import load_spec

    return dict(load_spec(scene).base.get("world", {}))


@functools.lru_cache(maxsize=256)
def world_lines(system: str, env: str | None = None) -> tuple[tuple[float, str], ...]:
    """Lines along x on the ground as ``(y, kind)``: lane markings or crop rows.

    ``system``: the scene's name (``System.scene``). kinds: ``"edge"``, ``"dashed"``,
    ``"centre"`` (road markings), ``"row"`` (crop rows). From the scene's geometry when the
    scene module is there (no rendering needed), else from its specification.
    """
    try:
        from explorer.scene import load_scene

        scene = load_scene(system)
        if env is None:
            env = scene.space.labels()[0] if hasattr(scene.space, "labels") else None
        geometry = scene.geometry(env) if env else None
    except Exception:  # noqa: BLE001 - the scene module is optional for the UI
        geometry = None
    if geometry is not None and geometry.get("type") == "road":
        return tuple(
            zip((float(v) for v in geometry["lane_boundaries"]), geometry["marking_kinds"])
        )
    if geometry is not None and geometry.get("type") == "field":
        return tuple((float(v), "row") for v in geometry["rows"])
    world = world_config(system)
    if world.get("type") == "field":
        rows = world.get("rows", {})
        spacing, each = float(rows.get("spacing", 0.76)), int(rows.get("each_side", 3))
        return tuple((k * spacing + spacing / 2.0, "row") for k in range(-each, each))
    lanes = 2
    road = _env_values(env).get("road", "2lane")
    digits = "".join(ch for ch in road if ch.isdigit())
    if digits:
        lanes = max(1, int(digits))
    half = 2.0
    # Ego lane centred; other lanes to its left (the way a right-hand road extends).
    ys = [-half + k * 2 * half for k in range(lanes + 1)]
    kinds = ["edge"] + ["dashed"] * (lanes - 1) + ["edge"]
    if lanes >= 4:
        kinds[lanes // 2] = "centre"
    return tuple(zip(ys, kinds))


def _clip_ahead(
    camera: Any, y: float, x0: float, x1: float, near: float = 0.3
) -> tuple[float, float] | None:
    """The part [a, b] of the ground segment (x0..x1, y) at least ``near`` m ahead."""
    forward = np.asarray(camera.R)[2]
    position = np.asarray(camera.position)
    # depth(x) = (x - px) f0 + (y - py) f1 - pz f2, linear in x
    base = (y - position[1]) * forward[1] - position[2] * forward[2] - position[0] * forward[0]
    slope = forward[0]
    d0, d1 = base + slope * x0, base + slope * x1
    if d0 < near and d1 < near:
        return None
    if abs(slope) > 1e-12:
        x_near = (near - base) / slope
        if d0 < near:
            x0 = x_near
        elif d1 < near:
            x1 = x_near
    return (x0, x1) if x1 > x0 else None


def _draw_ground_line(
    image: np.ndarray,
    camera: Any,
    state: np.ndarray,
    y: float,
    color: Sequence[int],
    thickness: int,
    ahead: float = 80.0,
) -> None:
    import cv2

    x = float(state[0])
    span = _clip_ahead(camera, y, x - 20.0, x + ahead)
    if span is None:
        return
    uv = camera.project(np.array([[span[0], y, 0.0], [span[1], y, 0.0]]))
    if not np.isfinite(uv).all():
        return
    uv = np.clip(uv, -16 * image.shape[1], 16 * image.shape[1])
    pts = np.round(uv * 8).astype(np.int32)  # 3 fractional bits
    cv2.line(
        image,
        tuple(pts[0]),
        tuple(pts[1]),
        tuple(int(c) for c in color),
        thickness,
        lineType=cv2.LINE_AA,
        shift=3,
    )


def draw_percept(
    image: np.ndarray,
    system: str,
    spec: Any,
    record: Mapping[str, Any],
    *,
    lines: Sequence[tuple[float, str]] | None = None,
    show_truth: bool = True,
    label: bool = True,
    definition: System | None = None,
) -> np.ndarray:
    """A copy of ``image`` with the perceived (and true) lines drawn on it.

    The perceived pose is the state whose ground truth m* is the percept
    (``System.pose_of_percept`` of ``definition``; without one, the built-ins' convention
    (x, -d, -psi)); on a road the ego lane's two boundaries are drawn, in a field the row
    centre line and the two rows beside it. ``system``: the scene name.
    """
    import cv2

    out = np.ascontiguousarray(image[..., :3], dtype=np.uint8).copy()
    h, w = out.shape[:2]
    if (w, h) != (int(spec.width), int(spec.height)) and hasattr(spec, "resized"):
        spec = spec.resized(w, h)
    x = float(record.get("x", 0.0))
    true_state = np.array([x, float(record["y"]), float(record["theta"])])
    world = world_config(system)
    if world.get("type") == "field":
        half = float(world.get("rows", {}).get("spacing", 0.76)) / 2.0
        drawn = [(0.0, "centre")] + [(s * half, "row") for s in (-1, 1)]
    else:
        all_lines = lines if lines is not None else world_lines(system, record.get("env"))
        ys = sorted(y for y, _ in all_lines)
        left = min((y for y in ys if y > 0), default=2.0)
        right = max((y for y in ys if y < 0), default=-2.0)
        drawn = [(right, "edge"), (left, "edge")]
    scale = max(1, round(w / 256))
    if show_truth:
        cam = posed_camera(spec, true_state)
        for y, _ in drawn:
            _draw_ground_line(out, cam, true_state, y, TRUE_POSE, scale)
    d, psi = record.get("d"), record.get("psi")
    if d is not None and psi is not None and np.isfinite(d) and np.isfinite(psi):
        perceived = (np.array([x, -float(d), -float(psi)]) if definition is None
                     else definition.pose_of_percept(x, [d, psi], near=true_state))
        if perceived is not None:
            cam = posed_camera(spec, perceived)
            for y, kind in drawn:
                color = ROW_CENTRE if kind == "centre" else PERCEIVED
                _draw_ground_line(out, cam, perceived, y, color, 2 * scale)
    if label:  # two lines of about 8 px (at 256 px wide): readable where the image is shown
        lines = _label(record)
        k = w / 256.0
        cv2.rectangle(out, (0, 0), (w, int((4 + 12 * len(lines)) * k)), (0, 0, 0), -1)
        for row, text in enumerate(lines):
            cv2.putText(out, text, (3, int((12 + 12 * row) * k)), cv2.FONT_HERSHEY_SIMPLEX,
                        0.36 * k, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def _label(record: Mapping[str, Any]) -> list[str]:
    """The percept and the truth, a line each (d in m, psi in deg)."""
    def pair(d: Any, psi: Any) -> str:
        return f"d {d:+.2f} m, psi {math.degrees(psi):+.1f} deg"

    d, psi = record.get("d"), record.get("psi")
    lines = [f"percept {pair(d, psi)}" if d is not None and np.isfinite(d) else "no percept"]
    dt, pt = record.get("d_true"), record.get("psi_true")
    if dt is not None and np.isfinite(dt):
        lines.append(f"true    {pair(dt, pt)}")
    return lines


# --------------------------------------------------------------------------- sources
class SchematicImages:
    """Flat-shaded pinhole drawings of the road or field (numpy + OpenCV, about 1 ms each).

    Args:
        system: the scene's name (``System.scene``, e.g. ``"gem"``).
        size: (width, height) of the images; default the system camera's size.
    """

    name = "schematic"

    def __init__(self, system: str, size: tuple[int, int] | None = None) -> None:
        self.system = system
        spec = camera_spec(system)
        self.spec = spec.resized(*size) if size is not None else spec

    def camera(self, record: Mapping[str, Any]) -> Any:
        return posed_camera(self.spec, _state(record))

    def render(self, record: Mapping[str, Any]) -> np.ndarray:
        import cv2

        spec = self.spec
        w, h = int(spec.width), int(spec.height)
        state = _state(record)
        camera = self.camera(record)
        env = _env_values(record.get("env"))
        dawn = env.get("light", "day") != "day"
        sky = (150, 170, 200) if dawn else (170, 205, 240)
        road = world_config(self.system).get("type") == "road"
        ground = (70, 110, 50) if road else (120, 90, 60)
        image = np.empty((h, w, 3), dtype=np.uint8)
        image[:] = sky
        # Ground: everything below the horizon of level ground.
        far = camera.project(
            np.array(
                [[state[0] + 1e4 * math.cos(state[2]), state[1] + 1e4 * math.sin(state[2]), 0.0]]
            )
        )
        horizon = float(far[0, 1]) if np.isfinite(far).all() else h / 2.0
        top = int(np.clip(math.floor(horizon), 0, h))
        image[top:] = ground
        x = state[0]
        lines = world_lines(self.system, record.get("env"))
        if road:
            ys = [y for y, _ in lines]
            self._fill_strip(image, camera, x, min(ys) - 0.5, max(ys) + 0.5, (85, 85, 90))
            for y, kind in lines:
                color = (235, 200, 40) if kind == "centre" else (240, 240, 240)
                self._fill_strip(image, camera, x, y - 0.1, y + 0.1, color, dashed=kind == "dashed")
        else:
            stage = env.get("field", "small")
            height = {"baby": 0.06, "small": 0.15, "adult": 0.5, "early": 0.1, "late": 0.3}.get(
                stage, 0.15
            )
            green = (60, 150, 50) if stage not in ("early", "late") else (90, 160, 60)
            for y, _ in lines:
                self._fill_strip(
                    image, camera, x, y - 0.06 - height / 4, y + 0.06 + height / 4, green
                )
        if dawn:
            image = (image.astype(np.float32) * 0.75).astype(np.uint8)
        cv2.putText(
            image,
            "schematic",
            (w - 64, h - 6),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.3,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
        return image

    @staticmethod
    def _fill_strip(
        image: np.ndarray,
        camera: Any,
        x: float,
        y0: float,
        y1: float,
        color: Sequence[int],
        dashed: bool = False,
        ahead: float = 80.0,
    ) -> None:
        import cv2

        if dashed:
            starts = np.arange(math.floor(x / 6.0) * 6.0, x + ahead, 6.0)
            spans = [(s, s + 3.0) for s in starts]
        else:
            spans = [(x - 20.0, x + ahead)]
        polygons = []
        for a, b in spans:
            # Straight ground edges stay straight in the image: clip each edge to the part
            # in front of the camera and draw the quadrilateral.
            near_edge = _clip_ahead(camera, y0, a, b)
            far_edge = _clip_ahead(camera, y1, a, b)
            if near_edge is None or far_edge is None:
                continue
            quad = np.array(
                [
                    [near_edge[0], y0, 0.0],
                    [near_edge[1], y0, 0.0],
                    [far_edge[1], y1, 0.0],
                    [far_edge[0], y1, 0.0],
                ]
            )
            uv = camera.project(quad)
            if not np.isfinite(uv).all():
                continue
            uv = np.clip(uv, -16 * image.shape[1], 16 * image.shape[1])
            polygons.append(np.round(uv * 8).astype(np.int32))
        if polygons:
            cv2.fillPoly(
                image, polygons, tuple(int(c) for c in color), lineType=cv2.LINE_AA, shift=3
            )


class SceneImages:
    """Exact re-renders through ``explorer.scene.render_sample`` (PyBullet).

    Args:
        system: the scene's name (``System.scene``, e.g. ``"gem"``).
        image_size: (width, height) to render at; default the scene camera's size. A
            smaller size is the same scene and pose, re-rendered faster (thumbnails).
    """

    name = "scene"

    def __init__(self, system: str, image_size: tuple[int, int] | None = None) -> None:
        from explorer.scene import load_scene, render_sample

        self.system = system
        self._render_sample = render_sample
        self._scene = load_scene(system)
        self.image_size = tuple(image_size) if image_size else None
        spec = self._scene.camera_spec()
        self.spec = spec.resized(*self.image_size) if self.image_size else spec

    def camera(self, record: Mapping[str, Any]) -> Any:
        return self.spec.at(self._scene.render_state(_state(record)))

    def render(self, record: Mapping[str, Any]) -> np.ndarray:
        image = self._render_sample(self.system, record, image_size=self.image_size)
        image = np.asarray(image)
        if image.ndim == 3 and image.shape[2] == 4:
            image = image[..., :3]
        return np.ascontiguousarray(image, dtype=np.uint8)


# Thumbnail widths for the panel by world type: what renders fast enough for a click (a
# field holds many plants, so its renders cost more per pixel).
THUMBNAIL_WIDTH = {"road": 256, "field": 160}


def thumbnail_size(system: str, width: int | None = None) -> tuple[int, int] | None:
    """A render size at most ``width`` pixels wide with the camera's aspect (None: as is).

    ``system``: the scene's name (``System.scene``)."""
    width = width or THUMBNAIL_WIDTH.get(world_config(system).get("type"), 256)
    spec = camera_spec(system)
    if spec.width <= width:
        return None
    return width, max(8, round(spec.height * width / spec.width))


def draw_lane_fit(
    image: np.ndarray,
    spec: Any,
    fit: Any,
    *,
    x_range: tuple[float, float] = (3.0, 22.0),
    color: Sequence[int] = DETECTED,
) -> np.ndarray:
    """A copy of ``image`` with a lane fit's boundary lines drawn on it.

    ``fit`` is an ``explorer.perception.LaneFit``: ``left``/``right`` are ``(a, c)`` of the
    lines ``y = a x + c`` in the vehicle frame (x forward from the state's reference point,
    y to the left), as the lane pipeline fitted them in the bird's-eye view.
    """
    import cv2

    out = np.ascontiguousarray(image[..., :3], dtype=np.uint8).copy()
    h, w = out.shape[:2]
    if (w, h) != (int(spec.width), int(spec.height)) and hasattr(spec, "resized"):
        spec = spec.resized(w, h)
    camera = posed_camera(spec, (0.0, 0.0, 0.0))  # the vehicle frame is the world frame
    xs = np.linspace(*x_range, 24)
    for line in (getattr(fit, "left", None), getattr(fit, "right", None)):
        if line is None:
            continue
        a, c = (float(v) for v in line)
        uv = camera.project(np.column_stack([xs, a * xs + c, np.zeros_like(xs)]))
        uv = uv[np.isfinite(uv).all(axis=1)]
        if len(uv) >= 2:
            pts = np.round(np.clip(uv, -4 * w, 4 * w) * 8).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(
                out,
                [pts],
                False,
                tuple(int(v) for v in color),
                max(1, round(w / 200)),
                lineType=cv2.LINE_AA,
                shift=3,
            )
    return out


class DetectedLinesImages:
    """Images with the lane pipeline's own detections drawn on (GEM's LanePipeline).

    Renders at the camera's size (what the CNN takes), runs
    ``pipeline.perceive_detailed`` and draws the fitted boundaries (orange) over the
    percept lines; the result is scaled to ``image_size``. Slower than ``SceneImages``
    by one CNN pass per image.
    """

    name = "scene+detections"

    def __init__(
        self, system: str, pipeline: Any, image_size: tuple[int, int] | None = None
    ) -> None:
        self.system = system
        self.pipeline = pipeline
        self.full = SceneImages(system, None)
        self.image_size = tuple(image_size) if image_size else None
        spec = self.full.spec
        self.spec = spec.resized(*self.image_size) if self.image_size else spec
        self.last_fit: Any = None

    def camera(self, record: Mapping[str, Any]) -> Any:
        return self.spec.at(self.full._scene.render_state(_state(record)))

    def render(self, record: Mapping[str, Any]) -> np.ndarray:
        import cv2

        image = self.full.render(record)
        _, _, fits, _ = self.pipeline.perceive_detailed(image[None])
        self.last_fit = fits[0]
        image = draw_lane_fit(image, self.full.spec, fits[0])
        if self.image_size:
            image = cv2.resize(image, self.image_size, interpolation=cv2.INTER_AREA)
        return image


def default_images(
    system: str, prefer: str = "scene", image_size: tuple[int, int] | str | None = "thumbnail"
) -> ImageSource:
    """The scene renderer when it works here, otherwise the schematic drawing.

    ``image_size``: ``"thumbnail"`` (``THUMBNAIL_WIDTH``, for quick clicks), None (the
    camera's own size) or (width, height).
    """
    size = thumbnail_size(system) if image_size == "thumbnail" else image_size
    if prefer == "scene":
        try:
            return SceneImages(system, size)
        except Exception:  # noqa: BLE001 - the scene module is optional for the UI
            return SchematicImages(system, size)
    return SchematicImages(system, size)


def _state(record: Mapping[str, Any]) -> np.ndarray:
    return np.array([float(record.get("x", 0.0)), float(record["y"]), float(record["theta"])])


def annotated_image(source: ImageSource, system: str, record: Mapping[str, Any],
                    definition: System | None = None) -> np.ndarray:
    """``source``'s image of ``record`` with the percept drawn on it (``draw_percept``)."""
    image = source.render(record)
    spec = getattr(source, "spec", None) or camera_spec(system)
    return draw_percept(image, system, spec, record, definition=definition)
