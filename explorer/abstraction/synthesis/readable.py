"""A certificate's V written for people: ``readable_formula(entry)``.

cert.json's ``expression`` is exact machine text, e.g. ``(((-0.0) * (y * 4.3859)) + (0.9078
* ((y * 4.3859) ** 2)) + ...``. Here it is read back (``python_backend.from_python``) and
each piece of V = max(pieces) is expanded into a sum of terms, like terms collected:

* coefficients to 4 significant digits; a term whose coefficient is 0 is left out;
* for the built-in templates, the state scaled by D's half-width gets a name, said once
  (``u = y / 0.228``, ``t = theta / 0.5236``); inside sin and cos the angle stays in radians;
* ``reach``'s turning term, h**2 + h |h| with h = sin(a / 2), is written R(a), with
  R(a) = 1 - cos(a) for a > 0, else 0 (also said once);
* powers are ``^``, products ``*``.

The formula is for reading only: the proof is about the exact expression. It is built from
the expression itself, not from the template's name, so it cannot drift from it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from explorer.abstraction.synthesis.templates import TEMPLATES
from explorer.errors import ExplorerError
from explorer.systems import expr as E
from explorer.systems.python_backend import from_python

DIGITS = 4
SCALED_NAMES = {"y": "u", "theta": "t"}
"""The names of the states scaled by D's half-width, as docs/certificates.md writes them."""
REACH_DEFINITION = "R(a) = 1 - cos(a) for a > 0, else 0"
_ZERO = 1e-12
"""A coefficient below this share of the piece's largest is a rounding remainder: left out."""

Monomial = tuple[tuple[str, int], ...]  # (atom, power), atoms in order of first appearance
Polynomial = dict[Monomial, float]


@dataclass(frozen=True)
class ReadableFormula:
    """V = max(pieces) (one piece: V itself), with what its names mean (``where``)."""

    pieces: tuple[str, ...]
    where: tuple[str, ...]

    def formula(self) -> str:
        """``V = max(u + 2.045*R(theta), ...)`` or ``V = 0.9078*u^2 + ...``."""
        body = self.pieces[0] if len(self.pieces) == 1 else f"max({', '.join(self.pieces)})"
        return f"V = {body}"

    def text(self) -> str:
        """The formula and, after "where", what its names mean."""
        return self.formula() + (f", where {'; '.join(self.where)}" if self.where else "")

    def __str__(self) -> str:
        return self.text()


def readable_formula(entry: Mapping[str, Any], digits: int = DIGITS) -> ReadableFormula:
    """The formula of a cert.json ``certificate`` entry (``expression``, ``template``,
    ``domain``) for people, coefficients to ``digits`` significant digits."""
    try:
        terms = from_python(str(entry["expression"]))
        domain = {str(k): (float(v[0]), float(v[1])) for k, v in entry["domain"].items()}
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as error:
        raise ExplorerError(f"malformed certificate entry ({error!r})") from None
    scales = {}
    if entry.get("template") in TEMPLATES:  # the built-ins scale y and theta by D
        scales = {k: domain[k][1] for k in SCALED_NAMES  # y before theta, as written
                  if k in domain and domain[k][0] == -domain[k][1]}
    writer = _Writer(scales, digits)
    polynomials = [writer.polynomial(t, angle=False) for t in terms]
    used = set().union(*(writer.names(p) for p in polynomials))
    where = [f"{SCALED_NAMES[k]} = {k} / {_number(hi, digits)}"
             for k, hi in scales.items() if SCALED_NAMES[k] in used]
    if "R" in used:
        where.append(REACH_DEFINITION)
    return ReadableFormula(tuple(writer.text(p) for p in polynomials), tuple(where))


def _number(value: float, digits: int) -> str:
    return f"{value:.{digits}g}"


