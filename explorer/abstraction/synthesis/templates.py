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
  proof could close.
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

TEMPLATES = ("reach", "quadratic")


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
        terms = tuple(E.substitute(t, fixed) for t in self.terms)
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


def builtin_template(name: str, system: System) -> Template:
    """The built-in template ``name`` for the domain of ``system``."""
    y_half, t_half = _scales(system)
    u = E.Var("y") * (1.0 / y_half)
    t = E.Var("theta") * (1.0 / t_half)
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


def _turned_away(angle: float) -> float:
    """1 - cos(angle) for angle > 0, else 0: what turning back from ``angle`` costs."""
    return 1.0 - math.cos(angle) if angle > 0 else 0.0


def _turned_away_expr(angle: E.Expr) -> E.Expr:
    """``_turned_away`` as an expression: with h = sin(angle / 2), h**2 + h |h|."""
    h = E.sin(0.5 * angle)
    return E.square(h) + h * E.fabs(h)
