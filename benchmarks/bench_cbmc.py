"""CBMC time per cell over a whole partition (a benchmark, not a test).

Builds an abstraction document with the identity centre map and the abstraction engine's
certified radii (``explorer.verify._synthetic``), or reads one, runs ``explorer verify`` on
it and prints the median, maximum and total CBMC time per cell and the wall time; writes
``benchmarks/out/bench-cbmc-SYSTEM-PARTITION.json`` (summary and per-cell results).

    nice -n 5 .venv/bin/python benchmarks/bench_cbmc.py --system gem --partition 8x10 --jobs 2
    nice -n 5 .venv/bin/python benchmarks/bench_cbmc.py --system agbot --partition 10x10 --jobs 2
    .venv/bin/python benchmarks/bench_cbmc.py --abstraction out/abstraction.json
    .venv/bin/python benchmarks/bench_cbmc.py --system agbot --partition 10x10 --cells 2,2 3,7
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--system", default="gem")
    parser.add_argument("--partition", default="8x10")
    parser.add_argument("--invariant", default="V1")
    parser.add_argument("--scale", type=float, default=1.0,
                        help="multiply the certified radii (1.0: as certified)")
    parser.add_argument("--abstraction", default=None, help="use this abstraction.json")
    parser.add_argument("--cells", nargs="+", default=None)
    parser.add_argument("--timeout", type=float, default=300.0)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--arithmetic", default="fixed", choices=("fixed", "double"))
    parser.add_argument("--fraction-bits", type=int, default=None)
    parser.add_argument("--tolerance", type=float, default=None)
    parser.add_argument("--max-degree", type=int, default=None)
    parser.add_argument("--mode", default="assume", choices=("assume", "contract"))
    parser.add_argument("--sat", default="auto", choices=("auto", "kissat", "minisat"))
    parser.add_argument("--split", type=int, default=None,
                        help="2x2 splitting levels after a TIMEOUT (default: explorer verify's)")
    parser.add_argument("--scheduler", default=None, help="Dask scheduler tcp://HOST:PORT")
    parser.add_argument("--resume", action="store_true",
                        help="keep the cells an earlier run of the same benchmark decided")
    parser.add_argument("--out", default="benchmarks/out", help="folder for JSON, C, report")
    args = parser.parse_args(argv)

    from explorer.verify._harness import HarnessOptions
    from explorer.verify._report import markdown_table, summary_lines
    from explorer.verify._synthetic import synthetic_abstraction
    from explorer.verify._verify import verify_abstraction

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    resumed = out / f"abstraction-{args.system}-{args.partition}-{args.invariant}.json"
    if args.abstraction:
        path = Path(args.abstraction)
    elif args.resume and resumed.is_file():
        path = resumed
    else:
        start = time.perf_counter()
        doc = synthetic_abstraction(args.system, args.partition, invariant=args.invariant,
                                    scale=args.scale)
        print(f"certified radii in {time.perf_counter() - start:.1f} s", flush=True)
        path = out / f"abstraction-{args.system}-{args.partition}-{args.invariant}.json"
        path.write_text(json.dumps(doc, indent=1))
    extra = {} if args.fraction_bits is None else {"fraction_bits": args.fraction_bits}
    options = HarnessOptions(arithmetic=args.arithmetic, mode=args.mode,
                             tolerance=args.tolerance, max_degree=args.max_degree, **extra)

    def progress(record):
        cell = record["cell"]
        cex = record.get("counterexample") or {}
        print(f"cell {cell['key']}: {record['result']} {record['seconds']:.1f} s"
              + (f" {record.get('property')} ({cex.get('replay')}, {cex.get('cause')})"
                 if cex else "")
              + (f" [{len(record['subboxes'])} sub-boxes]" if record.get("subboxes") else ""),
              flush=True)

    split = {} if args.split is None else {"split": args.split}
    summary = verify_abstraction(path, cells=args.cells, timeout=args.timeout, jobs=args.jobs,
                                 options=options, sat=args.sat, force=not args.resume,
                                 progress=progress,
                                 scheduler=args.scheduler, **split)
    doc = json.loads(path.read_text())
    report = path.with_suffix(".md")
    lines = summary_lines(summary)
    report.write_text("\n".join([*lines, "", markdown_table(doc), ""]))
    # the numbers in one JSON file: the summary and each cell's result and seconds
    result = {
        "command": " ".join(["benchmarks/bench_cbmc.py", *(argv or sys.argv[1:])]),
        "system": doc["system"], "partition": doc["partition"]["name"],
        "invariant": doc["invariant"], "summary": summary,
        "cells": [{"key": c.get("key"), "radius": c.get("radius"),
                   **{k: (c.get("cbmc") or {}).get(k) for k in (
                       "result", "property", "seconds", "cpu_seconds")},
                   "replay": ((c.get("cbmc") or {}).get("counterexample") or {}).get("replay"),
                   "cause": ((c.get("cbmc") or {}).get("counterexample") or {}).get("cause"),
                   "subboxes": len((c.get("cbmc") or {}).get("subboxes") or [])}
                  for c in doc["cells"]],
    }
    summary_path = out / f"bench-cbmc-{doc['system']}-{doc['partition']['name']}.json"
    summary_path.write_text(json.dumps(result, indent=1) + "\n")
    for line in lines:
        print(line)
    print(f"report: {report}; numbers: {summary_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