class _Writer:
    """Expressions as polynomials over atoms (scaled states, states, sin(...), R(...), ...),
    and polynomials as text."""

    def __init__(self, scales: Mapping[str, float], digits: int) -> None:
        self.scales = dict(scales)
        self.digits = digits
        self.order: list[str] = [SCALED_NAMES[k] for k in self.scales]
        self.uses: dict[str, set[str]] = {}  # atom -> the scaled names and "R" in it

    def polynomial(self, node: E.Expr, angle: bool) -> Polynomial:
        """``node`` expanded; ``angle``: inside sin or cos, where states are not scaled."""
        if isinstance(node, E.Const):
            return {(): node.value}
        if isinstance(node, E.Var):
            if not angle and node.name in self.scales:
                return self._atom(SCALED_NAMES[node.name], self.scales[node.name])
            return self._atom(node.name)
        reach = self._reach_argument(node)
        if reach is not None:
            return self._atom(f"R({self.text(reach)})", uses={"R"} | self.names(reach))
        if isinstance(node, E.Add | E.Sub):
            sign = 1.0 if isinstance(node, E.Add) else -1.0
            return _sum(self.polynomial(node.a, angle), self.polynomial(node.b, angle), sign)
        if isinstance(node, E.Neg):
            return _scaled(self.polynomial(node.a, angle), -1.0)
        if isinstance(node, E.Mul):
            return _product(self.polynomial(node.a, angle), self.polynomial(node.b, angle))
        if isinstance(node, E.Square):
            inner = self.polynomial(node.a, angle)
            return _product(inner, inner)
        if isinstance(node, E.Div):
            top, bottom = self.polynomial(node.a, angle), self.polynomial(node.b, angle)
            if set(bottom) == {()}:
                return _scaled(top, 1.0 / bottom[()])
            return self._atom(f"{_grouped(self.text(top))} / {_grouped(self.text(bottom))}",
                              uses=self.names(top) | self.names(bottom))
        if isinstance(node, E.Sin | E.Cos):
            name = "sin" if isinstance(node, E.Sin) else "cos"
            inner = self.polynomial(node.a, angle=True)
            return self._atom(f"{name}({self.text(inner)})", uses=self.names(inner))
        if isinstance(node, E.Abs | E.Sqrt):
            name = "abs" if isinstance(node, E.Abs) else "sqrt"
            inner = self.polynomial(node.a, angle)
            return self._atom(f"{name}({self.text(inner)})", uses=self.names(inner))
        if isinstance(node, E.Atan2):
            quotient = self.polynomial(E.Div(node.a, node.b), angle)
            return self._atom(f"atan({self.text(quotient)})", uses=self.names(quotient))
        raise ExplorerError(f"a certificate's V holds a {type(node).__name__}, which has no "
                            "readable formula")

    def _atom(self, name: str, coefficient: float = 1.0,
              uses: set[str] | None = None) -> Polynomial:
        if name not in self.order:
            self.order.append(name)
        self.uses[name] = uses if uses is not None else (
            {name} if name in SCALED_NAMES.values() else set())
        return {((name, 1),): coefficient}

    def names(self, polynomial: Polynomial) -> set[str]:
        """The scaled names and "R" that the text of ``polynomial`` uses."""
        return set().union(*(self.uses[a] for m in _kept(polynomial) for a, _ in m))

    def _reach_argument(self, node: E.Expr) -> Polynomial | None:
        """a, where ``node`` is h**2 + h |h| with h = sin(a / 2) (``reach``'s R(a), which
        is 2 sin(a / 2)**2 = 1 - cos(a) for a > 0, else 0); None for anything else."""
        if not isinstance(node, E.Add):
            return None
        square, product = ((node.a, node.b) if isinstance(node.a, E.Square)
                           else (node.b, node.a))
        if not (isinstance(square, E.Square) and isinstance(product, E.Mul)):
            return None
        plain, absolute = ((product.a, product.b) if isinstance(product.b, E.Abs)
                           else (product.b, product.a))
        if not isinstance(absolute, E.Abs):
            return None
        sines = (square.a, plain, absolute.a)
        if not all(isinstance(s, E.Sin) for s in sines):
            return None
        halves = [self.polynomial(s.a, angle=True) for s in sines]  # type: ignore[attr-defined]
        if any(h != halves[0] for h in halves[1:]):
            return None
        return _scaled(halves[0], 2.0)

    def text(self, polynomial: Polynomial) -> str:
        """``0.9078*u^2 - 1.2*u*t + 3``: terms by degree, then by the order of the atoms."""
        kept = _kept(polynomial)
        if not kept:
            return "0"

        def key(monomial: Monomial) -> tuple[int, tuple[int, ...]]:
            powers = dict(monomial)
            return sum(powers.values()), tuple(-powers.get(a, 0) for a in self.order)

        out = ""
        for monomial in sorted(kept, key=key):
            coefficient = kept[monomial]
            number = _number(abs(coefficient), self.digits)
            factors = [a if p == 1 else f"{a}^{p}"
                       for a, p in sorted(monomial, key=lambda f: self.order.index(f[0]))]
            body = "*".join(factors if number == "1" and factors else [number, *factors])
            if not out:
                out = f"-{body}" if coefficient < 0 else body
            else:
                out += f" - {body}" if coefficient < 0 else f" + {body}"
        return out


def _kept(polynomial: Polynomial) -> Polynomial:
    """The terms the text shows: not 0, nor a rounding remainder of the largest."""
    largest = max((abs(c) for c in polynomial.values()), default=0.0)
    return {m: c for m, c in polynomial.items() if c != 0 and abs(c) > _ZERO * largest}


def _grouped(text: str) -> str:
    """``text`` in parentheses where it is a sum (a quotient's part)."""
    return f"({text})" if " " in text or text.startswith("-") else text


def _sum(a: Polynomial, b: Polynomial, sign: float = 1.0) -> Polynomial:
    out = dict(a)
    for monomial, c in b.items():
        out[monomial] = out.get(monomial, 0.0) + sign * c
    return out


def _scaled(a: Polynomial, factor: float) -> Polynomial:
    return {m: factor * c for m, c in a.items()}


def _product(a: Polynomial, b: Polynomial) -> Polynomial:
    out: Polynomial = {}
    for ma, ca in a.items():
        for mb, cb in b.items():
            powers = dict(ma)
            for atom, p in mb:
                powers[atom] = powers.get(atom, 0) + p
            monomial = tuple(sorted(powers.items()))
            out[monomial] = out.get(monomial, 0.0) + ca * cb
    return out


def abstraction_formula(document: Mapping[str, Any]) -> ReadableFormula | None:
    """The readable V of an abstraction made with a certificate (its ``invariant_form``'s
    ``certificate`` entry); None for any other abstraction."""
    entry = (document.get("invariant_form") or {}).get("certificate")
    return None if entry is None else readable_formula(entry)
