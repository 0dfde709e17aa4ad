"""``explorer data SYSTEM``: render and label a dataset into a folder.

    explorer data gem --partition 8x10 --per-cell 300 --split train --seed 0 --out runs/gem-train
    explorer data gem --split test --env road=2lane --out runs/gem-test-2lane
    explorer data agbot --partition 5x5 --per-cell 50 --jobs 2 --out runs/agbot-train

Re-running the same command resumes an interrupted run; another configuration in the same
folder is refused.
"""

from __future__ import annotations

import argparse
import re

from explorer.cli._common import add_system_argument
from explorer.errors import ExplorerError


def _size(text: str) -> tuple[int, int]:
    match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not match:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 256x128, not {text!r}")
    return int(match.group(1)), int(match.group(2))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_system_argument(parser, positional=True)
    parser.add_argument(
        "--partition",
        default=None,
        help="uniform grid NxM over (y, theta); default: the system's second "
        "default partition (8x10 for gem, 10x10 for agbot)",
    )
    parser.add_argument("--per-cell", type=int, default=300, help="samples per cell (300)")
    parser.add_argument("--split", default="train", choices=["train", "test"])
    parser.add_argument("--seed", type=int, default=0, help="base seed (0)")
    parser.add_argument(
        "--env",
        action="append",
        default=None,
        metavar="NAME=VALUE",
        help="restrict the environment, e.g. road=2lane or 'road=2lane|4lane'"
        " (repeatable); default: every value, uniformly",
    )
    parser.add_argument("--out", required=True, help="dataset folder (created)")
    parser.add_argument(
        "--jobs", type=int, default=None, help="local worker processes (default: all cores)"
    )
    parser.add_argument(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:PORT",
        help="run the cells on a Dask distributed cluster",
    )
    parser.add_argument(
        "--image-size",
        type=_size,
        default=None,
        metavar="WxH",
        help="image size (default: the scene's, 512x256 gem, 224x224 agbot)",
    )
    images = parser.add_mutually_exclusive_group()
    images.add_argument(
        "--images",
        dest="images",
        action="store_true",
        default=None,
        help="store the images (default for training sets)",
    )
    images.add_argument(
        "--no-images",
        dest="images",
        action="store_false",
        help="store no images (default for test sets; re-render on demand)",
    )
    parser.add_argument("--thumbnails", type=int, default=4, help="thumbnails per cell (4)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    from explorer.data import DataConfig, generate
    from explorer.executor import default_jobs
    from explorer.pipeline.steps import dataset_line
    from explorer.systems import get_system

    system = get_system(args.system)
    partition = args.partition or system.partitions[min(1, len(system.partitions) - 1)]
    jobs = default_jobs() if args.jobs is None else args.jobs
    if jobs < 1:
        raise ExplorerError(f"--jobs must be at least 1, not {jobs}")
    config = DataConfig(
        system=system.source or system.name,
        partition=partition,
        per_cell=args.per_cell,
        split=args.split,
        seed=args.seed,
        env=",".join(args.env) if args.env else None,
        image_size=args.image_size,
        images=args.images,
        thumbnails=args.thumbnails,
    )
    dataset = generate(
        config, args.out, jobs=jobs, scheduler=args.scheduler, progress=not args.quiet
    )
    print(dataset_line(dataset))
    return 0
