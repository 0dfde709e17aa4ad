"""Code-level verification of an abstraction with CBMC (paper Section 4.4).

For every cell of ``abstraction.json`` (``explorer verify``), a C harness is generated from
the one system definition: the state nondeterministic in the cell, the percept
nondeterministic in the cell's ball around ``A m*(x) + b`` (an assumption, or a contract
with ``__CPROVER_requires`` / ``__CPROVER_ensures`` as in the paper's listing), the
controller and dynamics as ``explorer.systems`` writes them in C, and two assertions:
``invariant`` ``V(m*(next)) <= V(m*(now))`` and ``unsafe`` "the next state is not unsafe".
CBMC checks it, cells in parallel through ``explorer.executor`` (local processes or a Dask
cluster) with a time limit per run; the result per cell, in its ``cbmc`` object
(``explorer/schemas/abstraction.schema.json``), is

* VERIFIED: CBMC proved both assertions (and every encoding's argument-range assertion)
  for the whole cell, in one run or, after a TIMEOUT, in every one of its 2 x 2 sub-boxes
  (``--split`` levels; the sub-boxes cover the cell, so this is the same statement);
* FAILED: one assertion fails; ``property`` says which (``invariant``, ``unsafe``, or an
  encoding's ``encoding-range``), and the counterexample's state and percept are replayed
  through the mathematics: ``real`` (the property fails in exact arithmetic: the radius, or
  for ``unsafe`` possibly the cell, is wrong) or ``artefact`` (of the encoding or rounding);
* TIMEOUT (undecided within the time limit, in some sub-box), ERROR (CBMC gave no verdict);
* SKIPPED: no certified ball to check (radius null or 0, or no centre map); CBMC not run.

The radius certificate (``explorer.abstraction``) is about the invariant only, so a cell
whose states can leave the safe set in one step FAILS on ``unsafe`` with a real
counterexample although its radius is right for the invariant.

CBMC has no body for atan/atan2 and only bounds sin/cos, so each is replaced by a polynomial
plus a bounded nondeterministic error (``_encoding``: the bound is proven over an argument
range that the harness asserts). What VERIFIED means depends on the program's arithmetic:

* ``fixed`` (default, tractable): the fixed-point program: the same generated C with every
  ``double`` replaced by ``__CPROVER_fixedbv[32][24]`` (32 bits, 24 after the point: range
  +-128, resolution 6e-8; the authors used ``fixedbv[32][16]``). For every fixed-point state in
  the cell and every fixed-point percept in the ball, and every sin/cos/atan2 result within
  the encoding's bound of the exact value (plus one fixed-point ulp), the assertions hold.
  It says nothing about the double program's rounding. The decrease form's invariant is
  checked for the *exact* V (real arithmetic, the exact sin/cos/atan) at the percepts of the
  program's state and next state, by increments with proven error bounds (``_increments``;
  ``--comparison rounded`` compares V evaluated twice in the program's fixed point instead,
  about twice the CPU time on GEM cells).
* ``double``: the IEEE binary64 program itself, with every sin/cos/atan2 result within the
  bound (covering any libm within 2**-50 of the exact value). Sound for the C code as
  written, but CBMC needs many minutes per cell.

``_harness.claim(options)`` returns the exact sentence, and every run stores it.

Modules: ``_encoding`` (polynomials and error bounds), ``_harness`` (the C), ``_increments``
(the invariant by increments), ``_inductive`` (a certificate's Inv inductive under perfect
perception, ``verify_invariant_set``), ``_cbmc``
(running CBMC, the SAT back end, trace parsing), ``_replay`` (real or artefact), ``_verify``
(cells in parallel, abstraction.json), ``_report`` (tables), ``_synthetic`` (small
abstraction documents for tests and benchmarks), ``_pieces`` (a cell's check as pieces that
cover it; measured, not used by ``explorer verify``), ``cli`` (``explorer verify``).
"""

from __future__ import annotations

from explorer.verify._cbmc import BACKENDS as BACKENDS
from explorer.verify._cbmc import Backend as Backend
from explorer.verify._cbmc import backend as backend
from explorer.verify._cbmc import backend_summary as backend_summary
from explorer.verify._cbmc import cbmc_version as cbmc_version
from explorer.verify._harness import Harness as Harness
from explorer.verify._harness import HarnessOptions as HarnessOptions
from explorer.verify._harness import build_harness as build_harness
from explorer.verify._harness import claim as claim
from explorer.verify._harness import generator_fingerprint as generator_fingerprint
from explorer.verify._inductive import verify_invariant_set as verify_invariant_set
from explorer.verify._report import markdown_table as markdown_table
from explorer.verify._report import summary_lines as summary_lines
from explorer.verify._report import text_table as text_table
from explorer.verify._verify import DECIDED as DECIDED
from explorer.verify._verify import SPLIT_LEVELS as SPLIT_LEVELS
from explorer.verify._verify import select_cells as select_cells
from explorer.verify._verify import verify_abstraction as verify_abstraction
