"""cert.json: a proven certificate as data any reader can evaluate, tied to its system.

    {"format": "explorer-certificate", "version": 1,
     "system_record": {"name", "source", "hash"},
     "certificate": {"expression", "level", "margin", "template", "parameters",
                     "share_of_domain", "domain", "claim", "proof": {"boxes", "seconds",
                     "status"}, "system_hash",
                     "objective": {"name", "value", and for radii and precision
                                   "partition", "norm", "samples": {"path", "hash"}}},
     "synthesis": {"seed", "history", "seconds",
                   "candidates": [...], "objective_seconds"},   (radii, precision only)
     "cbmc": {"result", "claim", "boxes": [...]}}   (explorer certificate --cbmc-boxes only)

``expression`` is Python text over the state names (``explorer.systems.python_backend``);
``system_hash`` is the digest of the system's definition that abstraction.json's
``system_record`` uses. ``objective`` says what chose this certificate among the proven
ones (``objective.choose_certificate``); ``synthesis.candidates`` holds every proven one's
share and objective value. Written atomically with sorted keys: a re-run gives the same bytes
but for ``proof.seconds``, ``synthesis.seconds`` and ``synthesis.objective_seconds``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from explorer.abstraction.synthesis.learner import Synthesis
from explorer.abstraction.synthesis.objective import check_objective
from explorer.abstraction.synthesis.templates import Candidate
from explorer.errors import ExplorerError
from explorer.samples import read_json_object, write_json
from explorer.systems import System, definition_hash, system_record
from explorer.systems.python_backend import evaluate_text, from_python

FORMAT = "explorer-certificate"
VERSION = 1
CLAIM = ("for every state x of the domain D with V(x) <= level, the next state "
         "x' = f(x, g(m*(x))) lies in D and V(x') <= (1 - margin) level; D lies inside the "
         "safe set")


@dataclass(frozen=True)
class Certificate:
    """A certificate read back: V (its terms), the level, the margin, the recorded entry."""

    candidate: Candidate
    level: float
    margin: float
    entry: dict[str, Any]


def certificate_document(system: System, found: Synthesis, seed: int) -> dict[str, Any]:
    """The cert.json document of a synthesis."""
    record = system_record(system)
    objective = dict(found.objective or {"name": "share", "value": float(found.share)})
    search: dict[str, Any] = {"seed": int(seed), "history": found.history,
                              "seconds": round(float(found.seconds), 3)}
    if "candidates" in objective:
        search["candidates"] = objective.pop("candidates")
        search["objective_seconds"] = objective.pop("seconds")
    return {
        "format": FORMAT,
        "version": VERSION,
        "system": system.name,
        "system_record": record,
        "certificate": {
            "expression": found.candidate.text(),
            "level": float(found.level),
            "margin": float(found.margin),
            "template": found.candidate.template,
            "parameters": found.candidate.parameter_dict(),
            "share_of_domain": float(found.share),
            "domain": {k: [float(lo), float(hi)] for k, (lo, hi) in system.domain.items()},
            "claim": CLAIM,
            "proof": {"status": found.check.status, "boxes": int(found.check.boxes),
                      "seconds": round(float(found.check.seconds), 3)},
            "system_hash": record["hash"],
            "objective": objective,
        },
        "synthesis": search,
    }


def write_certificate(path: str | Path, document: dict[str, Any]) -> Path:
    write_json(path, document)
    return Path(path)


def read_certificate(path: str | Path, system: System) -> Certificate:
    """The certificate of ``path`` for ``system``; one-line errors for another system, a
    changed definition, or a malformed file."""
    entry = certificate_entry(read_json_object(path), system, str(path))
    text = str(entry["expression"])
    parameters = tuple((str(k), float(v)) for k, v in entry["parameters"].items())
    candidate = Candidate(str(entry.get("template")), parameters, tuple(from_python(text)))
    _check_expression(path, text, candidate, system)
    return Certificate(candidate, float(entry["level"]), float(entry["margin"]), entry)


def certificate_entry(document: dict[str, Any], system: System, where: str) -> dict[str, Any]:
    """The ``certificate`` entry of a cert.json document, checked against ``system``'s
    definition hash (``where`` names the file in errors)."""
    if document.get("format") != FORMAT:
        raise ExplorerError(f"{where}: not a certificate file (format "
                            f"{document.get('format')!r}, expected {FORMAT!r})")
    entry = document.get("certificate")
    if not isinstance(entry, dict):
        raise ExplorerError(f"{where}: no 'certificate' object")
    recorded = str(entry.get("system_hash"))
    actual = definition_hash(system)
    if recorded != actual:
        named = (document.get("system_record") or {}).get("name", "?")
        raise ExplorerError(
            f"{where} was made for system {named!r} with definition hash {recorded[:16]}, but "
            f"system {system.name!r} here hashes to {actual[:16]}: another system or a changed "
            "definition; synthesize the certificate again")
    try:
        float(entry["level"]), float(entry["margin"]), str(entry["expression"])
        {str(k): float(v) for k, v in entry["parameters"].items()}
        if "objective" in entry:  # files written before objectives have none
            float(entry["objective"]["value"])
            check_objective(str(entry["objective"]["name"]))
    except (KeyError, TypeError, ValueError, AttributeError) as error:
        raise ExplorerError(f"{where}: malformed certificate ({error!r})") from None
    return entry


def _check_expression(path, text: str, candidate: Candidate, system: System) -> None:
    """The parsed terms and the text agree (numpy on a small grid of D)."""
    axes = tuple(system.domain)
    mesh = np.meshgrid(*[np.linspace(*system.domain[a], 9) for a in axes], indexing="ij")
    env = dict(zip(axes, mesh))
    if not np.allclose(candidate.values(env), evaluate_text(text, env), rtol=1e-12,
                       atol=1e-12):  # pragma: no cover - both read the same text
        raise ExplorerError(f"{path}: the expression does not read back consistently")
