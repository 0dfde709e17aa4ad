"""The cell panel's envelope and witness rows: what ``CellView`` shows of ``Evidence``.

A cell's witnesses (``explorer corners``) come first, labelled as a targeted search: their
percepts were sought where the CNN is worst, so they are not uniform samples and no
precision number counts them. The envelope rows (``explorer envelope``) follow, one per
environment: decision, images used, images inside and the interval, with the cell's worst
environment named first. The text is written here once for the notebook's panel, the 3D
viewer's and the report.
"""

from __future__ import annotations

import html
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from explorer.report import units
from explorer.ui.evidence import Witness

TARGETED = ("a targeted search (explorer corners), not a uniform sample: no precision "
            "counts them")


@dataclass
class CellEvidence:
    """The envelope rows, the worst environment and the witnesses of one cell."""

    envelope: list[Mapping[str, Any]] = field(default_factory=list)
    worst: Mapping[str, Any] | None = None
    guarantee: str | None = None
    witnesses: list[Witness] = field(default_factory=list)
    images: list[np.ndarray | None] = field(default_factory=list)  # per witness


def witness_text(witness: Witness) -> str:
    """One witness in words: its place, percept, distance over the radius, environment,
    state and seed."""
    x, y, theta = witness.state
    objective = witness.objective
    where = ("perception failed" if witness.percept is None else
             f"percept d {units.metres(witness.percept[0])}, psi "
             f"{units.degrees(witness.percept[1])}")
    distance = ("" if objective is None else
                f"; distance / radius {objective:.3g} "
                + ("(outside the ball)" if witness.outside else "(inside the ball)"))
    if objective is not None and witness.outside and objective <= 1:
        distance = f"; distance / radius {objective:.3g} (outside the percept domain)"
    seed = witness.record.get("seed")
    jitter = witness.record.get("jitter")
    drawn = (f"seed {seed}" if seed is not None else
             "lighting jitter " + ", ".join(f"{u:+.2f}" for u in jitter) if jitter else
             "no seed")
    uniform = witness.uniform
    return (f"{witness.environment}: {where}{distance}; state x {units.metres(x)}, y "
            f"{units.metres(y)}, theta {units.degrees(theta)}; {drawn}; search render "
            f"{witness.record.get('render')} of {witness.search.get('renders')} "
            f"({witness.search.get('failures')} outside), uniform draws' worst "
            f"{units.number(uniform.get('worst'))} ({uniform.get('failures')} of "
            f"{uniform.get('renders')} outside)")


def envelope_text(row: Mapping[str, Any]) -> str:
    """One environment's envelope row: decision, images inside of used, the interval."""
    if row["decision"] == "no ball":
        return "no ball: nothing drawn (no precision to decide)"
    interval = ("" if row.get("lower") is None else
                f", interval [{units.percent(row['lower'])}, {units.percent(row['upper'])}]")
    return (f"{row['decision']}: {row['inside']} of {row['images']} images inside"
            f"{interval}")


def worst_text(worst: Mapping[str, Any]) -> str:
    if worst.get("environment") is None:
        return ("none (no certified ball)" if worst["decision"] == "no ball" else
                "none yet (no image drawn)")
    share = worst.get("share")
    return (f"{worst['environment']} ({worst['decision']}"
            + ("" if share is None else f", {units.percent(share)} inside") + ")")


def envelope_rows(evidence: CellEvidence) -> list[tuple[str, str]]:
    """(label, value) rows: the worst environment, then every environment's row."""
    rows = []
    if evidence.worst is not None:
        rows.append(("worst environment", worst_text(evidence.worst)))
    return rows + [(str(row["environment"]), envelope_text(row)) for row in evidence.envelope]


def evidence_html(evidence: CellEvidence | None) -> str:
    """The rows as an HTML block (escaped): the witnesses' box, then the envelope's."""
    if evidence is None or not (evidence.witnesses or evidence.envelope):
        return ""
    out = ""
    if evidence.witnesses:
        items = "".join(f"<li>{html.escape(witness_text(w))}</li>" for w in evidence.witnesses)
        out += (f"<div class='explorer-witnesses' style='background:#fdf0e6;padding:3px 6px;"
                f"margin-bottom:3px'><b>Corner witnesses</b>: <small>"
                f"{html.escape(TARGETED)}</small><ol style='margin:2px 0'>{items}</ol></div>")
    if evidence.envelope:
        body = "".join(
            f"<tr><th style='text-align:left;padding-right:1em'>{html.escape(label)}</th>"
            f"<td style='font-family:monospace'>{html.escape(value)}</td></tr>"
            for label, value in envelope_rows(evidence))
        out += (f"<div class='explorer-envelope'><b>Operating envelope</b><table>{body}</table>"
                + (f"<small>{html.escape(evidence.guarantee)}</small>"
                   if evidence.guarantee else "") + "</div>")
    return out


def evidence_markdown(evidence: CellEvidence | None) -> str:
    """The rows as markdown lines (the 3D viewer's panel)."""
    if evidence is None or not (evidence.witnesses or evidence.envelope):
        return ""
    lines = []
    if evidence.witnesses:
        lines += [f"**Corner witnesses**: {TARGETED}.", ""]
        lines += [f"{k + 1}. {witness_text(w)}" for k, w in enumerate(evidence.witnesses)]
        lines.append("")
    if evidence.envelope:
        lines += ["**Operating envelope**", "", "| | |", "|---|---|"]
        lines += [f"| {label} | {value} |" for label, value in envelope_rows(evidence)]
    return "\n".join(lines)
