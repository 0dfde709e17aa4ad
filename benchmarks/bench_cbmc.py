"""CBMC time per cell over a whole partition (a benchmark, not a test).

Builds an abstraction document with the identity centre map and the abstraction engine's
certified radii (``explorer.verify._synthetic``), or reads one, runs ``explorer verify`` on
it and prints the median, maximum and total CBMC time per cell and the wall time; writes
``benchmarks/out/bench-cbmc-SYSTEM-PARTITION.json`` (summary and per-cell results).

    nice -n 5 .venv/bin/python benchmarks/bench_cbmc.py --system gem --partition 8x10 --jobs 2
    nice -n 5 .venv/bin/python benchmarks/bench_cbmc.py --system agbot --partition 10x10 --jobs 2
    .venv/bin/python benchmarks/bench_cbmc.py --abstraction out/abstraction.json
    .venv/bin/python benchmarks/bench_cbmc.py --system agbot --partition 10x10 --cells 2,2 3,7

``--compare`` checks each chosen cell with today's encoding (the options given) and a
candidate (``--new FIELD=VALUE ...``: HarnessOptions changes, e.g. ``lemmas=true``;
``--new-split L``: the cell as 2^L x 2^L sub-boxes, VERIFIED only if all are;
``--new-pieces Q:K``: the cell as K pieces by intervals of Q (``y``, ``theta`` or the
invariant's V(now), ``explorer.verify._pieces``), VERIFIED only if all are; ``--new-sat``:
its SAT back end; ``--old FIELD=VALUE``: changes to the baseline, e.g. the rounded
comparison without the increment check) side by side: the runs of a cell go to the
executor one after the other, so with ``--jobs 2`` they run at the same time, under the
same load. No splitting after a time-out there. It prints one line per cell and writes
``benchmarks/out/bench-cbmc-compare-SYSTEM-PARTITION.json``.

    nice -n 5 .venv/bin/python benchmarks/bench_cbmc.py --system gem --partition 8x10 \
        --cells 0,0 4,6 --compare --sat minisat --new-sat cadical --jobs 2
    .venv/bin/python benchmarks/bench_cbmc.py --abstraction gem-8x5.json --cells 0,0 1,1 \
        --compare --old comparison=rounded ball=wide --jobs 2   # without the increment check

``--breakdown`` measures where a cell's time goes, one CBMC run after the other: the CNF's
size (variables, clauses) and CBMC's own timers (formula build = symex + convert SSA, SAT
solve) with all assertions, then with each of ``main``'s assertions alone (``--property``:
invariant, unsafe, ...). It writes ``benchmarks/out/bench-cbmc-breakdown-SYSTEM-PARTITION.json``.

    nice -n 5 .venv/bin/python benchmarks/bench_cbmc.py \
        --abstraction gem-8x5.json --cells 1,1 --breakdown
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from explorer.verify import BACKENDS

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
    parser.add_argument("--compare", action="store_true",
                        help="each cell with today's encoding and the --new one, side by side")
    parser.add_argument("--breakdown", action="store_true",
                        help="each cell's CNF size and build / solve time, all assertions "
                             "and each of main's alone")
    parser.add_argument("--new", nargs="*", default=[], metavar="FIELD=VALUE",
                        help="--compare: the candidate's HarnessOptions changes, e.g. "
                             "max_degree=2 fraction_bits=20 fixed_width=24")
    parser.add_argument("--old", nargs="*", default=[], metavar="FIELD=VALUE",
                        help="--compare: HarnessOptions changes for the baseline column, e.g. "
                             "comparison=rounded ball=wide (V compared as two rounded "
                             "values, the wide ball: no increment check)")
    parser.add_argument("--new-split", type=int, default=0, metavar="LEVELS",
                        help="--compare: check the candidate on 2^L x 2^L sub-boxes of each "
                             "cell (the verdict their conjunction)")
    parser.add_argument("--new-pieces", default=None, metavar="QUANTITY:COUNT",
                        help="--compare: check the candidate in COUNT pieces by intervals of "
                             "QUANTITY (y, theta or the invariant, e.g. V1:2)")
    parser.add_argument("--sat", default="auto", choices=BACKENDS)
    parser.add_argument("--new-sat", default=None, choices=BACKENDS,
                        help="--compare: the candidate's SAT back end (default: --sat)")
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
    if args.compare:
        return compare(path, args, options, out)
    if args.breakdown:
        return breakdown(path, args, options, out)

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


def _parse_changes(pairs: list[str], flag: str = "--new") -> dict:
    """``FIELD=VALUE`` pairs of HarnessOptions fields (numbers as numbers)."""
    import dataclasses

    from explorer.verify._harness import HarnessOptions

    fields = {f.name: f for f in dataclasses.fields(HarnessOptions)}
    changes: dict = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        if key not in fields or not value:
            raise SystemExit(f"{flag} {pair!r}: expected FIELD=VALUE, FIELD in {sorted(fields)}")
        if isinstance(fields[key].default, bool):
            if value.lower() not in ("true", "false", "1", "0"):
                raise SystemExit(f"{flag} {pair!r}: {key} is true or false")
            changes[key] = value.lower() in ("true", "1")
            continue
        for kind in (int, float, str):
            try:
                changes[key] = kind(value)
                break
            except ValueError:
                continue
    return changes


def _sub_boxes(bounds: dict, levels: int) -> list[dict]:
    """The cell as 2^levels x 2^levels sub-boxes (they cover it)."""
    from explorer.verify._verify import split_bounds

    boxes = [{a: [float(v) for v in bounds[a]] for a in ("y", "theta")}]
    for _ in range(levels):
        boxes = [sub for box in boxes for sub in split_bounds(box)]
    return boxes


def _runs_of_cell(system, invariant: str, bounds: dict, levels: int, pieces: str | None):
    """(sub-box number, sub-box bounds, piece or None) of each run that together decide a
    cell: its 2^L x 2^L sub-boxes, each in the pieces ``QUANTITY:COUNT`` if given."""
    from explorer.verify._pieces import split_pieces

    count, quantity = 1, None
    if pieces:
        quantity, _, text = pieces.partition(":")
        try:
            count = int(text)
        except ValueError:
            raise SystemExit(f"--new-pieces {pieces!r}: expected QUANTITY:COUNT") from None
    for k, box in enumerate(_sub_boxes(bounds, levels)):
        if quantity is None:
            yield k, box, None
            continue
        for piece in split_pieces(system, quantity, invariant, box, count):
            yield k, box, piece


def compare(path: Path, args: argparse.Namespace, options, out: Path) -> int:
    """Today's encoding and a candidate (``--new``, ``--new-split``) on the same cells."""
    import dataclasses
    import statistics

    from explorer.abstraction.model import parse_radius, read_abstraction
    from explorer.executor import get_executor
    from explorer.systems import get_system
    from explorer.verify import _cbmc
    from explorer.verify._harness import build_harness
    from explorer.verify._verify import BoxTask, cell_key, check_box, select_cells

    doc = read_abstraction(path)
    system = get_system(doc["system"])
    candidate = dataclasses.replace(options, **_parse_changes(args.new))
    options = dataclasses.replace(options, **_parse_changes(args.old, "--old"))
    encodings = {"today": (options, 0, args.sat, None),
                 "new": (candidate, args.new_split, args.new_sat or args.sat, args.new_pieces)}
    cells = [c for c in select_cells(doc, args.cells) if parse_radius(c.get("radius"))]
    folder = out / f"compare-{doc['system']}-{doc['partition']['name']}"
    folder.mkdir(parents=True, exist_ok=True)
    tasks, labels = [], []
    for cell in cells:  # a cell's runs one after the other: they run side by side
        radius = parse_radius(cell["radius"])
        for label, (encoding, levels, sat, pieces) in encodings.items():
            for k, bounds, piece in _runs_of_cell(system, doc["invariant"], cell["bounds"],
                                                  levels, pieces):
                harness = build_harness(
                    system, invariant=doc["invariant"], norm=doc["norm"], bounds=bounds,
                    A=cell["A"], b=cell["b"], radius=radius,
                    percept_domain=doc.get("percept_domain"), options=encoding, piece=piece,
                )
                name = (f"cell_{cell_key(cell)}_{label}" + (f"_b{k}" if levels else "")
                        + (f"_{piece.label}" if piece else ""))
                (folder / f"{name}.c").write_text(harness.source)
                tasks.append(BoxTask(
                    name=name, source=harness.source, properties=dict(harness.properties),
                    system=system.name, invariant=doc["invariant"], norm=doc["norm"],
                    A=cell["A"], b=cell["b"], radius=radius, mode=encoding.mode,
                    arithmetic=encoding.arithmetic, sat=sat, timeout=args.timeout,
                ))
                labels.append((cell_key(cell), label))
    print(f"{len(cells)} cells with a ball, {len(tasks)} CBMC runs, {args.jobs} at a time",
          flush=True)
    expected: dict[tuple[str, str], int] = {}
    for pair in labels:
        expected[pair] = expected.get(pair, 0) + 1
    runs: dict[tuple[str, str], list[dict]] = {}
    records: dict[str, dict[str, dict]] = {}
    started = time.perf_counter()
    with get_executor(args.jobs, args.scheduler) as executor:
        for index, result in executor.as_completed(check_box, tasks):
            key, label = labels[index]
            runs.setdefault((key, label), []).append(result["record"])
            (folder / f"{tasks[index].name}.log").write_text(result["log"])
            if len(runs[key, label]) == expected[key, label]:
                records.setdefault(key, {})[label] = _cell_record(runs[key, label])
                if len(records[key]) == len(encodings):
                    print(_compare_line(key, records[key]), flush=True)
    wall = time.perf_counter() - started

    def stats(label: str, field: str) -> dict:
        values = [r[label][field] for r in records.values() if r[label].get(field) is not None]
        return {"median": statistics.median(values) if values else None,
                "max": max(values, default=None), "total": round(sum(values), 3)}

    summary = {label: {"encoding": encoding.name, "split_levels": levels, "pieces": pieces,
                       "sat": _cbmc.backend(sat, encoding.arithmetic).description,
                       "seconds": stats(label, "seconds"),
                       "cpu_seconds": stats(label, "cpu_seconds"),
                       "results": {k: records[k][label]["result"] for k in sorted(records)}}
               for label, (encoding, levels, sat, pieces) in encodings.items()}
    for label, item in summary.items():
        print(f"{label:>5} ({item['encoding']}, SAT {item['sat']}, split {item['split_levels']}"
              + (f", pieces {item['pieces']}" if item["pieces"] else "") + "): "
              f"median {item['seconds']['median']} s, max {item['seconds']['max']} s, "
              f"CPU median {item['cpu_seconds']['median']} s, "
              f"CPU total {item['cpu_seconds']['total']} s")
    print(f"wall {wall:.1f} s with {args.jobs} at a time")
    result = {
        "command": " ".join(["benchmarks/bench_cbmc.py", *sys.argv[1:]]),
        "system": doc["system"], "partition": doc["partition"]["name"],
        "summary": summary, "wall_seconds": round(wall, 3), "jobs": args.jobs,
        "cells": [{"key": k, **records[k]} for k in sorted(records)],
    }
    summary_path = out / f"bench-cbmc-compare-{doc['system']}-{doc['partition']['name']}.json"
    summary_path.write_text(json.dumps(result, indent=1) + "\n")
    print(f"numbers: {summary_path}")
    return 0


