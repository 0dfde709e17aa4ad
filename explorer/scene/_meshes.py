"""Triangle meshes built in numpy and handed to pybullet as visual shapes.

A ``MeshBuilder`` collects indexed chunks (vertices, normals, texture coordinates,
triangles). Flat pieces (ground quads, boxes, cones) get one normal per face; ribbons
(leaves) share vertices along their length and are smooth-shaded. ``bodies`` creates one
pybullet body per group of chunks of at most ``MAX_VERTICES`` vertices (pybullet refuses
visual shapes of much more than 100k vertices). TinyRenderer culls back faces, so thin
surfaces seen from both sides (leaves) are added twice with ``double_sided=True``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

MAX_VERTICES = 60_000


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.sqrt((v * v).sum(axis=-1, keepdims=True))
    return v / np.where(n > 1e-12, n, 1.0)


class MeshBuilder:
    """Accumulates indexed triangle chunks: vertices, normals, uvs and triangles."""

    def __init__(self) -> None:
        self._chunks: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.n_vertices = 0
        self.n_triangles = 0

    def add(
        self,
        vertices: np.ndarray,
        normals: np.ndarray,
        uvs: np.ndarray,
        triangles: np.ndarray,
        double_sided: bool = False,
    ) -> None:
        """Add one chunk: ``(N, 3)`` vertices and normals, ``(N, 2)`` uvs, ``(M, 3)`` indices
        into this chunk (counter-clockwise seen from the front)."""
        v = np.asarray(vertices, dtype=float).reshape(-1, 3)
        n = np.asarray(normals, dtype=float).reshape(-1, 3)
        uv = np.broadcast_to(np.asarray(uvs, dtype=float), (len(v), 2))
        t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        self._chunks.append((v, n, uv, t))
        self.n_vertices += len(v)
        self.n_triangles += len(t)
        if double_sided:
            self.add(v, -n, uv, t[:, ::-1])

    def extend(self, other: MeshBuilder, offset: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Add a translated copy of another builder's chunks."""
        shift = np.asarray(offset, dtype=float)
        for v, n, uv, t in other._chunks:
            self._chunks.append((v + shift, n, uv, t))
            self.n_vertices += len(v)
            self.n_triangles += len(t)

    # ------------------------------------------------------------------ primitives
    def triangles(
        self, vertices: npt.ArrayLike, uvs: npt.ArrayLike, double_sided: bool = False
    ) -> None:
        """Flat triangles ``(T, 3, 3)`` with uvs ``(T, 3, 2)`` or one uv ``(2,)``."""
        v = np.asarray(vertices, dtype=float).reshape(-1, 3, 3)
        normal = _unit(_cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]))
        uv = np.asarray(uvs, dtype=float)
        uv = np.broadcast_to(uv.reshape(-1, 3, 2) if uv.size != 2 else uv, (len(v), 3, 2))
        self.add(
            v.reshape(-1, 3),
            np.repeat(normal, 3, axis=0),
            uv.reshape(-1, 2),
            np.arange(3 * len(v)).reshape(-1, 3),
            double_sided,
        )

    def quads(self, corners: npt.ArrayLike, uvs: npt.ArrayLike, double_sided: bool = False) -> None:
        """Flat quads ``(Q, 4, 3)`` (corners counter-clockwise from the front), uvs
        ``(Q, 4, 2)`` or one uv for all."""
        c = np.asarray(corners, dtype=float).reshape(-1, 4, 3)
        normal = _unit(_cross(c[:, 2] - c[:, 0], c[:, 3] - c[:, 1]))
        uv = np.asarray(uvs, dtype=float)
        uv = np.broadcast_to(uv.reshape(-1, 4, 2) if uv.size != 2 else uv, (len(c), 4, 2))
        base = 4 * np.arange(len(c))[:, None]
        tri = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(-1, 3)
        self.add(
            c.reshape(-1, 3), np.repeat(normal, 4, axis=0), uv.reshape(-1, 2), tri, double_sided
        )

    def box(self, lo: Sequence[float], hi: Sequence[float], uv: Sequence[float]) -> None:
        """An axis-aligned box with one solid-colour uv (no bottom face)."""
        x0, y0, z0 = lo
        x1, y1, z1 = hi
        faces = [
            [(x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)],  # top
            [(x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1)],  # -y
            [(x1, y1, z0), (x0, y1, z0), (x0, y1, z1), (x1, y1, z1)],  # +y
            [(x0, y1, z0), (x0, y0, z0), (x0, y0, z1), (x0, y1, z1)],  # -x
            [(x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1)],  # +x
        ]
        self.quads(faces, uv)

    def frustum(
        self,
        base: Sequence[float],
        height: float,
        r0: float,
        r1: float,
        uv: Sequence[float],
        sides: int = 8,
        phase: float = 0.0,
    ) -> None:
        """A vertical truncated cone (cylinder when ``r0 == r1``, cone when ``r1 == 0``)."""
        bx, by, bz = base
        a = phase + np.arange(sides + 1) * (2 * math.pi / sides)
        ca, sa = np.cos(a), np.sin(a)
        lower = np.stack([bx + r0 * ca, by + r0 * sa, np.full_like(a, bz)], axis=1)
        upper = np.stack([bx + r1 * ca, by + r1 * sa, np.full_like(a, bz + height)], axis=1)
        if r1 <= 0:
            self.triangles(np.stack([lower[:-1], lower[1:], upper[:-1]], axis=1), uv)
        else:
            self.quads(np.stack([lower[:-1], lower[1:], upper[1:], upper[:-1]], axis=1), uv)

    def strip(
        self,
        spine: npt.ArrayLike,
        widths: npt.ArrayLike,
        side: npt.ArrayLike,
        uv: Sequence[float],
        double_sided: bool = True,
    ) -> None:
        """A smooth ribbon along ``spine`` ``(n, 3)``: half-width ``widths`` ``(n,)`` along
        the unit vector ``side`` ``(3,)`` or ``(n, 3)`` (pointing to the ribbon's left)."""
        p = np.asarray(spine, dtype=float)
        w = np.asarray(widths, dtype=float)[:, None]
        s = np.broadcast_to(np.asarray(side, dtype=float), p.shape)
        tangent = np.gradient(p, axis=0)
        normal = _unit(_cross(tangent, s))
        v = np.stack([p - w * s, p + w * s], axis=1).reshape(-1, 3)  # right, left, ...
        n = np.repeat(normal, 2, axis=0)
        k = 2 * np.arange(len(p) - 1)[:, None]
        tri = np.concatenate([k + [0, 2, 3], k + [0, 3, 1]], axis=1).reshape(-1, 3)
        self.add(v, n, np.asarray(uv, dtype=float), tri, double_sided)

    # ------------------------------------------------------------------ output
    def _groups(self) -> list[list[tuple]]:
        groups, current, count = [], [], 0
        for chunk in self._chunks:
            if current and count + len(chunk[0]) > MAX_VERTICES:
                groups.append(current)
                current, count = [], 0
            current.append(chunk)
            count += len(chunk[0])
        if current:
            groups.append(current)
        return groups

    @staticmethod
    def _merge(chunks: list[tuple]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        offsets = np.cumsum([0] + [len(c[0]) for c in chunks[:-1]])
        v = np.concatenate([c[0] for c in chunks])
        n = np.concatenate([c[1] for c in chunks])
        uv = np.concatenate([c[2] for c in chunks])
        t = np.concatenate([c[3] + o for c, o in zip(chunks, offsets)])
        return v, n, uv, t

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """All chunks merged: vertices, normals, uvs, triangles."""
        if not self._chunks:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 3), int)
        return self._merge(self._chunks)

    def bodies(
        self, client: int, texture: int | None = None, rgba: Sequence[float] = (1.0, 1.0, 1.0, 1.0)
    ) -> list[int]:
        """Create static pybullet bodies holding this mesh; returns their ids."""
        import pybullet as p

        ids = []
        for group in self._groups():
            v, n, uv, t = self._merge(group)
            shape = p.createVisualShape(
                p.GEOM_MESH,
                vertices=v.tolist(),
                indices=t.reshape(-1).tolist(),
                normals=n.tolist(),
                uvs=uv.tolist(),
                rgbaColor=list(rgba),
                physicsClientId=client,
            )
            body = p.createMultiBody(baseMass=0, baseVisualShapeIndex=shape, physicsClientId=client)
            if texture is not None:
                p.changeVisualShape(
                    body, -1, textureUniqueId=texture, rgbaColor=list(rgba), physicsClientId=client
                )
            ids.append(body)
        return ids
