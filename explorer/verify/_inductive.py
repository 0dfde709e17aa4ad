"""CBMC on "Inv is inductive under perfect perception", the claim of a certificate.

``explorer certificate`` proves with interval branch and bound that every state of
Inv = {x in D : V(x) <= c} steps, with the percept m*(x), to a state of Inv. This checks
the same claim on the generated C program (``_harness.inductive_harness``: the state
nondeterministic in a box of D and assumed in Inv, the percept m*(x), one closed-loop step,
assertions x' in D, V(x') <= c and x' not unsafe). D is cut into a grid of boxes (``boxes``
per axis, default 1: one run), each one CBMC run; Inv is VERIFIED when every box is, FAILED
as soon as one is (its counterexample replayed with the exact percept m*(x): ``real`` when
the state does leave Inv in exact arithmetic), TIMEOUT or ERROR otherwise.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np

from explorer.abstraction.invariant_form import InvariantForm
from explorer.errors import ExplorerError
from explorer.systems import System
from explorer.verify import _cbmc
from explorer.verify._harness import HarnessOptions, claim, inductive_harness
from explorer.verify._verify import BoxTask, check_box, combine_results


def box_grid(form: InvariantForm, boxes: int,
             region: dict[str, tuple[float, float]] | None = None) -> list[dict[str, list[float]]]:
    """``region`` (default: D) cut into ``boxes`` equal parts per axis (y, theta):
    boxes**2 boxes covering it."""
    if boxes < 1:
        raise ExplorerError(f"--boxes must be at least 1, got {boxes}")
    domain = form.domain_dict()
    for axis, (lo, hi) in (region or {}).items():
        d_lo, d_hi = domain[axis]
        if not d_lo <= lo < hi <= d_hi:
            raise ExplorerError(f"the region's {axis} in [{lo}, {hi}] is not a part of D's "
                                f"[{d_lo}, {d_hi}]")
        domain[axis] = (lo, hi)
    edges = {a: np.linspace(*domain[a], boxes + 1) for a in ("y", "theta")}
    return [{"y": [float(edges["y"][i]), float(edges["y"][i + 1])],
             "theta": [float(edges["theta"][j]), float(edges["theta"][j + 1])]}
            for i, j in itertools.product(range(boxes), repeat=2)]


def verify_invariant_set(
    system: System,
    form: InvariantForm,
    *,
    invariant: str = "V1",
    boxes: int = 1,
    region: dict[str, tuple[float, float]] | None = None,
    timeout: float = 300.0,
    options: HarnessOptions | None = None,
    sat: str = "auto",
    folder: Path | str | None = None,
) -> dict[str, Any]:
    """CBMC's verdict on Inv inductive under perfect perception (module docstring).

    ``form``: a sublevel form (a certificate's V, or a tracking error's Inv_c);
    ``invariant``: the tracking error of a sublevel form without a certificate. ``region``:
    check the states of this part of D only (default: all of D). ``folder``:
    where each box's harness C goes (default: nowhere). Returns {"result", "claim",
    "encoding", "cbmc", "boxes": [{"bounds", "result", "seconds", ...}]}.
    """
    options = options or HarnessOptions()
    version = _cbmc.cbmc_version()  # raises MissingToolError with the set-up command
    backend = _cbmc.backend(sat, options.arithmetic)
    if options.mode != "assume":
        raise ExplorerError("the inductiveness harness has no ball to state as a contract: "
                            "use --mode assume")
    if not timeout > 0:
        raise ExplorerError(f"--timeout must be positive, got {timeout}")
    records = []
    for k, bounds in enumerate(box_grid(form, boxes, region)):
        harness = inductive_harness(system, form, invariant=invariant, bounds=bounds,
                                    options=options, title=f"box {k} of {boxes}x{boxes}")
        if folder is not None:
            Path(folder).mkdir(parents=True, exist_ok=True)
            (Path(folder) / f"inductive_{k}.c").write_text(harness.source)
        task = BoxTask(
            name=f"inductive_{k}", source=harness.source,
            properties=dict(harness.properties), system=system.source or system.name,
            invariant=invariant, norm="l2", A=[[1.0, 0.0], [0.0, 1.0]], b=[0.0, 0.0],
            radius=0.0, mode="assume", arithmetic=options.arithmetic, sat=backend.name,
            timeout=timeout, form=form, perfect=True,
        )
        records.append({"bounds": bounds, **check_box(task, system)["record"]})
        if records[-1]["result"] == "FAILED":
            break  # one state that leaves Inv refutes it
    return {
        "result": combine_results(records),
        "claim": claim(options, form).replace(
            "every fixed-point percept in the cell's ball (or in the percept domain for "
            "radius inf)", "the percept m*(x) the program computes").replace(
            "every double percept in the cell's ball (or in the percept domain for radius "
            "inf)", "the percept m*(x) the program computes").replace(
            "with (y, theta) in the cell", "with (y, theta) in D"),
        "encoding": options.name,
        "cbmc": version,
        "backend": backend.description,
        "boxes": records,
    }
