"""Partitions of a system's state domain into boxes (cells) over (y, theta).

A uniform grid ``"8x10"`` has 8 cells along y and 10 along theta over the system's partition
domain; x is not partitioned (the road or row is straight along x). Grids whose counts divide
one another share cell boundaries, so ``8x20`` refines ``8x10``. Adaptive refinement splits
single cells; the result stays a partition (cells cover the domain and overlap only on faces).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from explorer.errors import ExplorerError

AXES = ("y", "theta")
_SPEC = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


@dataclass(frozen=True)
class Cell:
    """One box of the partition.

    Attributes:
        index: grid index ``(i, j)`` (i along y, j along theta); a refined cell keeps its
            parent's index followed by its position in the split, e.g. ``(3, 4, 1, 0)``.
        bounds: ``{"y": (lo, hi), "theta": (lo, hi)}`` in metres and radians.
    """

    index: tuple[int, ...]
    bounds: dict[str, tuple[float, float]] = field(hash=False, compare=True)

    @property
    def key(self) -> str:
        return "_".join(str(k) for k in self.index)

    def lo(self) -> np.ndarray:
        return np.array([self.bounds[a][0] for a in AXES])

    def hi(self) -> np.ndarray:
        return np.array([self.bounds[a][1] for a in AXES])

    def centre(self) -> np.ndarray:
        return 0.5 * (self.lo() + self.hi())

    def split(self) -> list[Cell]:
        """The four children from halving both axes (boundaries shared with the parent)."""
        (ylo, yhi), (tlo, thi) = self.bounds["y"], self.bounds["theta"]
        ymid, tmid = 0.5 * (ylo + yhi), 0.5 * (tlo + thi)
        children = []
        for a, (y0, y1) in enumerate(((ylo, ymid), (ymid, yhi))):
            for b, (t0, t1) in enumerate(((tlo, tmid), (tmid, thi))):
                children.append(Cell(self.index + (a, b), {"y": (y0, y1), "theta": (t0, t1)}))
        return children


@dataclass(frozen=True)
class Partition:
    """A list of cells covering ``domain`` (``{"y": (lo, hi), "theta": (lo, hi)}``)."""

    domain: dict[str, tuple[float, float]]
    cells: tuple[Cell, ...]
    shape: tuple[int, int]  # the uniform grid this partition starts from

    @property
    def name(self) -> str:
        return f"{self.shape[0]}x{self.shape[1]}"

    @property
    def is_uniform(self) -> bool:
        return len(self.cells) == self.shape[0] * self.shape[1]

    def cell(self, index: tuple[int, ...] | list[int]) -> Cell:
        index = tuple(int(k) for k in index)
        for cell in self.cells:
            if cell.index == index:
                return cell
        raise ExplorerError(f"partition {self.name} has no cell {list(index)}")

    def locate(self, y: npt.ArrayLike, theta: npt.ArrayLike) -> np.ndarray:
        """Position in ``cells`` of the cell holding each (y, theta); -1 outside the domain.

        A point on a shared face goes to the cell with the larger index (half-open boxes),
        except on the domain's upper edges, which belong to the last cell. A uniform grid
        is looked up by bisection on its edges (the closed loop asks every step).
        """
        y = np.asarray(y, dtype=float)
        theta = np.asarray(theta, dtype=float)
        out = np.full(y.shape, -1, dtype=np.int64)
        grid = self._uniform_lookup()
        if grid is not None:
            y_edges, t_edges, positions = grid
            iy = np.searchsorted(y_edges, y, side="right") - 1
            it = np.searchsorted(t_edges, theta, side="right") - 1
            iy = np.where(y == y_edges[-1], len(y_edges) - 2, iy)
            it = np.where(theta == t_edges[-1], len(t_edges) - 2, it)
            ok = (iy >= 0) & (iy < len(y_edges) - 1) & (it >= 0) & (it < len(t_edges) - 1)
            ok &= np.isfinite(y) & np.isfinite(theta)
            out[ok] = positions[iy[ok], it[ok]]
            return out
        (_ylo, yhi), (_tlo, thi) = self.domain["y"], self.domain["theta"]
        for position, cell in enumerate(self.cells):
            (c_ylo, c_yhi), (c_tlo, c_thi) = cell.bounds["y"], cell.bounds["theta"]
            in_y = (y >= c_ylo) & ((y < c_yhi) | ((c_yhi == yhi) & (y <= yhi)))
            in_t = (theta >= c_tlo) & ((theta < c_thi) | ((c_thi == thi) & (theta <= thi)))
            out[in_y & in_t & (out < 0)] = position
        return out

    def _uniform_lookup(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(y edges, theta edges, positions[i, j]) when the cells form the uniform grid."""
        cached = self.__dict__.get("_lookup", False)
        if cached is not False:
            return cached
        lookup = None
        ny, nt = self.shape
        if len(self.cells) == ny * nt and all(len(c.index) == 2 for c in self.cells):
            y_edges = np.full(ny + 1, np.nan)
            t_edges = np.full(nt + 1, np.nan)
            positions = np.full((ny, nt), -1, dtype=np.int64)
            for k, cell in enumerate(self.cells):
                i, j = cell.index
                if 0 <= i < ny and 0 <= j < nt:
                    positions[i, j] = k
                    y_edges[i], y_edges[i + 1] = cell.bounds["y"]
                    t_edges[j], t_edges[j + 1] = cell.bounds["theta"]
            if (positions >= 0).all() and np.isfinite(y_edges).all() and np.isfinite(t_edges).all():
                lookup = (y_edges, t_edges, positions)
        object.__setattr__(self, "_lookup", lookup)  # frozen dataclass: a private cache
        return lookup

    def refine(self, indices: list[tuple[int, ...]]) -> Partition:
        """Split the named cells in four; other cells stay as they are."""
        targets = {tuple(i) for i in indices}
        known = {c.index for c in self.cells}
        missing = targets - known
        if missing:
            raise ExplorerError(f"cannot refine unknown cells {sorted(missing)}")
        cells: list[Cell] = []
        for cell in self.cells:
            cells.extend(cell.split() if cell.index in targets else [cell])
        return Partition(self.domain, tuple(cells), self.shape)

    def to_json(self) -> dict:
        return {
            "axes": list(AXES),
            "domain": {a: list(self.domain[a]) for a in AXES},
            "shape": list(self.shape),
            "name": self.name,
        }


