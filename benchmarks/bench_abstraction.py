"""Benchmark of the abstraction engine: radius (Ipopt) and certificate time per cell.

    .venv/bin/python benchmarks/bench_abstraction.py                 # agbot 20x20, gem 8x20
    .venv/bin/python benchmarks/bench_abstraction.py --samples DIR   # real samples instead
    .venv/bin/python benchmarks/bench_abstraction.py --case agbot:10x10 --jobs 1

Without ``--samples`` each case uses synthetic samples (``explorer.abstraction.synthetic``):
40 training pairs per cell of z = A z* + b + noise with a fixed, slightly biased A, b.
Prints per case: the median wall time per cell of the radius estimate (scan + Ipopt, all
branches and starts) and of the certificate, the totals (wall, and CPU summed over workers),
the load average (the 2-core machine is shared: wall times depend on it), how many cells were
certified, and the ratio certified / r_hat. Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from explorer.abstraction.engine import compute_abstraction
from explorer.abstraction.model import parse_radius
from explorer.abstraction.synthetic import synthetic_samples
from explorer.partition import uniform_grid
from explorer.systems import get_system

A_BENCH = [[0.95, 0.02], [0.01, 0.9]]
B_BENCH = [0.01, -0.005]


def run_case(system_name: str, spec: str, jobs: int, starts: int, samples_dir: str | None,
             invariant: str, norm: str) -> dict:
    system = get_system(system_name)
    part = uniform_grid(system.domain, spec)
    if samples_dir:
        from explorer.abstraction.training import training_pairs
        from explorer.samples import read_samples

        samples, _ = read_samples(samples_dir)
        states, zstar, z, _ = training_pairs(samples)
    else:
        s = synthetic_samples(system_name, 40 * len(part.cells), A=A_BENCH, b=B_BENCH,
                              noise=(0.02, 0.02), seed=1)
        states, zstar, z = s.states(), s.ground_truth(), s.percepts()
    load_before = os.getloadavg()[0]
    begin = time.perf_counter()
    doc = compute_abstraction(system_name, part, zstar, z, states, invariant=invariant,
                              norm=norm, starts=starts, jobs=jobs)
    wall = time.perf_counter() - begin
    cells = doc["cells"]
    radius_t = [c.get("radius_seconds", 0.0) + c.get("scan_seconds", 0.0) for c in cells
                if c.get("certificate")]
    cert_t = [c["certificate"]["seconds"] for c in cells if c.get("certificate")]
    cpu = sum(c.get("cpu_seconds", 0.0) for c in cells)
    radius_cpu = [c["radius_cpu_seconds"] for c in cells if "radius_cpu_seconds" in c]
    cert_cpu = [c["certificate_cpu_seconds"] for c in cells if "certificate_cpu_seconds" in c]
    scan_t = [c["scan_seconds"] for c in cells if "scan_seconds" in c]
    radii = [parse_radius(c["radius"]) for c in cells]
    ratios = []
    for c in cells:
        r, e = parse_radius(c["radius"]), parse_radius(c.get("radius_estimate"))
        if r is not None and e is not None and np.isfinite(r) and np.isfinite(e) and e > 1e-3:
            ratios.append(r / e)
    statuses: dict[str, int] = {}
    for c in cells:
        key = (c.get("certificate") or {}).get("status", "no_abstraction")
        statuses[key] = statuses.get(key, 0) + 1
    return {
        "case": f"{system_name} {spec} {invariant} {norm}",
        "cells": len(cells),
        "jobs": jobs,
        "starts": starts,
        "wall_s": round(wall, 2),
        "cpu_s_summed": round(cpu, 2),
        "radius_s_median_per_cell": round(float(np.median(radius_t)), 4),
        "certificate_s_median_per_cell": round(float(np.median(cert_t)), 4),
        "radius_s_total": round(float(np.sum(radius_t)), 2),
        "certificate_s_total": round(float(np.sum(cert_t)), 2),
        "cpu_ms_median_per_cell": {
            "ipopt": round(1e3 * float(np.median(radius_cpu)), 1) if radius_cpu else None,
            "certificate": round(1e3 * float(np.median(cert_cpu)), 1) if cert_cpu else None,
            "scan_wall": round(1e3 * float(np.median(scan_t)), 1) if scan_t else None,
        },
        "cpu_s_total": {
            "ipopt": round(float(np.sum(radius_cpu)), 2),
            "certificate": round(float(np.sum(cert_cpu)), 2),
        },
        "certified_positive": sum(1 for r in radii if r is not None and r > 0),
        "radius_inf": sum(1 for r in radii if r is not None and np.isinf(r)),
        "no_ball": sum(1 for r in radii if r is None or r == 0),
        "certificate_status": statuses,
        "ratio_certified_to_rhat": {
            "min": round(min(ratios), 4) if ratios else None,
            "median": round(float(np.median(ratios)), 4) if ratios else None,
            "max": round(max(ratios), 4) if ratios else None,
            "n": len(ratios),
        },
        "load_average_before": round(load_before, 2),
        "load_average_after": round(os.getloadavg()[0], 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", action="append", default=None,
                        help="SYSTEM:NxM (repeatable; default agbot:20x20 and gem:8x20)")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--starts", type=int, default=3)
    parser.add_argument("--invariant", default="V1")
    parser.add_argument("--norm", default="l2")
    parser.add_argument("--samples", default=None, help="a samples folder (one system)")
    parser.add_argument("--json", type=Path, default=None, help="also write results here")
    args = parser.parse_args()
    cases = args.case or ["agbot:20x20", "gem:8x20"]
    results = []
    for case in cases:
        system_name, spec = case.split(":")
        result = run_case(system_name, spec, args.jobs, args.starts, args.samples,
                          args.invariant, args.norm)
        results.append(result)
        print(json.dumps(result, indent=2), flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
