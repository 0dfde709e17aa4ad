"""``explorer import FILE.csv --system SYSTEM --out DIR``: samples from a CSV file.

The format and the checks are described in ``explorer.csv_import``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from explorer.cli._common import add_system_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path,
                        help="CSV with split,x,y,theta,env,d_true,psi_true,d,psi")
    add_system_argument(parser)
    parser.add_argument("--out", type=Path, required=True, help="samples folder to write")
    parser.add_argument("--drop-bad", action="store_true",
                        help="leave out bad rows (reported) instead of failing")


def main(args: argparse.Namespace) -> int:
    from explorer.csv_import import import_csv

    manifest = import_csv(args.file, args.system, args.out, drop_bad=args.drop_bad,
                          warn=lambda text: print(text, file=sys.stderr))
    counts = manifest["counts"]
    print(f"explorer import: {counts['samples']} samples ({counts['splits']['train']} train, "
          f"{counts['splits']['test']} test) -> {args.out}")
    return 0
