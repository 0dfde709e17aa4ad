"""``explorer perceive SYSTEM --data DIR --out DIR``: run the CNN over a dataset.

Reads the samples table of ``--data`` (images from the folder, or re-rendered from each
record where the folder stores none), runs the pipeline in batches, and writes the same
table with ``d``, ``psi`` and ``flag`` filled in to ``--out`` (``samples.npz`` +
``manifest.json``).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("system", choices=["gem", "agbot"], help="the case study")
    parser.add_argument("--data", required=True, help="dataset folder (`explorer data`)")
    parser.add_argument("--out", required=True, help="output dataset folder")
    parser.add_argument(
        "--weights", default=None, help="weights folder or .pt file (default: the shipped weights)"
    )
    parser.add_argument("--batch-size", type=int, default=32, help="images per batch")
    parser.add_argument(
        "--chunk",
        type=int,
        default=512,
        help="images rendered and perceived at a time (memory bound)",
    )
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def main(args: argparse.Namespace) -> int:
    from explorer.perception._threads import passive_openmp

    passive_openmp()
    from explorer.perception.infer import perceive_dataset

    manifest = perceive_dataset(
        args.system,
        args.data,
        args.out,
        weights=args.weights,
        batch_size=args.batch_size,
        chunk=args.chunk,
        threads=args.threads,
        progress=not args.quiet,
    )
    counts = manifest["counts"]
    print(
        f"wrote {args.out}: {counts['perceived']} of {counts['samples']} samples perceived, "
        f"{counts['flagged']} flagged"
    )
    return 0
