"""An abstraction's operating envelope and corner witnesses, per cell, for the panel, the 3D
viewer and the report.

``Evidence.load(abstraction, envelope=DIR, corners=DIR)`` reads ``DIR/envelope.json``
(``explorer envelope``) and ``DIR/corners.json`` (``explorer corners``) and checks that each
was made from this abstraction: each records its abstraction file's sha256, which must be
the sha256 of the file the explorer opened (a mismatch is a one-line error). Then, per
cell: its envelope rows (one per environment), its worst environment, and its witnesses:
the percepts a targeted search found furthest outside the ball. The witnesses are not
uniform samples of the cell, so no precision number counts them.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from explorer.errors import ExplorerError


@dataclass(frozen=True)
class Witness:
    """The search's worst percept of one (cell, environment) pair (``corners.json``).

    ``record``: the witness as stored (x, y, theta, env, seed, jitter, d, psi, flag,
    d_true, psi_true, objective, outside, render, image); ``search`` and ``uniform``: the
    two methods' numbers on the pair (renders, failures, first_failure, worst);
    ``image_path``: the stored PNG (None when the search rendered none)."""

    cell: str
    environment: str
    record: Mapping[str, Any]
    search: Mapping[str, Any]
    uniform: Mapping[str, Any]
    radius: Any
    image_path: Path | None = None

    @property
    def objective(self) -> float | None:
        """The percept's distance from the ball's centre over the radius (> 1: outside)."""
        value = self.record.get("objective")
        return None if value is None else float(value)

    @property
    def outside(self) -> bool:
        return bool(self.record.get("outside"))

    @property
    def state(self) -> tuple[float, float, float]:
        return float(self.record["x"]), float(self.record["y"]), float(self.record["theta"])

    @property
    def percept(self) -> tuple[float, float] | None:
        d, psi = self.record.get("d"), self.record.get("psi")
        return None if d is None or psi is None else (float(d), float(psi))


def check_same_abstraction(document: Mapping[str, Any], abstraction: Any, what: str,
                           folder: str | os.PathLike) -> None:
    """``document`` (an envelope's or a corner search's) must record the sha256 of the
    file ``abstraction`` was read from."""
    from explorer.envelope.study import file_hash

    if abstraction.source is None or not Path(abstraction.source).is_file():
        raise ExplorerError(f"the {what} {folder} can be checked only against an abstraction "
                            "read from its file: give the explorer the abstraction.json path")
    recorded = str((document.get("abstraction") or {}).get("hash") or "")
    mine = file_hash(abstraction.source)
    if recorded != mine:
        raise ExplorerError(f"the {what} {folder} is of another abstraction (sha256 "
                            f"{recorded.removeprefix('sha256:')[:12] or 'not recorded'}), not "
                            f"of {abstraction.source} ({mine.removeprefix('sha256:')[:12]})")


def _outside_first(witness: Witness) -> tuple[bool, float]:
    """Outside the ball first, then the furthest (a failed perception: furthest of all)."""
    objective = witness.objective
    return not witness.outside, -(np.inf if objective is None else objective)


def _key(index: tuple[int, ...] | str) -> str:
    return index if isinstance(index, str) else ",".join(str(int(i)) for i in index)


class Evidence:
    """The envelope and the witnesses of one abstraction, by cell (either may be absent)."""

    def __init__(self, envelope: Mapping[str, Any] | None = None,
                 corners: Mapping[str, Any] | None = None,
                 corners_folder: Path | None = None) -> None:
        from explorer.envelope.worst import worst_cells

        self.envelope = envelope
        self.corners = corners
        self._rows: dict[str, list[Mapping[str, Any]]] = {}
        self._worst: dict[str, Mapping[str, Any]] = {}
        if envelope is not None:
            for row in envelope["pairs"]:
                self._rows.setdefault(row["cell"], []).append(row)
            self._worst = {c["cell"]: c for c in worst_cells(envelope)}
        self._witnesses: dict[str, list[Witness]] = {}
        for pair in (corners or {}).get("pairs", []):
            record = pair["search"]["witness"]
            image = record.get("image")
            self._witnesses.setdefault(pair["cell"], []).append(Witness(
                pair["cell"], pair["environment"], record, pair["search"], pair["uniform"],
                pair.get("radius"),
                corners_folder / image if image and corners_folder is not None else None))
        for found in self._witnesses.values():
            found.sort(key=_outside_first)

    @classmethod
    def load(cls, abstraction: Any, *, envelope: str | os.PathLike | None = None,
             corners: str | os.PathLike | None = None) -> Evidence:
        """Read and check the folders (None: that part is absent)."""
        from explorer.envelope.corners import JSON_FILE, SCHEMA
        from explorer.envelope.study import read_envelope
        from explorer.samples import read_json_object

        envelope_doc = corners_doc = None
        if envelope is not None:
            envelope_doc = read_envelope(envelope)
            check_same_abstraction(envelope_doc, abstraction, "envelope", envelope)
        if corners is not None:
            path = Path(corners) / JSON_FILE
            if not path.is_file():
                raise ExplorerError(f"no {JSON_FILE} in {corners}: run `explorer corners` "
                                    "to make it")
            corners_doc = read_json_object(path)
            if corners_doc.get("schema") != SCHEMA:
                raise ExplorerError(f"{path}: schema {corners_doc.get('schema')!r}, expected "
                                    f"{SCHEMA!r}")
            check_same_abstraction(corners_doc, abstraction, "corner search", corners)
        return cls(envelope_doc, corners_doc, Path(corners) if corners is not None else None)

    # ------------------------------------------------------------------ per cell
    @property
    def guarantee(self) -> str | None:
        """The envelope map's guarantee in one sentence (None without an envelope)."""
        return None if self.envelope is None else str(self.envelope["guarantee"])

    @property
    def environments(self) -> list[str]:
        return list((self.envelope or {}).get("environments") or [])

    def envelope_rows(self, index: tuple[int, ...] | str) -> list[Mapping[str, Any]]:
        """The cell's envelope rows, one per environment (none without an envelope)."""
        return list(self._rows.get(_key(index), []))

    def worst(self, index: tuple[int, ...] | str) -> Mapping[str, Any] | None:
        """The cell's worst environment (``explorer.envelope.worst``), if there is an envelope."""
        return self._worst.get(_key(index))

    def witnesses(self, index: tuple[int, ...] | str) -> list[Witness]:
        """The cell's witnesses, the furthest outside its ball first."""
        return list(self._witnesses.get(_key(index), []))

    def all_witnesses(self) -> list[Witness]:
        """Every cell's witnesses, the furthest outside its ball first."""
        found = [w for group in self._witnesses.values() for w in group]
        return sorted(found, key=_outside_first)

    def rows_of(self, env: str) -> list[Mapping[str, Any]]:
        """Every cell's envelope row in one environment."""
        return [row for rows in self._rows.values() for row in rows
                if row["environment"] == env]


def witness_image(witness: Witness, system: Any) -> np.ndarray | None:
    """The witness's stored image with its percept drawn on it (``draw_percept``; the
    plain image where perception failed), RGB; None when no image was stored."""
    import cv2

    from explorer.ui.images import camera_spec, draw_percept

    if witness.image_path is None or not witness.image_path.is_file():
        return None
    data = cv2.imdecode(np.frombuffer(witness.image_path.read_bytes(), np.uint8),
                        cv2.IMREAD_COLOR)
    if data is None:
        raise ExplorerError(f"cannot read the witness image {witness.image_path}")
    image = np.ascontiguousarray(data[..., ::-1])
    if witness.percept is None or system.scene is None:
        return image
    return draw_percept(image, system.scene, camera_spec(system.scene), witness.record,
                        definition=system)
