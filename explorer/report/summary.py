"""The summary at the top of a report: what an abstraction proved, where, what failed and
why, in plain words (``explorer run``'s report and the notebook explorer's)."""

from __future__ import annotations

from typing import Any

from explorer.abstraction.invariant_form import form_from_json
from explorer.abstraction.model import Abstraction
from explorer.report import units
from explorer.report.cell_states import CAUSES, cbmc_verdict, cell_meanings
from explorer.report.html import escape


def _cell_name(cell: Any) -> str:
    return (f"cell {tuple(cell.index)} (y {units.interval(*cell.bounds['y'], 'm')}, "
            f"theta {units.interval(*cell.bounds['theta'], 'deg')})")


def abstraction_summary(a: Abstraction) -> list[str]:
    """What one abstraction proved, where, and what failed and why: HTML list items."""
    meanings = cell_meanings(a)
    balls = sum(m.kind != "no_ball" and m.kind != "outside_invariant" for m in meanings)
    name = f"{escape(a.partition_name)} {escape(a.invariant)} ({escape(form_from_json(a.data).label())})"
    items = [f"<b>{name}</b>: {balls} of {len(meanings)} cells have a certified safe ball."]
    items += certificate_items(a.data)
    causes: dict[str, int] = {}
    for m in meanings:
        if m.kind == "no_ball":
            causes[m.cause] = causes.get(m.cause, 0) + 1
    if causes:
        text = "; ".join(f"{n} {escape(CAUSES[c])}" for c, n in sorted(causes.items()))
        items.append(f"{sum(causes.values())} cells have no certified ball, which says nothing "
                     f"about the perception there: {text}.")
        if "zero_band" in causes:
            items.append("The sublevel form (explorer run --form sublevel) or a certificate "
                         "(--certificate auto) certifies cells where V = 0.")
    outside = sum(m.kind == "outside_invariant" for m in meanings)
    if outside:
        items.append(f"{outside} cells lie outside the invariant set Inv_c: nothing is "
                     "claimed there.")
    for test, entry in sorted((a.data.get("precision") or {}).items()):
        items.append(f"Precision on {escape(test)}: {escape(units.percent(entry.get('value')))} "
                     f"of {entry.get('n', 0)} test percepts lie in their cell's ball.")
    checked = [c for c in a.cells if c.cbmc and c.cbmc.get("result") not in (None, "not run")]
    if checked:
        counts: dict[str, int] = {}
        for c in checked:
            counts[c.cbmc["result"]] = counts.get(c.cbmc["result"], 0) + 1
        items.append(f"CBMC checked {len(checked)} cell{'s' if len(checked) > 1 else ''}: "
                     + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) + ".")
        for c in checked:
            if c.cbmc.get("result") == "FAILED":
                items.append(f"FAILED {escape(_cell_name(c))}: {escape(cbmc_verdict(c.cbmc))}.")
    return items


def certificate_items(document: dict[str, Any]) -> list[str]:
    """The certificate of an abstraction made with one, in words: its formula, level, share
    of D and proof (HTML list items; none for any other abstraction)."""
    from explorer.abstraction.synthesis.readable import abstraction_formula

    formula = abstraction_formula(document)
    if formula is None:
        return []
    entry = document["invariant_form"]["certificate"]
    proof = entry.get("proof") or {}
    return [f"The invariant set Inv = {{x in D : V(x) &lt;= c}} was found by "
            f"<code>explorer certificate</code> (template {escape(str(entry['template']))}) "
            f"and proven by interval branch and bound ({proof.get('boxes', '?')} boxes, "
            f"{float(proof.get('seconds', 0.0)):.2f} s): c = {float(entry['level']):.6g}, "
            f"{escape(units.percent(entry.get('share_of_domain')))} of D. "
            f"<code>{escape(formula.formula())}</code>"
            + (f", where {escape('; '.join(formula.where))}" if formula.where else "") + "."]
