"""``explorer perceive SYSTEM --data DIR --out DIR``: run the CNN over a dataset.

``--model SPEC`` runs your own network (ONNX, TorchScript or a Python function; see
docs/perception_adapters.md) instead of the shipped CNN, after a check on a few rendered
images. Reads the samples table of ``--data`` (images from the folder, or re-rendered from each
record where the folder stores none), runs the pipeline in batches, and writes the same
table with ``d``, ``psi`` and ``flag`` filled in to ``--out`` (``samples.npz`` +
``manifest.json``).
"""

from __future__ import annotations

import argparse

from explorer.cli._common import add_model_arguments, add_system_argument, perception_system


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_system_argument(parser, positional=True)
    parser.add_argument("--data", required=True, help="dataset folder (`explorer data`)")
    parser.add_argument("--out", required=True, help="output dataset folder")
    add_model_arguments(parser)
    parser.add_argument("--batch-size", type=int, default=32, help="images per batch")
    parser.add_argument(
        "--chunk",
        type=int,
        default=128,
        help="images rendered and perceived in one job (memory bound)",
    )
    parser.add_argument("--threads", type=int, default=2,
                        help="torch threads for stored images (re-rendering workers use one)")
    parser.add_argument("--jobs", type=int, default=None,
                        help="worker processes that re-render and perceive (default: all cores)")
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                        help="re-render and perceive on a Dask distributed cluster")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def main(args: argparse.Namespace) -> int:
    from explorer.perception import passive_openmp

    passive_openmp()
    from explorer.executor import default_jobs
    from explorer.perception.infer import perceive_dataset

    manifest = perceive_dataset(
        perception_system(args.system, "explorer perceive", args.model),
        args.data,
        args.out,
        model=args.model,
        model_config=args.model_config,
        weights=args.weights,
        batch_size=args.batch_size,
        chunk=args.chunk,
        threads=args.threads,
        jobs=args.jobs or default_jobs(),
        scheduler=args.scheduler,
        progress=not args.quiet,
    )
    counts = manifest["counts"]
    print(
        f"wrote {args.out}: {counts['perceived']} of {counts['samples']} samples perceived, "
        f"{counts['flagged']} flagged"
    )
    return 0
