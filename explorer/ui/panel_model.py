"""What the panel shows of one cell: plain data (``CellView`` and its parts) and its text.

``CellExplorer.on_cell`` (``explorer.ui.panel``) fills a ``CellView``; the widgets, the 3D
viewer and the HTML report draw it, and tests inspect it directly. The text of the numbers
(``CellView.summary``: units, diagnostics, certificates, CBMC) is written here once for
all of them.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from explorer.abstraction.model import CellRecord, NormName, radius_to_json
from explorer.report import units
from explorer.report.cell_states import CellMeaning, cbmc_verdict, cell_meaning
from explorer.ui import trajectories as traj
from explorer.ui.panel_evidence import CellEvidence, evidence_html


@dataclass
class CellSamples:
    """One test set's samples in a cell.

    Attributes:
        rows: row numbers in the test set's table.
        truth: (n, 2) ground truths z*; percept: (n, 2) perceived z (NaN where perception
            failed); centre: (n, 2) ball centres A z* + b; distance: (n,) ||z - centre||.
        inside: (n,) whether z lies in the safe ball (failed percepts are outside).
    """

    name: str
    rows: np.ndarray
    truth: np.ndarray
    percept: np.ndarray
    centre: np.ndarray
    distance: np.ndarray
    inside: np.ndarray
    failed: int
    stored: dict[str, Any] | None  # the abstraction's own precision entry {value, n}

    @property
    def n(self) -> int:
        return int(self.rows.size)

    @property
    def value(self) -> float | None:
        """Fraction of samples inside the ball (None without samples)."""
        return float(self.inside.mean()) if self.rows.size else None


@dataclass
class CellImage:
    """A re-rendered camera image with the percept drawn on it."""

    test_set: str
    row: int
    record: dict[str, Any]
    image: np.ndarray  # (H, W, 3) uint8
    inside: bool
    distance: float
    camera: Any = None  # posed camera (position, R, spec) for the 3D frustum


@dataclass
class CellView:
    """Everything the panel shows about one cell (plain data)."""

    system: str
    index: tuple[int, ...]
    position: int
    cell: CellRecord
    invariant: str
    norm: NormName
    precision: dict[str, CellSamples]
    train_count: int | None
    images: list[CellImage]
    trajectories: dict[str, traj.Trajectories]
    selected_image: int = 0
    timings_ms: dict[str, float] = field(default_factory=dict)
    trajectories_ready: bool = True  # False until background trajectories arrive
    form_text: str = ""  # the invariant form, for the sublevel form " sublevel, c = ..."
    formula: str = ""  # a certificate's V for people (``certificate_formula``)
    in_zero_band: bool = False  # decrease form: V = 0 at a state of the cell
    test_set: str | None = None  # the test set shown (images, scatter)
    evidence: CellEvidence | None = None  # envelope rows and corner witnesses, if given

    # ------------------------------------------------------------------ convenience
    @property
    def bounds(self) -> dict[str, tuple[float, float]]:
        return self.cell.bounds

    @property
    def A(self) -> np.ndarray:
        return self.cell.A

    @property
    def b(self) -> np.ndarray:
        return self.cell.b

    @property
    def radius(self) -> float | None:
        return self.cell.radius

    @property
    def radius_estimate(self) -> float | None:
        return self.cell.radius_estimate

    @property
    def cbmc(self) -> dict[str, Any] | None:
        return self.cell.cbmc

    @property
    def certified(self) -> bool:
        """Whether the radius carries a rigorous certificate."""
        cert = self.cell.certificate
        if isinstance(cert, Mapping):
            if "rigorous" in cert:
                return bool(cert["rigorous"])
            status = str(cert.get("status", cert.get("result", ""))).lower()
            return status in ("proven", "certified", "proved", "ok", "valid")
        return bool(cert) and self.radius is not None

    @property
    def title(self) -> str:
        return f"Cell {tuple(self.index)}"

    def meaning(self, test_set: str | None = None) -> CellMeaning:
        """The cell's state on ``test_set`` (default the one shown), with its reason."""
        name = test_set or self.test_set or next(iter(self.precision), None)
        samples = self.precision.get(name) if name else None
        value = _share(samples) if samples is not None else None
        return cell_meaning(self.cell, value, in_zero_band=self.in_zero_band, test_set=name)

    def verdict(self) -> list[str]:
        """The status line, most important first: the cell, its state or radius, CBMC,
        precision per test set, the closed-loop outcome."""
        meaning = self.meaning()
        parts = [self.title]
        if meaning.kind in ("no_ball", "outside_invariant"):
            parts.append(f"{meaning.label}: {meaning.reason}")
        else:
            parts.append(f"radius {units.radius(self.radius, self.certified)}")
        parts.append(cbmc_verdict(self.cbmc))
        if meaning.kind not in ("no_ball", "outside_invariant"):
            for name, s in self.precision.items():
                parts.append(f"precision {name} "
                             + ("no test percepts" if s.value is None and not s.stored
                                else f"{units.percent(_share(s))} of {_count(s)}"))
        loop = [f"{traj.LABELS.get(mode, mode)} {int(t.unsafe.sum())} of {len(t.unsafe)} unsafe"
                for mode, t in self.trajectories.items()]
        if loop:
            parts.append("closed loop: " + ", ".join(loop))
        elif not self.trajectories_ready:
            parts.append("closed loop: computing...")
        return parts

    def fix(self) -> str:
        """What would give the cell a ball ("" when it has one)."""
        meaning = self.meaning()
        return meaning.fix if meaning.kind == "no_ball" else ""

    def summary(self) -> list[tuple[str, str]]:
        """(label, value) rows of the cell's numbers, formatted for people."""
        b = self.bounds
        rows = [
            ("cell", f"{tuple(self.index)}"),
            ("y", units.interval(*b["y"], "m")),
            ("theta", units.interval(*b["theta"], "deg")),
            ("A", _matrix(self.A)),
            ("b", "[" + ", ".join(f"{v:+.4f}" for v in self.b) + "]"),
            ("invariant / norm", f"{self.invariant}{self.form_text} / {self.norm}"),
            *((("invariant set", self.formula),) if self.formula else ()),
            ("radius (certified)", units.radius(self.radius, self.certified)),
            ("radius estimate", units.radius(self.radius_estimate)),
        ]
        invariant_set = self.cell.raw.get("invariant_set")
        if invariant_set:
            rows.append(("invariant set", invariant_set_text(invariant_set)))
        diagnostics = self.cell.diagnostics()
        for key, label in DIAGNOSTICS.items():
            if diagnostics.get(key) is not None:
                rows.append((label, _diagnostic_text(key, diagnostics[key])))
        cert = self.cell.certificate
        if isinstance(cert, Mapping):
            parts = [str(cert.get("status", cert.get("method", "")))]
            if cert.get("lower_bound") is not None:
                parts.append(
                    f"r* in [{units.number(cert['lower_bound'])}, "
                    f"{units.number(cert.get('upper_bound'))}]"
                )
            if cert.get("boxes") is not None:
                parts.append(f"{cert['boxes']} boxes")
            rows.append(("certificate", ", ".join(p for p in parts if p)))
        if isinstance(self.cell.branches, Mapping):
            for name, branch in self.cell.branches.items():
                if isinstance(branch, Mapping) and "radius" in branch:
                    rows.append(
                        (
                            f"branch {name}",
                            f"{branch.get('status', '')}, radius "
                            + units.radius(branch.get("radius")),
                        )
                    )
        if self.train_count is not None and self.train_count != diagnostics.get("n_train"):
            rows.append(("training samples in the cell", str(self.train_count)))
        cbmc = self.cbmc or {}
        result = cbmc.get("result", "not run")
        seconds = cbmc.get("seconds")
        rows.append(("CBMC", f"{result}" + (f" in {seconds:.1f} s" if seconds else "")))
        if cbmc.get("counterexample"):
            rows.append(("counterexample", state_text(cbmc["counterexample"])))
        ball = self.meaning().kind not in ("no_ball", "outside_invariant")
        for name, s in self.precision.items():
            stored = s.stored or {}
            value = s.value
            if not ball:  # nothing is promised: no share to be inside of (never "0 %")
                rows.append((f"precision {name}", (f"none: {self.meaning().label} "
                             f"({s.n} test percepts in the cell)")))
                continue
            text = "no samples" if value is None else f"{units.percent(value)} of {s.n}"
            if s.failed:
                text += f" ({s.failed} perception failures)"
            if stored.get("value") is not None:
                text += f"; abstraction.json: {units.percent(float(stored['value']))}"
            rows.append((f"precision {name}", text))
        for mode, t in self.trajectories.items():
            rows.append(
                (
                    f"trajectories {mode}",
                    f"{int(t.unsafe.sum())} of {len(t.unsafe)} reach the unsafe set",
                )
            )
        if not self.trajectories_ready:
            rows.append(("trajectories", "computing..."))
        return rows

    def verdict_html(self, title: bool = True) -> str:
        """The status line as HTML (escaped): bold cell, grey for a cell without a ball."""
        import html

        parts = self.verdict()
        if not title:
            parts = parts[1:]
        grey = self.meaning().kind in ("no_ball", "outside_invariant")
        head = (f"<b>{html.escape(parts[0])}</b> · " if title else "") + " · ".join(
            html.escape(p) for p in parts[1 if title else 0:])
        fix = self.fix()
        style = "background:#ececec;color:#444" if grey else "background:#eef6ee"
        return (f"<div class='explorer-verdict' data-state='{self.meaning().kind}' "
                f"style='{style};padding:3px 6px;margin-bottom:3px'>{head}"
                + (f"<br><small>What would certify it: {html.escape(fix)}</small>" if fix else "")
                + "</div>")

    def html_table(self, title: bool = True) -> str:
        """The status line, then the summary as a small HTML table (escaped) in a
        collapsible block."""
        import html

        body = "".join(
            f"<tr><th style='text-align:left;padding-right:1em'>{html.escape(k)}</th>"
            f"<td style='font-family:monospace'>{html.escape(v)}</td></tr>"
            for k, v in self.summary()
        )
        return (
            f"<div class='explorer-cell' data-cell='{'_'.join(map(str, self.index))}'>"
            + self.verdict_html(title)
            + evidence_html(self.evidence)
            + f"<details open><summary>details</summary><table>{body}</table></details></div>"
        )

    def markdown(self, table: bool = True) -> str:
        """The status line in bold, then (``table``) the summary as a table."""
        parts = self.verdict()
        lines = [f"**{parts[0]}** · " + " · ".join(parts[1:])]
        if self.fix():
            lines += ["", f"*What would certify it:* {self.fix()}"]
        if table:
            lines += ["", "| | |", "|---|---|"]
            lines += [f"| {k} | `{v}` |" for k, v in self.summary()]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able numbers of the view (no images)."""
        return {
            "system": self.system,
            "index": list(self.index),
            "bounds": {k: list(v) for k, v in self.bounds.items()},
            "A": self.A.tolist(),
            "b": self.b.tolist(),
            "radius": radius_to_json(self.radius),
            "radius_estimate": radius_to_json(self.radius_estimate),
            "certified": self.certified,
            "cbmc": self.cbmc,
            "precision": {
                n: {"value": s.value, "n": s.n, "failed": s.failed}
                for n, s in self.precision.items()
            },
            "trajectories": {
                m: {"n": len(t.unsafe), "unsafe": int(t.unsafe.sum())}
                for m, t in self.trajectories.items()
            },
        }


def _share(s: CellSamples) -> float | None:
    """The samples' share inside the ball, else the abstraction's stored one."""
    if s.value is not None:
        return s.value
    stored = (s.stored or {}).get("value")
    return None if stored is None else float(stored)


def _count(s: CellSamples) -> int:
    return s.n if s.n else int((s.stored or {}).get("n", 0))


def caption_mark(inside: bool, has_ball: bool) -> tuple[str, str]:
    """(word, colour) of an image caption: green "in ball", red "outside the ball", or
    neutral grey where the cell has no ball to be inside of (no CNN failure)."""
    if not has_ball:
        return "no ball to test", "#666666"
    return ("in ball", "#2ca02c") if inside else ("outside the ball", "#d62728")


Listener = Callable[[CellView], None]
"""A view told of a cell (``CellExplorer.subscribe`` and its kin)."""


# Regression diagnostics shown in the panel (all keys stay in ``CellRecord.raw``).
DIAGNOSTICS = {
    "n_train": "training pairs (regression)",
    "r2": "R^2 (d, psi)",
    "residual_std": "residual std (d, psi)",
    "train_coverage": "training pairs in the ball",
    "reason": "note",
}


def _matrix(a: np.ndarray) -> str:
    return "[" + "; ".join(" ".join(f"{v:+.3f}" for v in row) for row in a) + "]"


def _diagnostic_text(key: str, value: Any) -> str:
    if key == "reason":
        return note_text(str(value))
    if key == "train_coverage" and isinstance(value, float):
        return units.percent(value)
    return units.number(value)


_THETA_IN_RAD = re.compile(r"theta=([-+]?\d*\.?\d+(?:[eE][-+]?\d+)?)")


def note_text(note: str) -> str:
    """A note of abstraction.json for people: its states' theta in degrees (the engine
    writes radians)."""
    return _THETA_IN_RAD.sub(lambda m: f"theta={units.degrees(float(m.group(1)))}", note)


def state_text(value: Any) -> str:
    """A state or counterexample record: y in m, theta in deg, other numbers plain."""
    if not isinstance(value, Mapping):
        return units.number(value)
    parts = []
    for key, item in value.items():
        if key == "theta" and isinstance(item, (int, float)):
            parts.append(f"theta {units.degrees(float(item))}")
        elif key in ("x", "y") and isinstance(item, (int, float)):
            parts.append(f"{key} {units.metres(float(item))}")
        else:
            parts.append(f"{key} {units.number(item)}")
    return ", ".join(parts)


def form_text(document: Mapping[str, Any]) -> str:
    """" sublevel, c = 0.452" for a sublevel-form abstraction (" certificate poly4, c =
    1.002" with a certificate's V); "" for the paper's form."""
    from explorer.abstraction.invariant_form import form_from_json

    form = form_from_json(dict(document))
    return f" {form.label()}" if form.sublevel else ""


def certificate_formula(document: Mapping[str, Any]) -> str:
    """"Inv = {x in D : V(x) <= c}, V = ..., where ..." for an abstraction made with a
    certificate; "" for any other."""
    from explorer.abstraction.synthesis.readable import abstraction_formula

    formula = abstraction_formula(document)
    return "" if formula is None else f"Inv = {{x in D : V(x) <= c}}, {formula}"


def invariant_set_text(entry: Mapping[str, Any]) -> str:
    """The cell's place in Inv_c, in words (sublevel form)."""
    if entry.get("status") == "outside":
        return "outside the invariant (no state of the cell lies in Inv_c)"
    share = 100 * float(entry.get("share", 0.0))
    return "inside Inv_c" if entry.get("status") == "inside" else f"{share:.0f} % of the cell in Inv_c"
