"""Safe piece-wise affine abstractions of perception: regression, radius, certificate, precision.

Per cell X_i of a partition of the state domain (paper Algorithms 1 and 2, Section 4.4):

* ``fit_affine``: least squares z ~ A_i z* + b_i on the cell's training pairs;
* ``estimate_radius``: Ipopt (through Pyomo) multi-start on every controller branch, the
  estimate r_hat of the distance to the nearest unsafe percept (local, not a proof);
* ``certify_cell``: interval branch and bound that proves a radius r <= r* (the value stored as
  ``radius``);
* ``compute_abstraction``: all of it over a partition -> the ``abstraction.json`` document;
* ``cell_precision``: the share of test percepts inside the balls;
* ``Abstraction`` (``model.py``): the one model of ``abstraction.json`` (read, validate, write,
  radii, norm, the ball test ``contains``, the partition).

    >>> from explorer.abstraction import CellProblem, certify_cell, fit_affine
    >>> reg = fit_affine(zstar, z)
    >>> problem = CellProblem(get_system("agbot"), "V1", "l2", cell.bounds, reg.A, reg.b)
    >>> certify_cell(problem).radius
"""

from explorer.abstraction.certify import CertificateResult as CertificateResult
from explorer.abstraction.certify import certify_cell as certify_cell
from explorer.abstraction.engine import compute_abstraction as compute_abstraction
from explorer.abstraction.model import SCHEMA as SCHEMA
from explorer.abstraction.model import Abstraction as Abstraction
from explorer.abstraction.model import CellRecord as CellRecord
from explorer.abstraction.model import read_abstraction as read_abstraction
from explorer.abstraction.model import write_abstraction as write_abstraction
from explorer.abstraction.precision import add_precision as add_precision
from explorer.abstraction.precision import cell_precision as cell_precision
from explorer.abstraction.problem import NORMS as NORMS
from explorer.abstraction.problem import PERCEPT_DOMAIN as PERCEPT_DOMAIN
from explorer.abstraction.problem import CellProblem as CellProblem
from explorer.abstraction.radius import estimate_radius as estimate_radius
from explorer.abstraction.regression import MIN_SAMPLES as MIN_SAMPLES
from explorer.abstraction.regression import fit_affine as fit_affine
from explorer.abstraction.scan import brute_force_radius as brute_force_radius

__all__ = [
    "MIN_SAMPLES", "NORMS", "PERCEPT_DOMAIN", "SCHEMA", "Abstraction", "CellProblem",
    "CellRecord", "CertificateResult", "add_precision", "brute_force_radius", "cell_precision",
    "certify_cell", "compute_abstraction", "estimate_radius", "fit_affine", "read_abstraction",
    "write_abstraction",
]