def breakdown(path: Path, args: argparse.Namespace, options, out: Path) -> int:
    """Per cell: CNF size and CBMC's build and solve time, all assertions and each alone."""
    from explorer.abstraction.model import parse_radius, read_abstraction
    from explorer.systems import get_system
    from explorer.verify import _cbmc
    from explorer.verify._harness import build_harness
    from explorer.verify._verify import cell_key, select_cells

    doc = read_abstraction(path)
    system = get_system(doc["system"])
    sat = _cbmc.backend(args.sat, options.arithmetic)
    folder = out / f"breakdown-{doc['system']}-{doc['partition']['name']}"
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for cell in [c for c in select_cells(doc, args.cells) if parse_radius(c.get("radius"))]:
        harness = build_harness(
            system, invariant=doc["invariant"], norm=doc["norm"], bounds=cell["bounds"],
            A=cell["A"], b=cell["b"], radius=parse_radius(cell["radius"]),
            percept_domain=doc.get("percept_domain"), options=options,
        )
        c_path = folder / f"cell_{cell_key(cell)}.c"
        c_path.write_text(harness.source)
        names = _cbmc.property_names(c_path)
        alone = [(name, harness.properties[text]) for name, text in names.items()
                 if text in harness.properties]  # main's assertions, not the encodings'
        for name, kind in [(None, "all"), *alone]:
            chosen = ["--property", name] if name else []
            variables, clauses = _cbmc.formula_size(c_path, chosen, args.timeout)
            outcome = _cbmc.run(c_path, mode=options.mode, timeout=args.timeout, sat=sat,
                                extra_options=[*chosen, *_cbmc.PHASE_OPTIONS])
            phases = outcome.phases
            build = (phases.get("symex", 0.0) + phases.get("convert ssa", 0.0)
                     if phases else None)
            row = {"cell": cell_key(cell), "property": kind, "name": name,
                   "variables": variables, "clauses": clauses, "result": outcome.result,
                   "seconds": round(outcome.seconds, 3),
                   "cpu_seconds": round(outcome.cpu_seconds, 3),
                   "build_seconds": build, "solver_seconds": phases.get("solver")}
            rows.append(row)
            print(f"cell {row['cell']:>6} {kind:<9} {variables:>8} vars {clauses:>9} clauses "
                  f"{outcome.result:<8} {outcome.cpu_seconds:7.1f} CPU s (build "
                  f"{build if build is not None else float('nan'):.1f} s, solve "
                  f"{phases.get('solver', float('nan')):.1f} s wall)", flush=True)
    result = {"command": " ".join(["benchmarks/bench_cbmc.py", *sys.argv[1:]]),
              "system": doc["system"], "partition": doc["partition"]["name"],
              "encoding": options.name, "sat": sat.description, "runs": rows}
    summary_path = out / f"bench-cbmc-breakdown-{doc['system']}-{doc['partition']['name']}.json"
    summary_path.write_text(json.dumps(result, indent=1) + "\n")
    print(f"numbers: {summary_path}")
    return 0


def _cell_record(runs: list[dict]) -> dict:
    """One cell's verdict from its runs (one, or its sub-boxes: their conjunction)."""
    from explorer.verify._verify import combine_results

    cpu = [r.get("cpu_seconds") for r in runs]
    failed = next((r for r in runs if r["result"] == "FAILED"), None)
    return {
        "result": combine_results(runs),
        "property": failed["property"] if failed else None,
        "replay": ((failed or {}).get("counterexample") or {}).get("replay"),
        "seconds": round(sum(r["seconds"] for r in runs), 3),
        "cpu_seconds": None if None in cpu else round(sum(cpu), 3),
        "runs": len(runs),
    }


def _compare_line(key: str, runs: dict[str, dict]) -> str:
    def one(record: dict) -> str:
        cpu = record.get("cpu_seconds")
        return (f"{record['result']:<8} {record['seconds']:7.1f} s"
                + (f" ({cpu:.1f} CPU s)" if cpu is not None else "")
                + (f" {record['property']} ({record['replay']})" if record.get("property")
                   else ""))
    return f"cell {key:>6}: today {one(runs['today'])} | new {one(runs['new'])}"


if __name__ == "__main__":
    sys.exit(main())
