"""The per-cell CBMC table (text and Markdown) of an abstraction that ``verify`` has checked."""

from __future__ import annotations

from typing import Any


def _fmt(value: Any, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def rows(doc: dict[str, Any], cells: list[dict[str, Any]] | None = None) -> list[list[str]]:
    out = []
    for cell in cells if cells is not None else doc["cells"]:
        record = cell.get("cbmc")
        if not record:
            continue
        cex = record.get("counterexample") or {}
        (ylo, yhi), (tlo, thi) = cell["bounds"]["y"], cell["bounds"]["theta"]
        state = cex.get("state")
        percept = cex.get("percept")
        out.append([
            ",".join(str(k) for k in cell["index"]),
            f"[{ylo:.3g}, {yhi:.3g}]",
            f"[{tlo:.3g}, {thi:.3g}]",
            _fmt(cell.get("radius")),
            record.get("result", "-") + (f" ({len(record['subboxes'])} sub-boxes)"
                                         if record.get("subboxes") else ""),
            record.get("property") or "-",
            _fmt(record.get("seconds"), 3),
            _fmt(record.get("cpu_seconds"), 3),
            f"y={state[1]:.5g} th={state[2]:.5g}" if state else "-",
            f"d={percept[0]:.5g} psi={percept[1]:.5g}" if percept else "-",
            f"{cex['replay']} ({cex.get('cause')})" if cex.get("replay") else "-",
        ])
    return out


HEADER = ["cell", "y", "theta", "radius", "result", "property", "seconds", "CPU s", "cex state",
          "cex percept", "replay"]


def text_table(doc: dict[str, Any], cells: list[dict[str, Any]] | None = None) -> str:
    body = rows(doc, cells)
    widths = [max(len(h), *(len(r[k]) for r in body)) if body else len(h)
              for k, h in enumerate(HEADER)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(HEADER, widths))]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in body]
    return "\n".join(lines)


def markdown_table(doc: dict[str, Any], cells: list[dict[str, Any]] | None = None) -> str:
    body = rows(doc, cells)
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines)


def summary_lines(summary: dict[str, Any]) -> list[str]:
    counts = ", ".join(f"{k} {v}" for k, v in sorted(summary["counts"].items()))
    return [
        (f"CBMC {summary.get('cbmc', '?')}, SAT back end {summary.get('backend', '?')}, "
        f"encoding {summary.get('encoding', '?')}"),
        (f"{summary['cells']} cells: {counts}; FAILED real {summary['failed_real']}, "
        f"artefact {summary['failed_artefact']}; failed property: "
        + (", ".join(f"{k} {v}" for k, v in sorted(summary.get("failed_property", {}).items()))
           or "-")),
        (f"CBMC seconds per cell: median {_fmt(summary['seconds_median'], 3)}, max "
        f"{_fmt(summary['seconds_max'], 3)}, total {summary['seconds_total']:.1f}; wall "
        f"{summary['wall_seconds']:.1f} s with {summary['jobs']} jobs"),
        (f"CPU seconds per cell (CBMC + SAT solver): median "
        f"{_fmt(summary.get('cpu_seconds_median'), 3)}, max "
        f"{_fmt(summary.get('cpu_seconds_max'), 3)}, total "
        f"{summary.get('cpu_seconds_total') or 0.0:.1f}"),
    ]
