"""Keep the notebooks in git without outputs, except the cells whose output nbval checks.

    python nbconfig/strip_outputs.py notebooks/*.ipynb            # strip in place
    python nbconfig/strip_outputs.py --check notebooks/*.ipynb    # exit 1 if any needs it
    python nbconfig/strip_outputs.py --execute notebooks/*.ipynb  # run at the ci scale,
                                                                  # then strip
A cell keeps its outputs (and an execution count, which nbval needs to compare them) only
when its source starts with ``# NBVAL_CHECK_OUTPUT``; those
saved outputs are what ``pytest --nbval-lax`` compares (after the rules in
``nbval_sanitize.cfg``). ``--execute`` refreshes them: it runs each notebook top to bottom
with ``EXPLORER_NOTEBOOK_SCALE=ci`` (the scale the tests use) in a scratch study folder.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import nbformat

MARK = "# NBVAL_CHECK_OUTPUT"


def checked(cell) -> bool:
    return cell.cell_type == "code" and cell.source.lstrip().startswith(MARK)


def strip(nb) -> bool:
    """Strip outputs in place; True when something changed."""
    changed = False
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        keep = checked(cell)
        if not keep and (cell.outputs or cell.execution_count is not None):
            cell.outputs, cell.execution_count = [], None
            changed = True
        if keep and cell.outputs and cell.execution_count is None:
            # nbval skips comparing a cell it thinks was never run ("unrun reference cell
            # has outputs"): a checked cell keeps an execution count.
            cell.execution_count = 1
            changed = True
        for key in ("execution", "collapsed", "scrolled"):
            if key in cell.metadata:
                del cell.metadata[key]
                changed = True
    for key in ("widgets",):
        if key in nb.metadata:
            del nb.metadata[key]
            changed = True
    return changed


def execute(nb, path: Path) -> None:
    from nbclient import NotebookClient

    with tempfile.TemporaryDirectory() as scratch:
        os.environ["EXPLORER_NOTEBOOK_SCALE"] = "ci"
        os.environ.setdefault("EXPLORER_STUDY_DIR", scratch)
        NotebookClient(
            nb,
            timeout=900,
            kernel_name="python3",
            resources={"metadata": {"path": str(path.parent)}},
        ).execute()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("notebooks", nargs="+", type=Path)
    parser.add_argument("--check", action="store_true", help="only report, change nothing")
    parser.add_argument("--execute", action="store_true", help="run at ci scale first")
    args = parser.parse_args(argv)
    dirty = []
    for path in args.notebooks:
        nb = nbformat.read(path, as_version=4)
        if args.execute:
            execute(nb, path)
        if strip(nb) or args.execute:
            dirty.append(path)
            if not args.check:
                nbformat.write(nb, path)
    if args.check and dirty:
        print("outputs to strip in: " + ", ".join(map(str, dirty)))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
