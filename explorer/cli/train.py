"""``explorer train SYSTEM``: train the perception CNN of a system on rendered data.

Writes ``SYSTEM.pt`` (state_dict), ``SYSTEM.json`` (description, held-out errors) and
``SYSTEM_report.json`` (the full report) into ``--out``, and the report's pictures
(``perception_SYSTEM_loss.png``, ``_examples.png``, ``_scatter.png``) into ``--report``.

    explorer train gem                          # configs/perception/gem.json
    explorer train agbot --out explorer/weights --report docs    # the shipped weights
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from explorer.cli._common import add_system_argument, perception_system
from explorer.recorded_paths import recorded_command, recorded_path, run_relative


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_system_argument(parser, positional=True)
    parser.add_argument(
        "--config",
        default=None,
        help="training configuration JSON (default: configs/perception/"
        "SYSTEM.json, else the built-in defaults)",
    )
    parser.add_argument(
        "--data",
        default=None,
        help="training dataset folder from `explorer data` (default: render "
        "one from the configuration's 'data' section)",
    )
    parser.add_argument(
        "--test", default=None, help="held-out dataset folder (default: render one from 'test')"
    )
    parser.add_argument(
        "--out",
        default="runs/perception",
        help="folder for SYSTEM.pt and SYSTEM.json (default: %(default)s)",
    )
    parser.add_argument(
        "--report", default=None, help="folder for the report's pictures (default: --out)"
    )
    parser.add_argument(
        "--work",
        default=None,
        help="folder for rendered datasets (default: runs/perception-data; "
        "a dataset of the same configuration there is reused)",
    )
    parser.add_argument("--epochs", type=int, default=None, help="override train.epochs")
    parser.add_argument("--seed", type=int, default=None, help="override the training seed")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default 2)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def main(args: argparse.Namespace) -> int:
    from explorer.perception import passive_openmp

    passive_openmp()
    from explorer.perception import train as T

    overrides: dict = {}
    if args.epochs is not None:
        overrides.setdefault("train", {})["epochs"] = int(args.epochs)
    if args.seed is not None:
        overrides["seed"] = int(args.seed)
    if args.threads is not None:
        overrides["threads"] = int(args.threads)
    system = perception_system(args.system, "explorer train")
    config = T.load_config(system, args.config, overrides)
    config["source"] = recorded_path(config["source"])
    weights = config["system"]  # the shipped CNN's name, that of the files written
    command = (
        "explorer train " + recorded_command(sys.argv[2:])
        if len(sys.argv) > 1 and sys.argv[1] == "train"
        else None
    )

    def folder(path: str | None) -> Path | None:  # as the description records it
        return None if path is None else run_relative(path)

    meta = T.train(
        config,
        folder(args.out),
        system=system,
        data_dir=folder(args.data),
        test_dir=folder(args.test),
        report_dir=folder(args.report),
        work_dir=folder(args.work),
        progress=not args.quiet,
        command=command,
    )
    print(
        f"wrote {args.out}/{weights}.pt ({meta['parameters']} parameters, "
        f"{meta['timings']['total_s']:.0f} s)"
    )
    return 0
