"""Scene specifications: ``scenes/<system>.json`` read into a ``SceneSpec``.

A specification has four sections:

    "camera"       the camera on the vehicle (``CameraSpec``)
    "base"         the world and lighting configuration before any environment value
                   (``{"world": {...}, "light": {...}}``)
    "environment"  the parameters; each value is a patch deep-merged over ``base``
    "render"       renderer options (sky fill, per-sample lighting jitter)

The folder is ``scenes/`` at the repository root, or ``$EXPLORER_SCENES``.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from explorer.errors import ExplorerError
from explorer.scene._camera import CameraSpec
from explorer.scene._environment import EnvironmentSpace

SCHEMA = "explorer.scene/1"


def scenes_dir() -> Path:
    """The folder holding the scene specifications."""
    override = os.environ.get("EXPLORER_SCENES")
    if override:
        return Path(override)
    return Path(__file__).resolve().parents[2] / "scenes"


@dataclass(frozen=True, eq=False)
class SceneSpec:
    """A system's scene: camera, base configuration, environment space, render options."""

    system: str
    title: str
    camera: CameraSpec
    base: Mapping[str, Any]
    space: EnvironmentSpace
    render: Mapping[str, Any]
    supersample: tuple[int, int, int] | None  # render.supersample: (top, bottom, factor)
    hash: str  # sha256 of the canonical JSON text: changes whenever the scene changes
    path: Path

    def configuration(self, env: str) -> dict[str, Any]:
        """The merged ``{"world": ..., "light": ..., "camera": ...}`` of an environment value.

        Cached per label and shared: treat the result as read-only. The cache lives and
        dies with the spec (a new content is a new spec), and the space's values bound it
        (``EnvironmentSpace.parse`` refuses any other label).
        """
        cache = self.__dict__.setdefault("_configurations", {})
        config = cache.get(env)
        if config is None:
            config = cache[env] = self.space.configuration(env, self.base)
        return config

    def world_config(self, env: str) -> dict[str, Any]:
        return self.configuration(env)["world"]

    def light_config(self, env: str) -> dict[str, Any]:
        return self.configuration(env)["light"]

    def camera_spec(self, env: str | None = None) -> CameraSpec:
        """The camera, with any camera patch of ``env`` applied."""
        if env is None:
            return self.camera
        patch = self.configuration(env).get("camera")
        if not patch:
            return self.camera
        return CameraSpec.from_json({**_camera_json(self.camera), **patch})


def _camera_json(spec: CameraSpec) -> dict[str, Any]:
    return {k: getattr(spec, k) for k in spec.__dataclass_fields__}


def load_spec(system: str) -> SceneSpec:
    """The scene specification ``scenes/<system>.json``; ``system`` is a scene name
    (``System.scene``, e.g. ``"gem"`` or ``"agbot"``).

    The file is read on every call and parsed once per content (``_parse``): an edited
    scene is seen at once, also in a long-lived kernel."""
    name = str(system).strip().lower()
    path = scenes_dir() / f"{name}.json"
    if not path.is_file():
        known = sorted(p.stem for p in scenes_dir().glob("*.json"))
        raise ExplorerError(
            f"no scene for system {system!r} (looked for {path}); scenes: {', '.join(known)}"
        )
    try:
        data = path.read_bytes()
    except OSError as error:
        raise ExplorerError(f"scene specification {path} is unreadable: {error}") from None
    return _parse(name, path, data)


@lru_cache(maxsize=16)  # a few scenes, each in a few versions
def _parse(name: str, path: Path, data: bytes) -> SceneSpec:
    try:
        raw = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ExplorerError(f"scene specification {path} is unreadable: {error}") from None
    if raw.get("schema") != SCHEMA:
        raise ExplorerError(f'{path}: expected "schema": "{SCHEMA}"')
    for key in ("camera", "base", "environment"):
        if key not in raw:
            raise ExplorerError(f"{path}: missing section {key!r}")
    canonical = json.dumps(raw, sort_keys=True, separators=(",", ":"))
    space = EnvironmentSpace.from_json(name, raw["environment"])
    spec = SceneSpec(
        system=name,
        title=str(raw.get("title", name)),
        camera=CameraSpec.from_json(raw["camera"]),
        base=raw["base"],
        space=space,
        render=raw.get("render", {}),
        supersample=_supersample(raw.get("render", {}), raw["camera"], path),
        hash=hashlib.sha256(canonical.encode("utf-8")).hexdigest(),
        path=path,
    )
    for label in space.labels():  # every value must merge into a buildable configuration
        config = spec.configuration(label)
        if "world" not in config or "light" not in config:
            raise ExplorerError(f"{path}: {label} lacks a 'world' or 'light' configuration")
    return spec


def _supersample(render: Mapping[str, Any], camera: Mapping[str, Any],
                 path: Path) -> tuple[int, int, int] | None:
    """``render.supersample`` = ``{"rows": [top, bottom], "factor": f}`` as ``(top, bottom,
    f)``, checked to lie inside the image (None: no such option)."""
    option = render.get("supersample")
    if option is None:
        return None
    try:
        top, bottom = (int(v) for v in option["rows"])
        factor = int(option.get("factor", 2))
        height = int(camera["height"])
    except (KeyError, TypeError, ValueError):
        raise ExplorerError(f'{path}: render.supersample must be {{"rows": [top, bottom], '
                            f'"factor": f}}, not {option!r}') from None
    if not (0 <= top < bottom <= height and 1 <= factor <= 8):
        raise ExplorerError(f"{path}: render.supersample rows {top}..{bottom} must lie inside "
                            f"the image's 0..{height}, and its factor {factor} in 1..8")
    return top, bottom, factor
