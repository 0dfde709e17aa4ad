"""The HTML report of ``explorer run``: paper-style heatmap grids and one table row per
abstraction. One self-contained file (figures inline as PNG), readable without Jupyter."""

from __future__ import annotations

import base64
import html
import io
import json
import os
import statistics
import tempfile
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1250px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; border-bottom: 1px solid #ddd; margin-top: 1.5em; }
table { border-collapse: collapse; font-size: 0.85em; }
td, th { border: 1px solid #ddd; padding: 3px 8px; text-align: right; }
th { background: #f4f4f4; } td.l { text-align: left; }
.note { color: #666; font-size: 0.85em; }
"""


def _png(figure: Any) -> str:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode()


def summarise(document: dict[str, Any]) -> dict[str, Any]:
    """Counts and medians of one abstraction, for the table."""
    cells = document["cells"]
    radii = [c.get("radius") for c in cells]
    finite = [r for r in radii if isinstance(r, (int, float)) and not isinstance(r, bool)]
    estimates = [c.get("radius_estimate") for c in cells]
    estimates = [r for r in estimates if isinstance(r, (int, float))]
    cbmc = [c.get("cbmc", {}).get("result") for c in cells if c.get("cbmc")]
    return {
        "cells": len(cells),
        "positive": sum(1 for r in finite if r > 0),
        "zero": sum(1 for r in finite if r == 0),
        "inf": sum(1 for r in radii if r == "inf"),
        "null": sum(1 for r in radii if r is None),
        "median_radius": statistics.median(finite) if finite else None,
        "median_estimate": statistics.median(estimates) if estimates else None,
        "precision": {k: v.get("value") for k, v in document.get("precision", {}).items()},
        "cbmc": {r: cbmc.count(r) for r in sorted(set(cbmc))},
    }


def heatmap_grid(documents: Sequence[dict[str, Any]], test_names: Sequence[str]) -> Any:
    """Figure: one column per abstraction, one row per test set (the paper's Figure 8)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from explorer.abstraction.heatmap import draw_heatmap

    rows, cols = len(test_names), len(documents)
    with plt.ioff():
        fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.6 * rows), squeeze=False,
                                 constrained_layout=True)
        mappable = None
        for j, document in enumerate(documents):
            for i, name in enumerate(test_names):
                ax = axes[i][j]
                mappable = draw_heatmap(ax, document, name)
                ax.set_title(f"{document['partition']['name']} {document['invariant']}: {name}",
                             fontsize=9)
        if mappable is not None:
            fig.colorbar(mappable, ax=axes, shrink=0.7, label="precision")
    return fig


def write_run_report(system: str, scale: str, abstractions: Sequence[dict[str, Any]],
                     out: Path) -> Path:
    """Write the report for the abstractions of a run (their ``abstraction`` JSON paths)."""
    import matplotlib.pyplot as plt

    from explorer.systems import get_system

    documents = [json.loads(Path(a["abstraction"]).read_text()) for a in abstractions]
    title = get_system(system).title
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>explorer: {html.escape(title)} ({scale})</title><style>{_STYLE}</style>",
        "</head><body>",
        f"<h1>{html.escape(title)}</h1>",
        (f"<p class='note'>explorer run {html.escape(system)} --scale {html.escape(scale)}, "
        f"{datetime.now(UTC):%Y-%m-%d %H:%M UTC}. Precision: the share of test "
        "percepts inside their cell's certified safe ball (white: no safe ball).</p>"),
        ("<h2>Abstractions</h2><table><tr><th>partition</th><th>invariant</th><th>cells</th>"
        "<th>r &gt; 0</th><th>r = 0</th><th>inf</th><th>none</th><th>median r</th>"
        "<th>median r&#770;</th><th>precision</th><th>CBMC</th></tr>"),
    ]
    for document in documents:
        s = summarise(document)
        precision = ", ".join(
            f"{k}: {'n/a' if v is None else f'{100 * v:.1f} %'}" for k, v in s["precision"].items()
        )
        cbmc = ", ".join(f"{k} {v}" for k, v in s["cbmc"].items()) or "not run"
        parts.append(
            f"<tr><td>{document['partition']['name']}</td><td>{document['invariant']}</td>"
            f"<td>{s['cells']}</td><td>{s['positive']}</td><td>{s['zero']}</td>"
            f"<td>{s['inf']}</td><td>{s['null']}</td><td>{_fmt(s['median_radius'])}</td>"
            f"<td>{_fmt(s['median_estimate'])}</td><td class='l'>{precision}</td>"
            f"<td class='l'>{cbmc}</td></tr>"
        )
    parts.append("</table>")
    for invariant in sorted({d["invariant"] for d in documents}):
        chosen = [d for d in documents if d["invariant"] == invariant]
        tests = sorted({k for d in chosen for k in d.get("precision", {})})
        if not tests:
            continue
        fig = heatmap_grid(chosen, tests)
        parts.append(f"<h2>Precision heatmaps, {invariant}</h2><img src='{_png(fig)}' "
                     "style='max-width:100%'>")
        plt.close(fig)
    for entry in abstractions:
        if entry.get("closed_loop"):
            parts.extend(closed_loop_section(Path(entry["closed_loop"])))
    parts.append("</body></html>")
    out.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp = tempfile.mkstemp(dir=out.parent, suffix=".html.tmp")
    with os.fdopen(handle, "w") as f:
        f.write("\n".join(parts))
    os.chmod(tmp, 0o644)
    os.replace(tmp, out)
    return out


def _file_png(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode()


def _rate(entry: dict[str, Any] | None) -> str:
    if not entry or entry.get("rate") is None:
        return "–"
    lo, hi = entry["ci95"]
    return (f"{100 * entry['rate']:.1f} % <span class='note'>[{100 * lo:.1f}, "
            f"{100 * hi:.1f}]</span>")


def closed_loop_section(folder: Path) -> list[str]:
    """The closed-loop results of ``explorer loop`` (``folder``): a table per mode and
    environment, the unsafe real runs by reason, the safety heatmaps and trajectories."""
    summary = json.loads((folder / "summary.json").read_text())
    a, settings = summary["abstraction"], summary["settings"]
    parts = [
        f"<h2>Closed loop, {a['partition']} {a['invariant']}</h2>",
        (f"<p class='note'>{settings['steps']} steps from {settings['samples']} states per cell "
        f"(abstract modes) and {settings['real_samples']} per cell and environment in "
        f"{len(settings['real_cell_keys']) or 'no'} cells (real loop: render + CNN; "
        f"environments {html.escape(', '.join(settings['environments']) or '–')}). Safe: "
        "never in the unsafe set; covered: every step in a cell with a certified radius; "
        "V kept: V did not grow at a covered step. Brackets: Wilson 95 % intervals. "
        f"{html.escape(summary['conventions']['flagged_percepts'])}.</p>"),
        ("<table><tr><th>mode</th><th>env</th><th>runs</th><th>safe</th><th>in partition</th>"
        "<th>covered</th><th>safe | covered</th><th>V kept</th><th>percepts in balls</th>"
        "<th>flagged steps</th></tr>"),
    ]
    for mode in settings["modes"]:  # the order asked for (the JSON's keys are sorted)
        entry = summary["modes"][mode]
        rows = [("all", entry["overall"], entry["steps"]["flagged"])]
        rows += [(env, e, e.get("flagged", 0)) for env, e in entry.get("environments", {}).items()
                 if len(entry.get("environments", {})) > 1]
        for env, r, flagged in rows:
            parts.append(
                f"<tr><td class='l'>{mode}</td><td class='l'>{html.escape(env)}</td>"
                f"<td>{r['n']}</td><td>{_rate(r['safe'])}</td><td>{_rate(r['in_partition'])}</td>"
                f"<td>{r['covered']}</td><td>{_rate(r['safe_covered'])}</td>"
                f"<td>{_rate(r['v_kept'])}</td><td>{_rate(r.get('in_balls'))}</td>"
                f"<td>{flagged if mode == 'real' else '–'}</td></tr>"
            )
    parts.append("</table>")
    failures = summary.get("real_failures") or []
    if "real" in summary["modes"]:
        reasons: dict[str, int] = {}
        for f in failures:
            reasons[f["reason"]] = reasons.get(f["reason"], 0) + 1
        text = ", ".join(f"{k.replace('_', ' ')}: {v}" for k, v in sorted(reasons.items()))
        parts.append(f"<p>Real runs that reached the unsafe set: {len(failures)}"
                     + (f" ({html.escape(text)})" if text else "") + ".</p>")
    images = [folder / name for name in summary["files"]["heatmaps"].values()]
    images.append(folder / summary["files"]["plot"])
    for image in images:
        if image.is_file():
            parts.append(f"<img src='{_file_png(image)}' style='max-width:49%'>")
    return parts


def _fmt(value: float | None) -> str:
    return "–" if value is None else f"{value:.4f}"
