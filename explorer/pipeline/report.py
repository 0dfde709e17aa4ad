"""The HTML report of ``explorer run``: paper-style heatmap grids and one table row per
abstraction. One self-contained file (figures inline as PNG), readable without Jupyter."""

from __future__ import annotations

import json
import statistics
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from explorer.abstraction.invariant_form import form_from_json
from explorer.abstraction.model import Abstraction
from explorer.closedloop.abstract import NOTES
from explorer.report.html import HtmlPage, escape, fmt, png_file_tag, table
from explorer.report.precision_maps import precision_grid_figure
from explorer.report.summary import abstraction_summary

MODE_WORDS = {
    "real": "the rendered camera image and the CNN in the loop (the real system)",
    "perfect": f"{NOTES['perfect']}: the true percept, the controller without perception error",
    "random": NOTES["random"],
    "adversarial": NOTES["adversarial"] + " (the abstraction's worst case)",
}
"""What each closed-loop mode runs, in plain words."""
COVERED_WORDS = ("covered: runs whose every step lies in a cell with a certified ball (the "
                 "runs the abstraction speaks for); V kept: V did not grow at a covered step, "
                 "vacuous where no step is covered")


def summarise(document: dict[str, Any] | Abstraction) -> dict[str, Any]:
    """Counts and medians of one abstraction, for the table (radius estimates of the cells
    with a ball only: a cell without one has no radius to estimate)."""
    a = Abstraction.load(document)
    finite = [c.radius for c in a.cells if c.radius is not None and c.radius < float("inf")]
    estimates = [c.radius_estimate for c in a.cells if c.has_ball
                 and c.radius_estimate is not None and c.radius_estimate < float("inf")]
    cbmc = [c.cbmc.get("result") for c in a.cells if c.cbmc]
    return {
        "cells": len(a.cells),
        **a.radius_counts(),
        "median_radius": statistics.median(finite) if finite else None,
        "median_estimate": statistics.median(estimates) if estimates else None,
        "precision": {k: v.get("value") for k, v in (a.data.get("precision") or {}).items()},
        "cbmc": {r: cbmc.count(r) for r in sorted(set(cbmc))},
    }


def loop_summary(folder: Path) -> list[str]:
    """The closed loop's outcome per mode in one line each: HTML list items."""
    summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    items = []
    for mode in summary["settings"]["modes"]:
        overall = summary["modes"][mode]["overall"]
        safe = overall["safe"]
        items.append(f"Closed loop, {escape(mode)} ({escape(MODE_WORDS.get(mode, mode))}): "
                     f"{safe['k']} of {safe['n']} runs safe ({_rate(safe)}); "
                     f"{overall['covered']} covered.")
    return items


def write_run_report(system: str, scale: str, abstractions: Sequence[dict[str, Any]],
                     out: Path, run_folder: Path | None = None,
                     test_design: dict[str, Any] | None = None) -> Path:
    """Write the report for the abstractions of a run (their ``abstraction`` JSON paths);
    ``run_folder``: where ``explorer view`` finds the run (its command is printed);
    ``test_design``: an adaptive run's record of its test sets (``run.json``'s), told in
    the summary."""
    from explorer.pipeline.adaptive import design_lines
    from explorer.systems import get_system

    models = [Abstraction.read(a["abstraction"]) for a in abstractions]
    title = get_system(system).title
    page = HtmlPage(f"explorer: {title} ({scale})", h1=title)
    page.note(f"explorer run {system} --scale {scale}, {datetime.now(UTC):%Y-%m-%d %H:%M UTC}. "
              "Precision: the share of test percepts inside their cell's certified safe ball "
              "(grey, hatched: no certified ball, so no precision).")
    items = [escape(line) for line in design_lines(test_design)] if test_design else []
    items += [item for a in models for item in abstraction_summary(a)]
    for entry in abstractions:
        if entry.get("closed_loop"):
            items += loop_summary(Path(entry["closed_loop"]))
    if run_folder is not None:
        items.append("Open the run in the 3D explorer: <code>explorer view "
                     f"{escape(str(run_folder))}</code> (the finest V1 abstraction; "
                     "<code>--pick N</code> for another).")
    page.heading("Summary").raw("<ul>" + "".join(f"<li>{i}</li>" for i in items) + "</ul>")
    rows = []
    for a in models:
        s = summarise(a)
        precision = ", ".join(
            f"{k}: {'n/a' if v is None else f'{100 * v:.1f} %'}{_design_mark(a, k)}"
            for k, v in s["precision"].items()
        )
        cbmc = ", ".join(f"{k} {v}" for k, v in s["cbmc"].items()) or "not run"
        rows.append([a.partition_name, escape(a.invariant), escape(form_from_json(a.data).label()),
                     str(s["cells"]), str(s["positive"]),
                     str(s["zero"]), str(s["inf"]), str(s["null"]), fmt(s["median_radius"], ".4f"),
                     fmt(s["median_estimate"], ".4f"), escape(precision), escape(cbmc)])
    page.heading("Abstractions").raw(table(
        ["partition", "invariant", "form", "cells", "r &gt; 0", "r = 0", "inf", "none",
         "median r", "median r&#770;", "precision", "CBMC"], rows, left=(2, 10, 11)))
    for invariant in sorted({a.invariant for a in models}):
        chosen = [a for a in models if a.invariant == invariant]
        tests = sorted({k for a in chosen for k in a.data.get("precision", {})})
        if not tests:
            continue
        fig = precision_grid_figure(chosen, tests)
        page.heading(f"Precision heatmaps, {invariant}").figure(
            fig, f"precision heatmaps {invariant}", style="max-width:100%")
    for entry in abstractions:
        if entry.get("closed_loop"):
            page.raw("\n".join(closed_loop_section(Path(entry["closed_loop"]))))
    return page.write(out)