def parse_shape(spec: str) -> tuple[int, int]:
    """``"8x10"`` -> ``(8, 10)``; anything else is a clear error."""
    match = _SPEC.match(str(spec))
    if not match:
        raise ExplorerError(
            f"bad partition spec {spec!r}: expected NxM, e.g. 8x10 "
            "(N cells along y, M cells along theta)"
        )
    n_y, n_theta = int(match.group(1)), int(match.group(2))
    if n_y < 1 or n_theta < 1 or n_y > 1000 or n_theta > 1000:
        raise ExplorerError(
            f"bad partition spec {spec!r}: each count must be between 1 and 1000"
        )
    return n_y, n_theta


def uniform_grid(domain: dict[str, tuple[float, float]], spec: str) -> Partition:
    """The uniform grid ``spec`` (e.g. ``"8x10"``) over ``domain``."""
    n_y, n_theta = parse_shape(spec)
    (ylo, yhi), (tlo, thi) = domain["y"], domain["theta"]
    # Edges from linspace, so refinements (8x20 of 8x10) share exactly the same floats
    # wherever the counts nest: k/n is computed the same way for both.
    y_edges = [ylo + (yhi - ylo) * k / n_y for k in range(n_y + 1)]
    t_edges = [tlo + (thi - tlo) * k / n_theta for k in range(n_theta + 1)]
    y_edges[-1], t_edges[-1] = yhi, thi
    cells = tuple(
        Cell((i, j), {"y": (y_edges[i], y_edges[i + 1]), "theta": (t_edges[j], t_edges[j + 1])})
        for i in range(n_y)
        for j in range(n_theta)
    )
    return Partition({"y": (ylo, yhi), "theta": (tlo, thi)}, cells, (n_y, n_theta))
