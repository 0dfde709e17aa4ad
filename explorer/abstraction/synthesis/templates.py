"""Templates of a certificate: V(x) = max_k term_k(x; p), terms in the state and parameters p.

A template is a tuple of expressions (``explorer.systems.expr``) in the partition domain's
state names and the template's parameter names. Fixing the parameters gives a ``Candidate``,
whose terms every back end evaluates: numpy, intervals (the checker), and, through the one
expression ``max(a, b) = (a + b + |a - b|) / 2``, Pyomo and C.

Built-in templates (scaled by the domain D = [-Y, Y] x [-T, T] so parameters are of order 1):

* ``quadratic``: V = (y/Y)**2 + 2 p0 (y/Y)(theta/T) + p1 (theta/T)**2 (an ellipse);
* ``reach``: V = max over s = +1, -1 of
  s y/Y + p0 R(s theta)/R(T) + p2 R(-s theta)/R(T) + p1 s sin(theta)/sin(T),
  R(a) = 1 - cos(a) for a > 0 and 0 otherwise: the lateral offset a vehicle reaches if it
  turns back at a constant rate (its turning radius times 1 - cos theta when heading away
  from the centre line, the p0 term; p2 the same when heading towards it), plus a tilt
  p1 sin(theta), without which V would be constant along the dynamics at theta = 0 and no
  proof could close;
* ``poly2``, ``poly3``, ``poly4``: V = sum of p_k u**i t**j over 1 <= i + j <= N with
  u = y/Y, t = theta/T (5, 9 and 14 coefficients); no constant term (the level takes it);
* ``polytope``: V = max over K pieces (``pieces``, default 4) of p_2k u + p_2k+1 t, so Inv
  is D cut by K half-planes. A piece has no constant: a polytope around the centre of D,
  {a_k . x + b_k <= c}, is {a_k . x / (c - b_k) <= 1}, and V(0) = 0 at the closed loop's
  rest point is what lets V decrease along it (the linear program asks for that).

The polynomials are linear in their parameters (a sum of parameter times state expression),
which the learner's linear program needs (``lp_learner``); reach, quadratic and polytope go
to differential evolution.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from explorer.errors import ExplorerError
from explorer.systems import System, numpy_backend
from explorer.systems import expr as E
from explorer.systems.python_backend import max_text, to_python

DEFAULT_TEMPLATES = ("poly4",)
"""What ``explorer certificate`` and ``explorer run --certificate auto`` search by default:
the quartic needs no knowledge of the system, proved the largest share of D on the user
systems measured and within a point of ``reach`` on the AgBot, and its V has no sin or cos,
so CBMC decides its cells several times faster (docs/certificates.md)."""
POLY_DEGREES = (2, 3, 4)
TEMPLATES = ("reach", "quadratic", *(f"poly{n}" for n in POLY_DEGREES), "polytope")
DEFAULT_PIECES = 4
MAX_PIECES = 12
LINEAR_BOUND = 100.0
"""|p| of the polynomials (coefficients on the domain scaled to [-1, 1])."""
PIECE_BOUND = 3.0
"""|p| of the polytope's pieces, differential evolution's box (the level takes the scale)."""


@dataclass(frozen=True, eq=False)
class Candidate:
    """A template with its parameters fixed: V = max of ``terms`` (expressions in the state)."""

    template: str
    parameters: tuple[tuple[str, float], ...]
    terms: tuple[E.Expr, ...]

    def parameter_dict(self) -> dict[str, float]:
        return dict(self.parameters)

    def label(self) -> str:
        """``reach(p0=1.25, p1=0.1)``: the template and its parameters, short."""
        return f"{self.template}({', '.join(f'{k}={v:.6g}' for k, v in self.parameters)})"

    def expression(self) -> E.Expr:
        """V as one expression (max written with |.|), for back ends without a max."""
        out = self.terms[0]
        for term in self.terms[1:]:
            out = 0.5 * (out + term + E.fabs(out - term))
        return out

    def text(self) -> str:
        """V as Python text over the state names (see ``explorer.systems.python_backend``)."""
        return max_text([to_python(t) for t in self.terms])

    def values(self, env: Mapping[str, np.ndarray]) -> np.ndarray:
        """V at states given as arrays of the state names."""
        n = np.broadcast(*env.values()).shape
        parts = [np.broadcast_to(numpy_backend.evaluate(t, env), n) for t in self.terms]
        return np.max(np.stack(parts), axis=0)


@dataclass(frozen=True, eq=False)
class Template:
    """A family of candidates (see the module docstring).

    Attributes:
        name: how the certificate records it.
        parameters: names of the free parameters (Var nodes of ``terms``).
        bounds: (low, high) of each parameter, the learner's search box.
        terms: expressions in the state names and the parameters; V = their maximum.
    """

    name: str
    parameters: tuple[str, ...]
    bounds: tuple[tuple[float, float], ...]
    terms: tuple[E.Expr, ...]
    learner: str = "auto"
    """"auto": the linear program when every term is linear in the parameters, else
    differential evolution; "evolution": differential evolution always."""

    def __post_init__(self) -> None:
        if not self.parameters:
            raise ExplorerError(f"template {self.name!r} has no free parameters: nothing to "
                                "search; give at least one parameter name")
        if len(self.bounds) != len(self.parameters):
            raise ExplorerError(f"template {self.name!r}: {len(self.parameters)} parameters "
                                f"but {len(self.bounds)} bounds")
        if not self.terms:
            raise ExplorerError(f"template {self.name!r} has no terms")
        used = set().union(*(E.free_variables(t) for t in self.terms))
        unused = [p for p in self.parameters if p not in used]
        if unused:
            raise ExplorerError(f"template {self.name!r}: parameters {unused} occur in no term")
        if self.learner not in ("auto", "evolution"):
            raise ExplorerError(f"template {self.name!r}: learner must be 'auto' or "
                                f"'evolution', got {self.learner!r}")
        for name, (lo, hi) in zip(self.parameters, self.bounds):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ExplorerError(f"template {self.name!r}: bounds of {name} must be "
                                    f"finite with low < high, got ({lo}, {hi})")

    def state_names(self) -> set[str]:
        used = set().union(*(E.free_variables(t) for t in self.terms))
        return used - set(self.parameters)

    def instantiate(self, values: Sequence[float]) -> Candidate:
        if len(values) != len(self.parameters):
            raise ExplorerError(f"template {self.name!r} takes {len(self.parameters)} "
                                f"parameters, got {len(values)}")
        fixed = {p: E.Const(float(v)) for p, v in zip(self.parameters, values)}
        terms = tuple(E.without_zero_terms(E.substitute(t, fixed)) for t in self.terms)
        return Candidate(self.name, tuple((p, float(v)) for p, v in zip(self.parameters, values)),
                         terms)


def _scales(system: System) -> tuple[float, float]:
    """Half-widths (Y, T) of the domain, which must be centred on 0 for the built-ins."""
    out = []
    for axis in ("y", "theta"):
        if axis not in system.domain:
            raise ExplorerError(f"{system.name}: the built-in templates need a domain over "
                                "y and theta")
        lo, hi = system.domain[axis]
        if not (lo < 0 < hi and math.isclose(-lo, hi, rel_tol=1e-9)):
            raise ExplorerError(f"{system.name}: the built-in templates need a domain "
                                f"symmetric about 0; {axis} is in [{lo}, {hi}]")
        out.append(float(hi))
    return out[0], out[1]


def builtin_template(name: str, system: System, pieces: int = DEFAULT_PIECES) -> Template:
    """The built-in template ``name`` for the domain of ``system`` (``pieces``: the
    polytope's)."""
    y_half, t_half = _scales(system)
    u = E.Var("y") * (1.0 / y_half)
    t = E.Var("theta") * (1.0 / t_half)
    if name.startswith("poly") and name[4:] in {str(n) for n in POLY_DEGREES}:
        return polynomial_template(int(name[4:]), u, t)
    if name == "polytope":
        return polytope_template(pieces, u, t)
    p0, p1 = E.Var("p0"), E.Var("p1")
    if name == "quadratic":
        return Template("quadratic", ("p0", "p1"), ((-1.0, 1.0), (0.05, 20.0)),
                        (E.square(u) + 2.0 * p0 * u * t + p1 * E.square(t),))
    if name == "reach":
        theta = E.Var("theta")
        tilt = E.sin(theta) * (1.0 / math.sin(t_half))
        scale = 1.0 / _turned_away(t_half)
        up, down = _turned_away_expr(theta) * scale, _turned_away_expr(-theta) * scale
        p2 = E.Var("p2")
        return Template("reach", ("p0", "p1", "p2"), ((0.0, 4.0), (-1.0, 1.0), (0.0, 4.0)),
                        (u + p0 * up + p2 * down + p1 * tilt,
                         -u + p0 * down + p2 * up - p1 * tilt))
    raise ExplorerError(f"unknown template {name!r}; choose one of {', '.join(TEMPLATES)}")


def polynomial_template(degree: int, u: E.Expr, t: E.Expr) -> Template:
    """``poly<degree>``: every monomial u**i t**j with 1 <= i + j <= degree, one parameter
    each (powers by squaring, which the interval arithmetic encloses tighter than products)."""
    powers_u, powers_t = _powers(u, degree), _powers(t, degree)
    monomials = []
    for total in range(1, degree + 1):
        for i in range(total, -1, -1):
            parts = [p for p in (powers_u[i], powers_t[total - i]) if p is not None]
            monomials.append(parts[0] if len(parts) == 1 else parts[0] * parts[1])
    names = tuple(f"p{k}" for k in range(len(monomials)))
    return Template(f"poly{degree}", names, tuple((-LINEAR_BOUND, LINEAR_BOUND) for _ in names),
                    (_weighted_sum(names, monomials),))


def polytope_template(pieces: int, u: E.Expr, t: E.Expr) -> Template:
    """``polytope``: max over the pieces of p_2k u + p_2k+1 t, searched by differential
    evolution (the linear program's decrease along the closed loop, which a max of linear
    pieces must meet at every sample, proved nothing on the AgBot or the unicycle)."""
    if not 2 <= pieces <= MAX_PIECES:
        raise ExplorerError(f"--pieces must be in [2, {MAX_PIECES}], got {pieces}")
    names = tuple(f"p{k}" for k in range(2 * pieces))
    terms = tuple(_weighted_sum(names[2 * k:2 * k + 2], (u, t)) for k in range(pieces))
    return Template("polytope", names, tuple((-PIECE_BOUND, PIECE_BOUND) for _ in names),
                    terms, learner="evolution")


def _powers(x: E.Expr, degree: int) -> list[E.Expr | None]:
    """x**0 .. x**degree (None for x**0), built by squaring where the power is even."""
    out: list[E.Expr | None] = [None, x]
    for k in range(2, degree + 1):
        half = out[k // 2]
        assert half is not None
        out.append(E.square(half) if k % 2 == 0 else x * out[k - 1])
    return out[:degree + 1]


def _weighted_sum(names: Sequence[str], parts: Sequence[E.Expr]) -> E.Expr:
    out = E.Var(names[0]) * parts[0]
    for name, part in zip(names[1:], parts[1:]):
        out = out + E.Var(name) * part
    return out


def _turned_away(angle: float) -> float:
    """1 - cos(angle) for angle > 0, else 0: what turning back from ``angle`` costs."""
    return 1.0 - math.cos(angle) if angle > 0 else 0.0


def _turned_away_expr(angle: E.Expr) -> E.Expr:
    """``_turned_away`` as an expression: with h = sin(angle / 2), h**2 + h |h|."""
    h = E.sin(0.5 * angle)
    return E.square(h) + h * E.fabs(h)
