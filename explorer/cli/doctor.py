"""``explorer doctor``: what is installed and working, with versions.

Imports only ``explorer.doctor``, whose checks import each library inside a check, so a
broken part shows up as one FAILED line instead of a crash.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def main(args: argparse.Namespace) -> int:
    from explorer.doctor import SETUP_COMMAND, all_required_ok, check_all

    components = check_all()
    ok = all_required_ok(components)
    if getattr(args, "json", False):
        report = [asdict(component) | {"ok": component.ok} for component in components]
        print(json.dumps({"ok": ok, "components": report}, indent=2))
    else:
        for component in components:
            print(component.line())
        print(
            "all required components work" if ok else f"some parts are missing: run {SETUP_COMMAND}"
        )
    return 0 if ok else 1
