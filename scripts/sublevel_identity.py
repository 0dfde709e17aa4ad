"""An abstraction with the identity centre map (A = I, b = 0) and certified radii, in either
invariant form: what ``benchmarks/bench_cbmc.py`` checks, for the forms' comparison.

    python scripts/sublevel_identity.py agbot 20x20 --form sublevel --out sub.json
    explorer verify sub.json --jobs 1
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from explorer.abstraction.invariant_form import make_form
from explorer.abstraction.model import write_abstraction
from explorer.systems import get_system
from explorer.verify._synthetic import synthetic_abstraction


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("system")
    parser.add_argument("partition")
    parser.add_argument("--invariant", default="V1")
    parser.add_argument("--form", default="decrease")
    parser.add_argument("--level", default=None)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    form = make_form(get_system(args.system), args.invariant, args.form, args.level)
    doc = synthetic_abstraction(args.system, args.partition, invariant=args.invariant, form=form)
    write_abstraction(args.out, doc)
    radii = [c["radius"] for c in doc["cells"]]
    print(json.dumps({"cells": len(radii), "no_ball": radii.count(None),
                      "inf": radii.count("inf")}))


if __name__ == "__main__":
    main()
