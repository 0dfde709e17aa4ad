"""``abstraction.json``: read, validate against the packaged JSON Schema, write atomically.

The schema lives in ``explorer/schemas/abstraction.schema.json`` (package data). Every file
the abstraction commands write goes through :func:`write_abstraction`, which validates first,
so a file on disk always matches the schema. Writes are atomic (temporary file + rename) and
deterministic (sorted keys; NaN is refused: radii use the string "inf" and null).
"""

from __future__ import annotations

import json
import os
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

from explorer.errors import ExplorerError

SCHEMA_NAME = "abstraction.schema.json"


@cache
def schema() -> dict[str, Any]:
    """The JSON Schema of ``abstraction.json`` (draft 2020-12)."""
    text = resources.files("explorer").joinpath("schemas", SCHEMA_NAME).read_text("utf-8")
    return json.loads(text)


def validation_errors(document: Any) -> list[str]:
    """Every schema violation of a document, as 'path: message' lines (empty when valid)."""
    import jsonschema

    validator = jsonschema.Draft202012Validator(schema())
    errors = sorted(validator.iter_errors(document), key=lambda e: list(e.absolute_path))
    return [f"{'/'.join(str(p) for p in e.absolute_path) or '<root>'}: {e.message}"
            for e in errors]


def validate(document: Any, what: str = "abstraction") -> None:
    """Raise ExplorerError listing the first few schema violations, if any."""
    errors = validation_errors(document)
    if errors:
        shown = "; ".join(errors[:5])
        more = f" (and {len(errors) - 5} more)" if len(errors) > 5 else ""
        raise ExplorerError(f"{what} does not match {SCHEMA_NAME}: {shown}{more}")


def write_abstraction(path: str | os.PathLike, document: dict[str, Any]) -> Path:
    """Validate and write ``document`` to ``path`` atomically; returns the path."""
    from explorer.samples import write_json

    validate(document, "the abstraction to write")
    path = Path(path)
    try:
        write_json(path, document)
    except ValueError as error:  # NaN or infinity somewhere
        raise ExplorerError(f"cannot write {path}: {error}") from None
    return path


def read_abstraction(path: str | os.PathLike, *, check: bool = True) -> dict[str, Any]:
    """The document in ``path``, validated unless ``check`` is False."""
    path = Path(path)
    if not path.is_file():
        raise ExplorerError(f"no abstraction file at {path}")
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ExplorerError(f"{path} is not readable JSON: {error}") from None
    if check:
        validate(document, str(path))
    return document
