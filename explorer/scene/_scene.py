"""Scenes: a system's specification, its worlds (one per world configuration) and rendering.

Rendering uses pybullet in DIRECT mode with TinyRenderer (software, deterministic). Every
``getCameraImage`` call passes all lighting arguments (pybullet keeps them between calls
otherwise) with ``shadow=0``; pixels that hit nothing are filled with the sky gradient of
the lighting value. An image depends only on (state, environment value, seed, image size):
the seed draws the small per-sample lighting jitter of the scene's ``render.jitter``.
"""

from __future__ import annotations

import json
import math
import tempfile
import threading
from collections.abc import Mapping
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from explorer.errors import ExplorerError
from explorer.scene._camera import Camera, CameraSpec
from explorer.scene._spec import SceneSpec, load_spec

Size = tuple[int, int]  # (width, height)


class World:
    """One pybullet DIRECT world built from a world configuration (a road or a field)."""

    def __init__(self, config: Mapping[str, Any]) -> None:
        from explorer.tools import import_pybullet

        p = import_pybullet()  # the first import in a process, without its banner

        from explorer.scene._field import build_field
        from explorer.scene._road import build_road

        builders = {"road": build_road, "field": build_field}
        kind = config.get("type")
        if kind not in builders:
            raise ExplorerError(f"unknown world type {kind!r}; known: {sorted(builders)}")
        self.config = dict(config)
        self.client = p.connect(p.DIRECT)
        try:
            # Textures are read into memory by loadTexture; the folder goes right after.
            with tempfile.TemporaryDirectory(prefix="explorer-scene-") as folder:
                self.info = builders[kind](self.client, config, Path(folder))
        except BaseException:
            p.disconnect(self.client)
            raise
        # body id -> the roles it plays, e.g. {"marking", "white"} or {"plant", "stalk"}
        roles: dict[int, set[str]] = {}
        for role, ids in self.info["bodies"].items():
            for body in ids:
                roles.setdefault(body, set()).add(role)
        self.body_roles = {body: frozenset(r) for body, r in roles.items()}

    def render(
        self, camera: Camera, light: Mapping[str, Any], segmentation: bool = False, *,
        rows: tuple[int, int] | None = None, shift: tuple[float, float] = (0.0, 0.0),
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """``(rgba (H, W, 4) uint8, depth (H, W) float32, segmentation or None)``.

        ``rows`` and ``shift``: as ``Camera.projection_matrix`` (only those rows are drawn).
        """
        import pybullet as p

        flags = 0 if segmentation else p.ER_NO_SEGMENTATION_MASK
        height = camera.height if rows is None else int(rows[1]) - int(rows[0])
        _, _, rgba, depth, seg = p.getCameraImage(
            camera.width,
            height,
            viewMatrix=camera.view_matrix(),
            projectionMatrix=camera.projection_matrix(rows, shift),
            renderer=p.ER_TINY_RENDERER,
            flags=flags,
            physicsClientId=self.client,
            **light,
        )
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(height, camera.width, 4)
        depth = np.asarray(depth, dtype=np.float32).reshape(height, camera.width)
        seg_arr = np.asarray(seg).reshape(height, camera.width) if segmentation else None
        return rgba, depth, seg_arr

    def close(self) -> None:
        import pybullet as p

        if self.client is not None:
            try:
                p.disconnect(self.client)
            except p.error:
                pass
            self.client = None

    def __del__(self) -> None:  # pragma: no cover - best effort at interpreter exit
        try:
            self.close()
        except Exception:  # noqa: BLE001, S110 - nothing to report to at interpreter exit
            pass


def light_arguments(
    light: Mapping[str, Any], jitter: Mapping[str, Any] | None, rng: np.random.Generator | None,
    draws: npt.ArrayLike | None = None,
) -> dict[str, Any]:
    """pybullet lighting keywords (all of them, every call) from a lighting value.

    ``light["direction"]`` points from the scene towards the light (pybullet's
    convention). With ``rng`` (or the three ``draws`` u in [-1, 1] themselves, which win),
    the diffuse and ambient levels and the light's azimuth are jittered by u times the
    fractions and degrees in ``jitter``.
    """
    direction = np.asarray(light["direction"], dtype=float)
    ambient = float(light["ambient"])
    diffuse = float(light["diffuse"])
    if (rng is not None or draws is not None) and jitter:
        # Draw all three every time, in a fixed order, so the draws never shift.
        u = (rng.uniform(-1.0, 1.0, size=3) if draws is None  # type: ignore[union-attr]
             else check_jitter(draws))
        diffuse *= 1.0 + float(jitter.get("diffuse", 0.0)) * u[0]
        ambient *= 1.0 + float(jitter.get("ambient", 0.0)) * u[1]
        a = math.radians(float(jitter.get("azimuth_deg", 0.0))) * u[2]
        c, s = math.cos(a), math.sin(a)
        direction = np.array(
            [c * direction[0] - s * direction[1], s * direction[0] + c * direction[1], direction[2]]
        )
    return {
        "lightDirection": [float(v) for v in direction],
        "lightColor": [float(v) for v in light["colour"]],
        "lightDistance": 100.0,
        "lightAmbientCoeff": ambient,
        "lightDiffuseCoeff": diffuse,
        "lightSpecularCoeff": float(light.get("specular", 0.0)),
        "shadow": 0,
    }


JITTER_AXES = ("diffuse", "ambient", "azimuth_deg")
"""The lighting jitter's three draws u in [-1, 1], in the order a seed draws them."""


def check_jitter(draws: npt.ArrayLike) -> np.ndarray:
    """Three jitter draws u, each in [-1, 1] (:data:`JITTER_AXES`), or a clear error."""
    u = np.asarray(draws, dtype=float).reshape(-1)
    if u.shape != (3,) or not np.all(np.abs(u) <= 1.0):
        raise ExplorerError(f"bad lighting jitter {np.asarray(draws).tolist()!r}: three "
                            f"numbers in [-1, 1] ({', '.join(JITTER_AXES)})")
    return u


def fill_sky(rgba: np.ndarray, mask: np.ndarray, sky: np.ndarray) -> np.ndarray:
    """RGB of ``rgba`` with the ``sky`` image where ``mask`` (nothing was hit).

    Uses OpenCV and touches only the rows holding sky: ~30x faster than numpy ``where``.
    """
    import cv2

    out = cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB)
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size:
        k = int(rows[-1]) + 1
        out[:k] = cv2.copyTo(sky[:k], mask[:k].view(np.uint8), out[:k].copy())
    return out


