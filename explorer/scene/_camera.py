"""The pinhole camera model shared by the renderer, the label tests and perception.

Frames:
    world   x along the road (or crop row), y to the left, z up (metres). The lane (row)
            centre line is y = 0.
    vehicle the state (x, y, theta): origin at (x, y, 0), heading theta about z.
    camera  OpenCV: x right, y down, z forward (optical axis).
    pixels  u right, v down; pixel (i, j) (column i, row j) is centred at (u, v) = (i, j).

The camera sits ``forward`` metres ahead of the state's reference point, ``lateral`` metres
to its left, ``mount_height`` metres above the ground, yawed by theta and pitched down by
``pitch_deg``. Pixels are square; ``hfov_deg`` fixes the focal length.

``view_matrix`` and ``projection_matrix`` are the OpenGL matrices handed to
``pybullet.getCameraImage``, built from the same pose and intrinsics, so ``project`` agrees
with the rendered image. TinyRenderer places the optical centre at (W/2, H/2 - 1) in the
pixel convention above (measured: the rendered row of a point is one row above
``(1 - ndc_y) H / 2``); ``CENTRE_OFFSET`` holds that measured offset.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from explorer.errors import ExplorerError

CENTRE_OFFSET = (0.0, -1.0)  # (du, dv) of TinyRenderer's optical centre from (W/2, H/2)


@dataclass(frozen=True)
class CameraSpec:
    """Where the camera sits on the vehicle and what it sees (from ``scenes/*.json``)."""

    width: int
    height: int
    hfov_deg: float
    mount_height: float
    forward: float = 0.0
    lateral: float = 0.0
    pitch_deg: float = 0.0
    near: float = 0.05
    far: float = 200.0

    @classmethod
    def from_json(cls, spec: Mapping[str, Any]) -> CameraSpec:
        try:
            out = cls(
                width=int(spec["width"]),
                height=int(spec["height"]),
                hfov_deg=float(spec["hfov_deg"]),
                mount_height=float(spec["mount_height"]),
                forward=float(spec.get("forward", 0.0)),
                lateral=float(spec.get("lateral", 0.0)),
                pitch_deg=float(spec.get("pitch_deg", 0.0)),
                near=float(spec.get("near", 0.05)),
                far=float(spec.get("far", 200.0)),
            )
        except (KeyError, TypeError, ValueError) as error:
            raise ExplorerError(f"bad camera specification {dict(spec)}: {error}") from None
        out.check()
        return out

    def check(self) -> None:
        if not (8 <= self.width <= 4096 and 8 <= self.height <= 4096):
            raise ExplorerError(f"image size {self.width}x{self.height} out of range 8..4096")
        if not 1.0 <= self.hfov_deg <= 170.0:
            raise ExplorerError(f"horizontal field of view {self.hfov_deg} deg out of range")
        if not 0 < self.near < self.far:
            raise ExplorerError("camera needs 0 < near < far")

    def resized(self, width: int, height: int) -> CameraSpec:
        """The same camera (same horizontal field of view) with another image size."""
        out = replace(self, width=int(width), height=int(height))
        out.check()
        return out

    @property
    def fx(self) -> float:
        return (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan((self.height / 2.0) / self.fx))

    def intrinsics(self) -> np.ndarray:
        """K (3x3) in the pixel convention of this module."""
        f = self.fx
        cx = self.width / 2.0 + CENTRE_OFFSET[0]
        cy = self.height / 2.0 + CENTRE_OFFSET[1]
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    def at(self, state: npt.ArrayLike) -> Camera:
        """The camera of a vehicle in ``state`` = (x, y, theta)."""
        return Camera.from_state(self, state)


@dataclass(frozen=True, eq=False)
class Camera:
    """A posed camera: intrinsics ``K``, world-to-camera rotation ``R`` and translation ``t``.

    ``p_cam = R @ p_world + t`` (OpenCV camera frame); ``position`` is the optical centre in
    the world.
    """

    spec: CameraSpec
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    position: np.ndarray

    @classmethod
    def from_state(cls, spec: CameraSpec, state: npt.ArrayLike) -> Camera:
        x, y, theta = (float(v) for v in np.asarray(state, dtype=float).reshape(3))
        c, s = math.cos(theta), math.sin(theta)
        position = np.array(
            [
                x + spec.forward * c - spec.lateral * s,
                y + spec.forward * s + spec.lateral * c,
                spec.mount_height,
            ]
        )
        pitch = math.radians(spec.pitch_deg)
        forward = np.array([math.cos(pitch) * c, math.cos(pitch) * s, -math.sin(pitch)])
        right = np.array([s, -c, 0.0])
        down = np.cross(forward, right)
        R = np.stack([right, down, forward])
        return cls(spec, spec.intrinsics(), R, -R @ position, position)

    @property
    def width(self) -> int:
        return self.spec.width

    @property
    def height(self) -> int:
        return self.spec.height

    # ------------------------------------------------------------------ projection
    def to_camera(self, points_world: npt.ArrayLike) -> np.ndarray:
        """World points ``(N, 3)`` -> camera-frame points ``(N, 3)``."""
        pts = np.asarray(points_world, dtype=float).reshape(-1, 3)
        # elementwise (no BLAS): exact and fast for any number of points
        return (
            pts[:, 0:1] * self.R[:, 0]
            + pts[:, 1:2] * self.R[:, 1]
            + pts[:, 2:3] * self.R[:, 2]
            + self.t
        )

    def project(self, points_world: npt.ArrayLike) -> np.ndarray:
        """World points ``(N, 3)`` -> pixels ``(N, 2)`` as (u, v); NaN behind the camera."""
        uv, _ = self.project_with_depth(points_world)
        return uv

    def project_with_depth(self, points_world: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(N, 2)`` and depth along the optical axis ``(N,)`` (metres)."""
        pc = self.to_camera(points_world)
        z = pc[:, 2]
        (fx, _, cx), (_, fy, cy) = self.K[0], self.K[1]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([fx * pc[:, 0] / z + cx, fy * pc[:, 1] / z + cy], axis=1)
        uv[z <= 1e-9] = np.nan
        return uv, z

    def in_image(self, uv: npt.ArrayLike, margin: float = 0.0) -> np.ndarray:
        """Whether pixels lie inside the image (``margin`` pixels from the border)."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        return (
            (uv[:, 0] >= -0.5 + margin)
            & (uv[:, 0] <= self.width - 0.5 - margin)
            & (uv[:, 1] >= -0.5 + margin)
            & (uv[:, 1] <= self.height - 0.5 - margin)
        )

    def rays(self, uv: npt.ArrayLike) -> np.ndarray:
        """Unit viewing directions in the world ``(N, 3)`` through pixels ``(N, 2)``."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        (fx, _, cx), (_, fy, cy) = self.K[0], self.K[1]
        a = ((uv[:, 0] - cx) / fx)[:, None]  # camera-frame direction (a, b, 1)
        b = ((uv[:, 1] - cy) / fy)[:, None]
        d_world = a * self.R[0] + b * self.R[1] + self.R[2]  # R^T (a, b, 1)
        return d_world / np.sqrt((d_world * d_world).sum(axis=1, keepdims=True))

    def pixel_to_ground(self, uv: npt.ArrayLike, z: float = 0.0) -> np.ndarray:
        """Back-project pixels onto the plane ``z`` (inverse perspective mapping).

        Returns world points ``(N, 3)``; rows are NaN for pixels at or above the horizon.
        """
        rays = self.rays(uv)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (z - self.position[2]) / rays[:, 2]
        s[~(s > 0)] = np.nan
        return self.position + s[:, None] * rays

    def horizon_row(self) -> float:
        """Image row v of the horizon (points at infinity on level ground)."""
        return float(self.K[1, 2] - self.K[1, 1] * math.tan(math.radians(self.spec.pitch_deg)))

    # ------------------------------------------------------------------ OpenGL matrices
    def view_matrix(self) -> list[float]:
        """OpenGL world-to-eye matrix, column-major (as pybullet expects)."""
        flip = np.diag([1.0, -1.0, -1.0])  # OpenCV camera -> OpenGL eye (y up, looking -z)
        m = np.eye(4)
        m[:3, :3] = flip @ self.R
        m[:3, 3] = flip @ self.t
        return [float(v) for v in m.T.reshape(-1)]

    def projection_matrix(
        self, rows: tuple[int, int] | None = None, shift: tuple[float, float] = (0.0, 0.0)
    ) -> list[float]:
        """OpenGL projection for the vertical field of view, column-major.

        ``rows = (top, bottom)``: the projection of an image of ``bottom - top`` rows that
        holds rows [top, bottom) of this camera's image (their NDC range is stretched to
        [-1, 1]: the same rays, so the same pixels to within the rasteriser's rounding;
        measured: about 0.05 % of the GEM's pixels differ, by at most 42 levels).
        ``shift = (du, dv)``: the picture moved right and down by that many pixels (the
        supersampled band of ``Scene.render`` uses half a pixel to line its averages up).
        """
        spec = self.spec
        f = 1.0 / math.tan(math.radians(spec.vfov_deg) / 2.0)
        aspect = spec.width / spec.height
        n, fa = spec.near, spec.far
        m = np.array(
            [
                [f / aspect, 0.0, 0.0, 0.0],
                [0.0, f, 0.0, 0.0],
                [0.0, 0.0, (fa + n) / (n - fa), 2.0 * fa * n / (n - fa)],
                [0.0, 0.0, -1.0, 0.0],
            ]
        )
        du, dv = (float(v) for v in shift)
        m[0] += (2.0 * du / spec.width) * m[3]  # ndc_x + 2 du / W
        m[1] -= (2.0 * dv / spec.height) * m[3]  # ndc_y - 2 dv / H (rows run down)
        if rows is not None:
            top, bottom = (int(v) for v in rows)
            if not 0 <= top < bottom <= spec.height:
                raise ExplorerError(f"rows {top}..{bottom} are not inside the image's "
                                    f"0..{spec.height}")
            centre, scale = 1.0 - (top + bottom) / spec.height, (bottom - top) / spec.height
            m[1] = (m[1] - centre * m[3]) / scale
        return [float(v) for v in m.T.reshape(-1)]
