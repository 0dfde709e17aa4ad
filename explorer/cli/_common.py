"""Pieces that several commands share."""

from __future__ import annotations

from typing import Any

from explorer.errors import ExplorerError


def resolve_system(args_system: str | None, manifest: dict[str, Any]) -> str:
    from explorer.systems import get_system

    recorded = manifest.get("system")
    if isinstance(recorded, dict):
        recorded = recorded.get("name")
    if args_system is None and recorded is None:
        raise ExplorerError("the samples' manifest names no system: pass --system gem|agbot")
    if args_system is not None and recorded is not None and \
            get_system(args_system).name != get_system(recorded).name:
        raise ExplorerError(f"--system {args_system} disagrees with the samples' system "
                            f"{recorded}")
    return get_system(args_system or recorded).name