def _design_mark(abstraction: Abstraction, name: str) -> str:
    """" (adaptive images)" after a precision measured on an adaptive test set (no
    uniform estimate: the summary says why), else nothing."""
    entry = (abstraction.data.get("precision") or {}).get(name) or {}
    return " (adaptive images)" if entry.get("design") else ""


def _rate(entry: dict[str, Any] | None) -> str:
    if not entry or entry.get("rate") is None:
        return "–"
    lo, hi = entry["ci95"]
    return (f"{100 * entry['rate']:.1f} % <span class='note'>[{100 * lo:.1f}, "
            f"{100 * hi:.1f}]</span>")


def closed_loop_section(folder: Path) -> list[str]:
    """The closed-loop results of ``explorer loop`` (``folder``): a table per mode and
    environment, the unsafe real runs by reason, the safety heatmaps and trajectories."""
    summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    a, settings = summary["abstraction"], summary["settings"]
    parts = [
        f"<h2>Closed loop, {a['partition']} {a['invariant']}</h2>",
        (f"<p class='note'>{settings['steps']} steps from {settings['samples']} states per cell "
        f"(abstract modes) and {settings['real_samples']} per cell and environment in "
        f"{len(settings['real_cell_keys']) or 'no'} cells (real loop: render + CNN; "
        f"environments {escape(', '.join(settings['environments']) or '–')}). Safe: "
        f"never in the unsafe set; {COVERED_WORDS}. Brackets: Wilson 95 % intervals. "
        f"{escape(summary['conventions']['flagged_percepts'])}.</p>"),
        ("<table><tr><th>mode</th><th>env</th><th>runs</th><th>safe</th><th>in partition</th>"
        "<th>covered</th><th>safe | covered</th><th>V kept</th><th>percepts in balls</th>"
        "<th>flagged steps</th></tr>"),
    ]
    parts.insert(2, "<ul class='note'>" + "".join(
        f"<li>{escape(m)}: {escape(MODE_WORDS.get(m, m))}</li>" for m in settings["modes"])
        + "</ul>")
    for mode in settings["modes"]:  # the order asked for (the JSON's keys are sorted)
        entry = summary["modes"][mode]
        steps = entry["steps"]
        vacuous = steps.get("certified", 0) + steps.get("everywhere", 0) == 0
        rows = [("all", entry["overall"], entry["steps"]["flagged"])]
        rows += [(env, e, e.get("flagged", 0)) for env, e in entry.get("environments", {}).items()
                 if len(entry.get("environments", {})) > 1]
        for env, r, flagged in rows:
            parts.append(
                f"<tr><td class='l'>{mode}</td><td class='l'>{escape(env)}</td>"
                f"<td>{r['n']}</td><td>{_rate(r['safe'])}</td><td>{_rate(r['in_partition'])}</td>"
                f"<td>{r['covered']}</td><td>{_rate(r['safe_covered'])}</td>"
                f"<td>{'vacuous (no covered step)' if vacuous else _rate(r['v_kept'])}</td>"
                f"<td>{_rate(r.get('in_balls'))}</td>"
                f"<td>{flagged if mode == 'real' else '–'}</td></tr>"
            )
    parts.append("</table>")
    for mode in settings["modes"]:
        inv = summary["modes"][mode].get("invariant_set")
        if inv:  # sublevel form: the claim is about runs that start in Inv_c
            parts.append(
                f"<p>{mode}: {inv['start_in_invariant']} runs start in Inv_c (c = "
                f"{inv['level']:.4g}); of those, stay in Inv_c and safe {_rate(inv['stay_safe'])}, "
                f"every percept in its ball {_rate(inv['in_balls'])}, covered end to end "
                f"{_rate(inv['covered'])}; covered runs that stay in Inv_c and safe "
                f"{_rate(inv['covered_stay_safe'])}.</p>")
    failures = summary.get("real_failures") or []
    if "real" in summary["modes"]:
        reasons: dict[str, int] = {}
        for f in failures:
            reasons[f["reason"]] = reasons.get(f["reason"], 0) + 1
        text = ", ".join(f"{k.replace('_', ' ')}: {v}" for k, v in sorted(reasons.items()))
        parts.append(f"<p>Real runs that reached the unsafe set: {len(failures)}"
                     + (f" ({escape(text)})" if text else "") + ".</p>")
    images = [folder / name for name in summary["files"]["heatmaps"].values()]
    images.append(folder / summary["files"]["plot"])
    for image in images:
        if image.is_file():
            parts.append(png_file_tag(image, style="max-width:49%"))
    return parts
