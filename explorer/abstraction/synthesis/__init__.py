"""Invariant certificates found by search: a set Inv = {x in D : V(x) <= c}, proven inductive.

* ``templates``: parametrised candidates V (quadratic forms, the turn-back "reach" form,
  polynomials up to degree 4, max-of-linear polytopes, or a user's own), each a maximum of
  expressions of ``explorer.systems.expr``; ``expression_template``: a user's formula;
* ``checker``: interval branch and bound that proves a candidate (V, c) or returns
  concrete counterexample states;
* ``learner``: the counterexample-guided loop that proposes parameters and the level
  (``lp_learner``: its linear program for templates linear in their parameters);
* ``objective``: what chooses among the proven certificates (the share of D, or the
  certified radii or the training pairs covered by the abstraction each one makes);
* ``record``: the cert.json document (written atomically, tied to the system's hash);
* ``readable``: V written for people (coefficients to 4 digits, scaled states named).
"""

from __future__ import annotations

from explorer.abstraction.synthesis.checker import CheckResult as CheckResult
from explorer.abstraction.synthesis.checker import check_certificate as check_certificate
from explorer.abstraction.synthesis.learner import Synthesis as Synthesis
from explorer.abstraction.synthesis.learner import synthesize as synthesize
from explorer.abstraction.synthesis.objective import OBJECTIVES as OBJECTIVES
from explorer.abstraction.synthesis.objective import choose_certificate as choose_certificate
from explorer.abstraction.synthesis.readable import readable_formula as readable_formula
from explorer.abstraction.synthesis.record import read_certificate as read_certificate
from explorer.abstraction.synthesis.record import write_certificate as write_certificate
from explorer.abstraction.synthesis.templates import TEMPLATES as TEMPLATES
from explorer.abstraction.synthesis.templates import Candidate as Candidate
from explorer.abstraction.synthesis.templates import Template as Template
from explorer.abstraction.synthesis.templates import builtin_template as builtin_template
