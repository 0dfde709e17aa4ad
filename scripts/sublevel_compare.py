"""Invariant forms side by side on one case study (measured in docs/extensions.md and
docs/certificates.md).

    python scripts/sublevel_compare.py --decrease D/abstraction.json --sublevel S.json \
        --test all_fields --loop LOOPDIR --png docs/results/sublevel_agbot.png
    python scripts/sublevel_compare.py --sublevel S.json --certificate C.json \
        --test all_fields --loop LOOPDIR --png docs/results/certificate_agbot.png

``--decrease``: an evaluated abstraction of the paper's form (precision and CBMC results
written by ``explorer precision`` / ``explorer verify``); ``--sublevel``: the same for
``--form sublevel``; ``--certificate``: the same for ``--certificate`` (any two or all
three); ``--loop``: an ``explorer loop`` folder whose real runs are judged by every
abstraction (``closedloop.invariant_set.rescore``: the runs are not rendered again).
Prints one Markdown table and writes a PNG with the heatmaps and the last one's radii.
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from explorer.abstraction.invariant_form import form_from_json
from explorer.abstraction.model import Abstraction, parse_radius, read_abstraction


def cell_counts(doc: dict[str, Any]) -> dict[str, int]:
    out = Counter()
    for cell in doc["cells"]:
        r = parse_radius(cell.get("radius"))
        if (cell.get("invariant_set") or {}).get("status") == "outside":
            out["outside"] += 1
        elif r is None or r <= 0:
            out["no_ball"] += 1
        elif np.isinf(r):
            out["inf"] += 1
        else:
            out["finite"] += 1
    return dict(out)


def cbmc_counts(doc: dict[str, Any]) -> str:
    results = Counter()
    failed = Counter()
    for cell in doc["cells"]:
        record = cell.get("cbmc")
        if not record or record["result"] == "SKIPPED":
            continue
        results[record["result"]] += 1
        if record["result"] == "FAILED":
            cex = record.get("counterexample") or {}
            failed[f"{record.get('property')} {cex.get('replay', '?')}"] += 1
    text = ", ".join(f"{k} {v}" for k, v in sorted(results.items())) or "not run"
    if failed:
        text += " (FAILED: " + ", ".join(f"{k} {v}" for k, v in sorted(failed.items())) + ")"
    return text


def loop_rates(doc: dict[str, Any], loop: Path) -> str:
    from explorer.closedloop.balls import CERTIFIED, EVERYWHERE, Balls
    from explorer.closedloop.invariant_set import invariant_set_rates, rescore
    from explorer.closedloop.trajectories import read_trajectories
    from explorer.systems import get_system

    runs = read_trajectories(loop / "trajectories.npz").get("real")
    if runs is None:
        return "no real runs"
    system = get_system(doc["system"])
    balls = Balls.from_abstraction(doc)
    runs = rescore(runs, balls, system)
    sub = invariant_set_rates(runs, balls)
    if sub is not None:
        return (f"{sub['start_in_invariant']} of {len(runs)} start in Inv_c; of those "
                f"{sub['stay_safe']['k']} stay in Inv_c and safe, "
                f"{sub['in_balls']['k']} keep every percept in its ball, "
                f"{sub['covered']['k']} covered end to end "
                f"(of which {sub['covered_stay_safe']['k']} stay in Inv_c and safe)")
    certified = ((runs.status == CERTIFIED) | (runs.status == EVERYWHERE)).all(axis=1)
    covered = certified & runs.in_ball.all(axis=1)
    safe = ~runs.unsafe
    return (f"{len(runs)} runs, {int(safe.sum())} safe; {int(runs.in_ball.all(axis=1).sum())} "
            f"keep every percept in its ball; {int(covered.sum())} covered end to end "
            f"(of which {int((covered & safe).sum())} safe)")


def row(label: str, doc: dict[str, Any], test: str, loop: Path | None) -> list[str]:
    counts = cell_counts(doc)
    prec = doc.get("precision", {}).get(test, {})
    value = prec.get("value")
    shown = "n/a" if value is None else f"{100 * value:.1f} % of {prec.get('n', 0)}"
    if "outside_invariant" in prec:
        shown += f" ({prec['outside_invariant']} pairs outside Inv_c, not counted)"
    return [
        label,
        f"{counts.get('finite', 0) + counts.get('inf', 0)} ({counts.get('inf', 0)} inf)",
        str(counts.get("no_ball", 0)),
        str(counts.get("outside", 0)),
        shown,
        cbmc_counts(doc),
        loop_rates(doc, loop) if loop else "-",
    ]


def draw_radii(ax: Any, doc: dict[str, Any]) -> Any:
    """Each cell coloured by its certified radius (the ring pattern of the sublevel form)."""
    import math

    import matplotlib as mpl
    from matplotlib.patches import Rectangle

    from explorer.report.heatmap import finish_axes
    from explorer.report.precision_maps import draw_level_set

    finite = [r for c in doc["cells"] if (r := parse_radius(c.get("radius"))) is not None
              and math.isfinite(r)]
    colours = mpl.colormaps["Blues"]
    normaliser = mpl.colors.Normalize(vmin=0.0, vmax=max(finite, default=1.0))
    for cell in doc["cells"]:
        (ylo, yhi), (tlo, thi) = cell["bounds"]["y"], cell["bounds"]["theta"]
        r = parse_radius(cell.get("radius"))
        hatch = None
        if (cell.get("invariant_set") or {}).get("status") == "outside":
            face, hatch = "#dde6f0", "xx"
        elif r is None or r <= 0:
            face = "white"
        elif math.isinf(r):
            face = "#08306b"
        else:
            face = colours(normaliser(r))
        ax.add_patch(Rectangle((ylo, math.degrees(tlo)), yhi - ylo, math.degrees(thi - tlo),
                               facecolor=face, edgecolor="#999999", linewidth=0.4,
                               hatch=hatch))
    draw_level_set(ax, doc)
    finish_axes(ax, doc["partition"]["domain"])
    mappable = mpl.cm.ScalarMappable(norm=normaliser, cmap=colours)
    mappable.set_array(np.array([]))
    return mappable


def write_png(docs: list[tuple[str, dict[str, Any]]], test: str, path: Path) -> None:
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from explorer.report.precision_maps import draw_precision, heatmap_title
    from explorer.samples import atomic_write_bytes

    fig = Figure(figsize=(16.0, 4.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = []
    for k, (label, doc) in enumerate(docs):
        ax = fig.add_subplot(1, len(docs) + 1, k + 1)
        abstraction = Abstraction.load(doc)
        mappable = draw_precision(ax, abstraction, test)
        ax.set_title(f"{label}\n{heatmap_title(abstraction, test)}", fontsize=7)
        axes.append(ax)
    fig.colorbar(mappable, ax=axes, label="precision")
    ax = fig.add_subplot(1, len(docs) + 1, len(docs) + 1)
    radii = draw_radii(ax, docs[-1][1])
    ax.set_title(f"{docs[-1][0]}: certified radius per cell\n(navy: inf; white: no ball; "
                 "hatched: outside Inv_c)", fontsize=7)
    fig.colorbar(radii, ax=ax, label="radius (l2, percept units)")
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    atomic_write_bytes(path, buffer.getvalue())


def label(form: str, doc: dict[str, Any]) -> str:
    """The table's name of an abstraction: its form, with the level (and template)."""
    if form == "decrease":
        return "decrease (paper)"
    entry = doc.get("invariant_form") or {}
    template = (entry.get("certificate") or {}).get("template")
    level = form_from_json(doc).level
    return f"certificate {template}, c = {level:.4g}" if template else f"sublevel, c = {level:.4g}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for form in ("decrease", "sublevel", "certificate"):
        parser.add_argument(f"--{form}", type=Path, default=None)
    parser.add_argument("--test", required=True, help="precision test set name")
    parser.add_argument("--loop", type=Path, default=None, help="explorer loop folder")
    parser.add_argument("--png", type=Path, required=True)
    args = parser.parse_args()
    given = [(form, path) for form in ("decrease", "sublevel", "certificate")
             if (path := getattr(args, form)) is not None]
    if len(given) < 2:
        parser.error("give at least two of --decrease, --sublevel, --certificate")
    docs = [(label(form, doc), doc) for form, path in given
            for doc in [read_abstraction(path)]]
    print(f"| form | cells with a ball | no ball | outside Inv | precision ({args.test}) "
          "| CBMC | real closed loop |")
    print("|---|---|---|---|---|---|---|")
    for name, doc in docs:
        print("| " + " | ".join(row(name, doc, args.test, args.loop)) + " |")
    write_png(docs, args.test, args.png)
    print(f"\n(heatmaps: {args.png})")


if __name__ == "__main__":
    main()