def sky_image(spec: CameraSpec, light: Mapping[str, Any]) -> np.ndarray:
    """``(H, W, 3)`` uint8 sky: ``sky_horizon`` at the horizon blending to ``sky_top``."""
    camera = spec.at((0.0, 0.0, 0.0))
    h, w = spec.height, spec.width
    vv, uu = np.mgrid[0:h, 0:w]
    rays = camera.rays(np.stack([uu.ravel(), vv.ravel()], axis=1))
    elevation = np.degrees(np.arcsin(np.clip(rays[:, 2], -1.0, 1.0))).reshape(h, w)
    t = np.clip(elevation / float(light.get("sky_span_deg", 35.0)), 0.0, 1.0)[..., None]
    top = np.asarray(light["sky_top"], dtype=float)
    horizon = np.asarray(light["sky_horizon"], dtype=float)
    sky = horizon * (1 - t) + top * t
    return np.clip(np.rint(sky * 255.0), 0, 255).astype(np.uint8)


class Scene:
    """A system's scene in this process: renders images for (state, environment, seed).

    Args:
        system: the scene name (``System.scene``, e.g. ``"gem"``).
        image_size: ``(width, height)`` overriding the specification's (same field of view).
    """

    def __init__(self, system: str, image_size: Size | None = None) -> None:
        self.spec: SceneSpec = load_spec(system)
        self.system = self.spec.system
        self.space = self.spec.space
        self.image_size = tuple(int(v) for v in image_size) if image_size else None
        self._world_keys: dict[str, str] = {}
        self._cameras: dict[str | None, CameraSpec] = {}
        self._sky: dict[tuple, np.ndarray] = {}
        period = self.spec.render.get("x_period")
        self.x_period = float(period) if period else None

    # ------------------------------------------------------------------ camera
    def camera_spec(self, env: str | None = None) -> CameraSpec:
        """The camera of ``env`` (the scene's own when ``None``) at this scene's image size."""
        spec = self._cameras.get(env)
        if spec is None:
            spec = self.spec.camera_spec(env)
            if self.image_size:
                spec = spec.resized(*self.image_size)
            self._cameras[env] = spec
        return spec

    def camera(self, state: npt.ArrayLike, env: str | None = None) -> Camera:
        """The camera of a vehicle in ``state`` = (x, y, theta), in world coordinates."""
        return self.camera_spec(env).at(state)

    def render_state(self, state: npt.ArrayLike) -> np.ndarray:
        """The state the renderer places the camera at: x wrapped into the scene's period.

        Fields repeat every ``render.x_period`` metres along x (rows are straight and the
        plants periodic), so this changes no pixel; it keeps the field short.
        """
        s = np.asarray(state, dtype=float).reshape(3).copy()
        if self.x_period:
            s[0] = s[0] % self.x_period
        return s

    def geometry(self, env: str) -> dict[str, Any]:
        """Where the lane markings (``lane_boundaries``, y of each marking centre, right to
        left, with ``ego_lane``) or crop rows (``rows``, y of each row) lie, in metres; no
        rendering needed."""
        from explorer.scene._field import row_positions
        from explorer.scene._road import lane_boundaries, marking_kinds

        world = self.spec.world_config(env)
        if world["type"] == "road":
            return {
                "type": "road",
                "lane_boundaries": lane_boundaries(world).tolist(),
                "marking_kinds": marking_kinds(world),
                "ego_lane": int(world["ego_lane"]),
                "marking_width": float(world["marking"]["width"]),
            }
        return {
            "type": "field",
            "rows": row_positions(world).tolist(),
            "row_spacing": float(world["rows"]["spacing"]),
        }

    # ------------------------------------------------------------------ worlds
    def world(self, env: str) -> World:
        """The world of environment value ``env`` (built on first use, then reused)."""
        key = self._world_keys.get(env)
        if key is None:
            key = self._world_keys[env] = _world_key(self.spec.world_config(env))
        return get_world(self.spec.world_config(env), key)

    def light(self, env: str, seed: int | None = None,
              jitter: npt.ArrayLike | None = None) -> dict[str, Any]:
        """pybullet lighting keywords of ``env``; jittered from ``seed`` when given, or by
        the draws ``jitter`` themselves (:meth:`jitter_draws`)."""
        rng = None if seed is None or int(seed) < 0 else nuisance_rng(int(seed))
        return light_arguments(self.spec.light_config(env), self.spec.render.get("jitter"), rng,
                               jitter)

    @property
    def has_jitter(self) -> bool:
        """Whether the scene jitters its lighting per sample (``render.jitter``)."""
        jitter = self.spec.render.get("jitter") or {}
        return any(float(jitter.get(axis, 0.0)) for axis in JITTER_AXES)

    def jitter_draws(self, seed: int) -> np.ndarray:
        """The three draws u in [-1, 1] the seed jitters the lighting by: rendering with
        ``jitter=jitter_draws(seed)`` gives the image of ``seed``."""
        return nuisance_rng(int(seed)).uniform(-1.0, 1.0, size=3)

    def sky(self, env: str, factor: int = 1) -> np.ndarray:
        """The ``(H, W, 3)`` sky image of ``env`` (cached); ``factor``: at that many times
        the image size (for a supersampled band)."""
        sky = self._sky.get((env, factor))
        if sky is None:
            spec = self.camera_spec(env)
            if factor != 1:
                spec = spec.resized(spec.width * factor, spec.height * factor)
            sky = self._sky[(env, factor)] = sky_image(spec, self.spec.light_config(env))
        return sky

    def bands(self, env: str | None = None) -> list[tuple[int, int, int]]:
        """``(top, bottom, factor)`` row spans that make up an image, top to bottom.

        The scene's ``render.supersample = {"rows": [top, bottom], "factor": f}`` draws
        those rows (of the specification's image size; scaled to this scene's) at ``f``
        times the size and area-averages them: the far road, where 0.2 m markings are
        under a pixel wide, keeps them continuous, at a fraction of supersampling the
        whole image. Without it an image is one span drawn as it is.
        """
        spec = self.camera_spec(env)
        if self.spec.supersample is None:
            return [(0, spec.height, 1)]
        top, bottom, factor = self.spec.supersample
        scale = spec.height / self.spec.camera.height
        top, bottom = round(top * scale), round(bottom * scale)
        spans = [(0, top, 1), (top, bottom, factor), (bottom, spec.height, 1)]
        return [(a, b, f) for a, b, f in spans if b > a]

    def _draw(
        self, state: npt.ArrayLike, env: str, seed: int | None, segmentation: bool,
        jitter: npt.ArrayLike | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """``(rgb, depth, segmentation or None)`` of a sample, span by span (``bands``)."""
        import cv2

        self.space.parse(env)
        world = self.world(env)
        spec = self.camera_spec(env)
        state = self.render_state(state)
        light = self.light(env, seed, jitter)
        bands = self.bands(env)
        if len(bands) == 1 and bands[0][2] == 1:
            rgba, depth, seg = world.render(spec.at(state), light, segmentation)
            return fill_sky(rgba, depth >= 1.0, self.sky(env)), depth, seg
        parts = []
        for top, bottom, f in bands:
            big = spec if f == 1 else spec.resized(spec.width * f, spec.height * f)
            # Half a pixel each way puts the mean of an f x f block on the ray of the
            # image's own pixel centre (TinyRenderer's row offset is one pixel at any size).
            shift = ((f - 1) / 2.0, -(f - 1) / 2.0)
            rgba, depth, seg = world.render(big.at(state), light, segmentation,
                                            rows=(top * f, bottom * f), shift=shift)
            rgb = fill_sky(rgba, depth >= 1.0,
                           np.ascontiguousarray(self.sky(env, f)[top * f: bottom * f]))
            if f != 1:
                rgb = cv2.resize(rgb, (spec.width, bottom - top), interpolation=cv2.INTER_AREA)
                depth = np.ascontiguousarray(depth[::f, ::f])
                seg = None if seg is None else np.ascontiguousarray(seg[::f, ::f])
            parts.append((rgb, depth, seg))
        rgb = np.concatenate([p[0] for p in parts])
        depth = np.concatenate([p[1] for p in parts])
        seg = np.concatenate([p[2] for p in parts]) if segmentation else None
        return rgb, depth, seg

    # ------------------------------------------------------------------ rendering
    def render(
        self, state: npt.ArrayLike, env: str, seed: int | None = None, *, segmentation: bool = False,
        jitter: npt.ArrayLike | None = None,
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """The camera image ``(H, W, 3)`` uint8 RGB of ``state`` in environment ``env``.

        Args:
            state: (x, y, theta).
            env: an environment label, e.g. ``"road=2lane,light=day"``.
            seed: the sample's seed (lighting jitter); ``None`` or negative: none.
            segmentation: also return the ``(H, W)`` body id of each pixel (-1: sky).
            jitter: the lighting jitter's three draws u in [-1, 1] instead of the seed's
                (:meth:`jitter_draws`; a search over the lighting sets them itself).
        """
        rgb, _, seg = self._draw(state, env, seed, segmentation, jitter)
        return (rgb, seg) if segmentation else rgb

    def render_layers(
        self, state: npt.ArrayLike, env: str, seed: int | None = None
    ) -> dict[str, np.ndarray]:
        """The image with its per-pixel layers, for tests and inspection.

        Returns ``{"rgb": (H, W, 3) uint8, "segmentation": (H, W) body ids (-1: sky),
        "depth": (H, W) metres along the optical axis (inf: sky)}``.
        """
        spec = self.camera_spec(env)
        rgb, depth, seg = self._draw(state, env, seed, True)
        sky = depth >= 1.0
        d = depth.astype(np.float64)
        metres = spec.far * spec.near / (spec.far - (spec.far - spec.near) * d)
        metres[sky] = np.inf
        return {"rgb": rgb, "segmentation": seg, "depth": metres}


_LOCAL = threading.local()  # worlds per thread: a pybullet client is not thread-safe


def _worlds() -> dict[str, World]:
    worlds = getattr(_LOCAL, "worlds", None)
    if worlds is None:
        worlds = _LOCAL.worlds = {}
    return worlds


def _world_key(config: Mapping[str, Any]) -> str:
    return json.dumps(config, sort_keys=True)


def get_world(config: Mapping[str, Any], key: str | None = None) -> World:
    """This thread's world for a world configuration (shared by every scene and size)."""
    key = key or _world_key(config)
    worlds = _worlds()
    world = worlds.get(key)
    if world is None:
        world = worlds[key] = World(config)
    return world


def close_worlds() -> None:
    """Disconnect this thread's worlds (they are rebuilt on the next render)."""
    worlds = _worlds()
    for world in worlds.values():
        world.close()
    worlds.clear()


def nuisance_rng(seed: int) -> np.random.Generator:
    """The generator of a sample's rendering nuisance (independent of its state draw)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(1,)))


def load_scene(system: str, image_size: Size | None = None) -> Scene:
    """The process-wide ``Scene`` of ``system`` (worlds and skies are built once and reused).

    ``load_scene("gem")`` and ``load_scene("gem", None)`` are the same object (the cache
    keys its normalised arguments), as are a size given as a list and as a tuple.
    """
    size = tuple(int(v) for v in image_size) if image_size else None
    return _scene(system, size, load_spec(system).hash)


@lru_cache(maxsize=8)
def _scene(system: str, image_size: Size | None, spec_hash: str) -> Scene:
    """``spec_hash`` (the scene file's content) keys the cache: an edited scene is built
    anew."""
    return Scene(system, image_size)


def render_sample(
    system: str, record: Mapping[str, Any], *, image_size: Size | None = None
) -> np.ndarray:
    """Re-render a sample's image exactly from its record (``x, y, theta, env, seed``, and
    ``jitter`` where the record sets the lighting jitter's draws itself).

    ``image_size`` must be the size the dataset was made with (its manifest's
    ``image_size``) when that differs from the scene's default.
    """
    try:
        state = (float(record["x"]), float(record["y"]), float(record["theta"]))
        env = str(record["env"])
        seed = -1 if record.get("seed") is None else int(record["seed"])
    except (KeyError, TypeError, ValueError) as error:
        raise ExplorerError(f"sample record lacks x, y, theta, env or seed: {error}") from None
    scene = load_scene(system, tuple(image_size) if image_size else None)
    return scene.render(state, env, seed, jitter=record.get("jitter"))
