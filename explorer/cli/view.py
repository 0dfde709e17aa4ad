"""``explorer view abstraction.json`` (or ``explorer view RUN_DIR``): the 3D viewer without
Jupyter, on 127.0.0.1.

Given an ``explorer run`` folder, it lists the run's abstractions and opens the finest V1
one (``--pick N`` or ``--pick "8x20 V2"`` for another; ``explorer.pipeline.run_index``).
Opens the abstraction, loads the test sets it records (``explorer precision`` writes their
paths into the document) or those given with ``--test NAME=DIR``, starts the viser viewer
on the loopback interface and prints its URL. The viewer's panel has what the notebook's
has: the test-set choice and its precision heatmap, the cell (a dropdown, previous/next,
"Go to cell" for the camera), the cell's numbers, the selected image, a time slider over
the closed-loop trajectories, "Run CNN in the loop" (render + the system's CNN, with
progress) and a legend (with ``--envelope`` / ``--corners``: the cell's envelope rows and
corner witnesses, checked to be of this abstraction); the scene shows the partition on the ground, the cell's samples,
the camera frustum and the trajectories.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from explorer.cli._common import add_system_argument
from explorer.errors import ExplorerError


def _parse_test(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    if not sep or not name.strip() or not path.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=DIR, got {text!r}")
    return name.strip(), Path(path.strip())


def _parse_cell(text: str) -> tuple[int, int]:
    try:
        i, j = (int(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected I,J (e.g. 3,4), got {text!r}") from None
    return i, j


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("abstraction", type=Path,
                        help="abstraction.json, or an explorer run folder (its run.json)")
    parser.add_argument(
        "--pick",
        default=None,
        metavar="N|LABEL",
        help="with a run folder: the abstraction to open, by its number in the printed "
        "list or its label (e.g. '8x20 V2'); default the finest V1",
    )
    parser.add_argument(
        "--test",
        type=_parse_test,
        action="append",
        default=[],
        metavar="NAME=DIR",
        help="a test set (samples folder or CSV); repeatable; default the "
        "test sets the abstraction records",
    )
    parser.add_argument(
        "--envelope",
        type=Path,
        default=None,
        metavar="DIR",
        help="an explorer envelope folder of this abstraction: each cell's envelope rows "
        "in the panel (and its maps in --report)",
    )
    parser.add_argument(
        "--corners",
        type=Path,
        default=None,
        metavar="DIR",
        help="an explorer corners folder of this abstraction: a cell's corner witnesses "
        "first in the panel",
    )
    parser.add_argument(
        "--port",
        type=int,
        default=8080,
        help="port to ask for (the next free one is taken if busy)",
    )
    parser.add_argument(
        "--cell",
        type=_parse_cell,
        default=None,
        metavar="I,J",
        help="cell shown first (default: the lowest precision)",
    )
    parser.add_argument(
        "--images",
        choices=("scene", "schematic", "none"),
        default="scene",
        help="camera images: PyBullet re-renders, schematic drawings, or none",
    )
    parser.add_argument(
        "--report",
        type=Path,
        default=None,
        metavar="OUT.html",
        help="also write a self-contained HTML report",
    )
    parser.add_argument(
        "--seconds",
        type=float,
        default=None,
        help="stop after this many seconds (default: run until Ctrl-C)",
    )
    add_system_argument(parser, default_from="the abstraction")



def main(args: argparse.Namespace) -> int:
    from explorer.pipeline.run_index import choose, is_run_folder, run_choices
    from explorer.ui.app import build_explorer
    from explorer.ui.viewer3d import Viewer3D

    path = args.abstraction
    if is_run_folder(path):
        choices = run_choices(path)
        chosen = choose(choices, args.pick)
        for k, choice in enumerate(choices, start=1):
            mark = "*" if choice is chosen else " "
            print(f"explorer view: {mark} {k} {choice.label}: {choice.path}")
        path = chosen.path
    elif args.pick is not None:
        raise ExplorerError(f"--pick chooses among a run folder's abstractions; {path} is a "
                            "file")
    explorer = build_explorer(path, args.test, args.images, system=args.system,
                              envelope=args.envelope, corners=args.corners)
    if not explorer.test_sets:
        print(
            "explorer view: no test samples found (pass --test NAME=DIR); showing the "
            "abstraction's numbers only"
        )
    viewer = Viewer3D(explorer.system, explorer=explorer, port=args.port)
    try:
        start = args.cell
        if start is None:
            from explorer.ui.report_html import pick_cells

            start = pick_cells(explorer, 1)[0]
        try:
            explorer.on_cell(*start)
        except ExplorerError as error:
            raise ExplorerError(f"--cell {start[0]},{start[1]}: {error}") from None
        if args.report is not None:
            from explorer.ui.report_html import write_report

            out = write_report(explorer, args.report, viewer=viewer)
            explorer.on_cell(*start)
            print(f"explorer view: wrote {out}", flush=True)
        print(
            f"explorer view: {explorer.system.name} {explorer.abstraction.partition_name} "
            f"{explorer.abstraction.invariant}, test sets "
            f"{', '.join(explorer.test_set_names) or 'none'}",
            flush=True,
        )
        print(f"explorer view: serving the 3D viewer at {viewer.url} (Ctrl-C to stop)", flush=True)
        deadline = None if args.seconds is None else time.monotonic() + args.seconds
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.2 if deadline is None else min(0.2, max(0.0, deadline - time.monotonic())))
    finally:
        viewer.close()
        explorer.close()  # no render thread may outlive the process's exit
    return 0
