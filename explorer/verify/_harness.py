"""CBMC harness for one cell: state in the cell, percept in the cell's ball, one closed-loop step.

The harness is C generated from the ONE system definition (``System.c_source``, with sin, cos
and atan2 replaced by the sound encodings of ``_encoding``) plus a ``main`` that

1. picks a nondeterministic state: x in the system's x range, (y, theta) in the cell (closed);
2. computes the ground truth m*(x) and the centre c = A m*(x) + b of the cell's ball;
3. picks a nondeterministic percept z in the ball ||z - c|| <= r (first boxed to the ball's
   bounding box over the whole cell, so the squares cannot overflow), either by
   ``__CPROVER_assume`` (mode ``assume``) or as the contract of ``explorer_perceive`` with
   ``__CPROVER_requires`` / ``__CPROVER_ensures`` as in the paper's listing (mode
   ``contract``; ``goto-instrument --replace-call-with-contract`` turns it into the same
   assumption);
4. runs ``PREFIX_step`` (controller, then dynamics) and asserts
   ``V(m*(next)) <= V(m*(state))`` and that the next state is not unsafe.

Arithmetic (``HarnessOptions.arithmetic``):

* ``"double"``: the generated C exactly as ``c_source`` writes it (IEEE binary64). The ball is
  inflated by a relative and absolute 2**-40, far more than the rounding of the centre and
  of the norm (a few 1e-16), so every double percept whose exact distance to the exact
  centre is at most r is admitted.
* ``"fixed"``: the same C with every ``double`` replaced by CBMC's fixed-point type
  ``__CPROVER_fixedbv[32][24]`` (``explorer_real``; the authors used [32][16]) and every literal
  cast to it: a fixed-point implementation of the same controller and dynamics. Cell bounds
  are rounded outward to the grid 2**-24, the squares of the ball are computed exactly in a
  wider fixed-point type and its bound is rounded up, so every fixed-point state in the cell
  and every fixed-point percept in the ball is covered.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from explorer.abstraction.invariant_form import DECREASE, InvariantForm
from explorer.errors import ExplorerError
from explorer.partition import AXES as STATE_QUANTITIES  # the state axes a cell bounds
from explorer.systems import STATE_NAMES, System, c_backend, interval
from explorer.systems import expr as E
from explorer.verify import _encoding, _increments
from explorer.verify._cbmc import C_DIR

if TYPE_CHECKING:
    from explorer.verify._pieces import Piece

Mode = Literal["assume", "contract"]
Norm = Literal["l2", "l1", "linf"]
Arithmetic = Literal["fixed", "double"]
Comparison = Literal["increment", "rounded"]
Ball = Literal["narrow", "wide"]

BALL_SLACK = 2.0**-40
RANGE_SLACK = {"double": 1e-9, "fixed": 2.0**-10}
"""Widening (relative and absolute) of the interval ranges of the transcendental arguments:
tiny for double (rounding only), about 1e-3 for fixed point (its rounding accumulates)."""
FIXED_WIDTH = 32
ENCODING_NAMES = {"sin": "explorer_sin", "cos": "explorer_cos", "atan": "explorer_atan2"}
DEFAULTS = {
    # arithmetic: (polynomial precision, tolerance, max degree)
    "fixed": ("fixed", 1e-5, 4),
    "double": ("double", 1e-8, _encoding.MAX_DEGREE),
}


@dataclass(frozen=True)
class HarnessOptions:
    """How a harness encodes the cell.

    Attributes:
        arithmetic: the program's arithmetic, "fixed" (fixedbv[32][24], default: tractable)
            or "double" (the IEEE program itself; minutes per cell).
        precision: type in which the polynomials are evaluated for the double program
            ("double" or "float"); fixed point always uses fixed point.
        tolerance: target bound on each encoding's error (the lowest degree that meets it).
        max_degree: highest polynomial degree tried.
        degree: force this degree (whatever the bound).
        mode: the abstraction as an assumption in ``main`` or as a contract.
        fixed_width, fraction_bits: W and F of fixedbv[W][F].
        lemmas: each encoding's argument-range assertion is followed by the assumption of
            the same range (assert, then assume: CBMC proves the range, so the claim is the
            same; the later assertions may use it). For benchmarks/bench_cbmc.py only: it
            measured no gain (docs/results.md), and explorer verify never sets it.
        comparison: how the decrease form's V(m*(next)) <= V(m*(now)) is checked in the
            fixed-point program: "increment" (default) for the exact V, by increments
            (``_increments``; where V's expression allows it), "rounded" for V evaluated
            twice in the program's fixed point. Measured: docs/results.md.
        ball: the fixed-point l2 ball in assume mode: "narrow" (default): the differences
            first bounded by r (implied by the ball), scaled by a power of two so that r S
            lies in (1/2, 1], then squared in explorer_real (``ball_condition``: a superset of
            the exact ball's percepts, its radius larger by a factor below 1 + 6e-7); "wide"
            (and always in contract mode, whose ensures clause has no variables): squared exactly in
            explorer_wide (a multiplier of twice the width).
    """

    arithmetic: Arithmetic = "fixed"
    precision: _encoding.Precision | None = None
    tolerance: float | None = None
    max_degree: int | None = None
    degree: int | None = None
    mode: Mode = "assume"
    fixed_width: int = FIXED_WIDTH
    fraction_bits: int = _encoding.FIXED_FRACTION
    lemmas: bool = False
    comparison: Comparison = "increment"
    ball: Ball = "narrow"

    def resolved(self) -> tuple[_encoding.Precision, float, int]:
        if self.arithmetic not in DEFAULTS:
            raise ExplorerError(f"unknown arithmetic {self.arithmetic!r}; choose fixed or double")
        precision, tolerance, max_degree = DEFAULTS[self.arithmetic]
        if self.arithmetic == "fixed" and (
            self.fixed_width % 8 or not 0 < self.fraction_bits < self.fixed_width
        ):  # CBMC passes the state arrays by pointer: whole bytes only
            raise ExplorerError(
                f"fixedbv[{self.fixed_width}][{self.fraction_bits}]: the width must be a "
                "multiple of 8 and the fraction bits between 0 and the width"
            )
        if self.comparison not in ("increment", "rounded"):
            raise ExplorerError(
                f"unknown comparison {self.comparison!r}; choose increment or rounded")
        if self.ball not in ("narrow", "wide"):
            raise ExplorerError(f"unknown ball {self.ball!r}; choose narrow or wide")
        if self.arithmetic == "double" and self.precision is not None:
            if self.precision not in ("double", "float"):
                raise ExplorerError("the double program's polynomials are float or double")
            precision = self.precision
        return (
            precision,
            self.tolerance if self.tolerance is not None else tolerance,
            self.max_degree if self.max_degree is not None else max_degree,
        )

    @property
    def name(self) -> str:
        precision, _, _ = self.resolved()
        lemmas = "+lemmas" if self.lemmas else ""
        if self.arithmetic == "fixed":
            extra = "+increment" if self.comparison == "increment" else ""
            extra += "+narrow-ball" if self.ball == "narrow" and self.mode == "assume" else ""
            return f"fixed{self.fixed_width}.{self.fraction_bits}+poly{lemmas}{extra}"
        return f"double+poly-{precision}{lemmas}"


@dataclass
class Harness:
    source: str
    radius: float  # the radius checked (r; for r = inf the percept domain box is checked)
    percept_box: dict[str, tuple[float, float]]
    encodings: dict[str, _encoding.Approximation]
    options: HarnessOptions
    properties: dict[str, str] = field(default_factory=dict)  # description -> kind
    form: InvariantForm = DECREASE
    comparison: Comparison = "rounded"  # how the invariant was checked (``uses_increments``)

    def encoding_summary(self) -> dict:
        precision, tolerance, max_degree = self.options.resolved()
        return {
            "name": self.options.name,
            "arithmetic": self.options.arithmetic,
            "mode": self.options.mode,
            "polynomial_precision": precision,
            "tolerance": tolerance,
            "max_degree": max_degree,
            "comparison": self.comparison,
            "claim": claim(self.options, self.form, increments=self.comparison == "increment"),
            "functions": {
                name: {"range": [a.lo, a.hi], "degree": a.degree, "error": a.error}
                for name, a in self.encodings.items()
            },
        }


def uses_increments(options: HarnessOptions, form: InvariantForm, system: System,
                    invariant: str) -> bool:
    """Whether the harness checks the invariant by increments (``_increments``): the
    fixed-point decrease form with ``comparison="increment"``, for a V the rules cover."""
    return (options.arithmetic == "fixed" and options.comparison == "increment"
            and not form.sublevel and _increments.supported(system, invariant))


def claim(options: HarnessOptions, form: InvariantForm = DECREASE, *,
          increments: bool = False) -> str:
    """What a VERIFIED result means under these options, in one paragraph (``increments``:
    the invariant was checked by increments, ``uses_increments``)."""
    text = _claim_decrease(options)
    if increments:
        text = text.replace(
            "satisfies V(m*(next)) <= V(m*(now))",
            "satisfies V(m*(next)) <= V(m*(now)) for the exact tracking error V (real "
            "arithmetic and the exact sin, cos and atan at the percepts m*(now) and m*(next) "
            "of the program's state and next state; checked by increments with proven "
            "bounds on every rounding and on each polynomial's error)",
        )
    if form.terms:  # a certificate's V, a function of the state
        return text.replace(
            "satisfies V(m*(next)) <= V(m*(now))",
            f"satisfies, whenever V(now) <= c = {form.level!r} for the certificate's V = "
            f"{json.loads(form.certificate)['expression']} (evaluated in the program's "
            "arithmetic, with the same sin and cos encodings; the state lies in Inv), that "
            "the next state lies in the partition domain D, V(next) <= c",
        )
    if form.sublevel:  # the same program, asked about the states of Inv_c only
        text = text.replace(
            "satisfies V(m*(next)) <= V(m*(now))",
            f"satisfies, whenever V(m*(now)) <= c = {form.level!r} (the state lies in Inv_c), "
            "that the next state lies in the partition domain D, V(m*(next)) <= c",
        )
    return text


def _claim_decrease(options: HarnessOptions) -> str:
    if options.arithmetic == "fixed":
        q = 2.0**-options.fraction_bits
        return (
            f"For every fixed-point state (x, y, theta) with (y, theta) in the cell and every "
            f"fixed-point percept in the cell's ball (or in the percept domain for radius inf), "
            f"the generated C program with every double replaced by __CPROVER_fixedbv"
            f"[{options.fixed_width}][{options.fraction_bits}] (a fixed-point implementation "
            f"of the same controller and dynamics, resolution {q:.3g}), and with each call of sin, "
            f"cos and atan2 returning any fixed-point value within the encoding's error bound "
            f"of a polynomial (a bound that covers the exact value plus one fixed-point ulp), "
            f"satisfies V(m*(next)) <= V(m*(now)) and |next| within the safe set, and every "
            f"argument stays in the range where the bound is proven. It is a statement about "
            f"that fixed-point program, not about the double program."
        )
    return (
        "For every double state (x, y, theta) with (y, theta) in the cell and every double "
        "percept in the cell's ball (or in the percept domain for radius inf), the generated "
        "C program in IEEE binary64 (round to nearest, as CBMC models it), with each call of "
        "sin, cos and atan2 returning any double within the encoding's error bound of a "
        "polynomial (a bound that covers every libm within 2**-50 of the exact value), "
        "satisfies V(m*(next)) <= V(m*(now)) and the next state is safe, and every argument "
        "stays in the range where the bound is proven."
    )


def _centre_expressions(system: System, A: np.ndarray, b: np.ndarray) -> list[E.Expr]:
    gt = [system.ground_truth_exprs["d"], system.ground_truth_exprs["psi"]]
    return [A[k, 0] * gt[0] + A[k, 1] * gt[1] + b[k] for k in range(2)]


def _widen(lo: float, hi: float, slack: float) -> tuple[float, float]:
    return lo - slack * (1.0 + abs(lo)), hi + slack * (1.0 + abs(hi))


def _enclose(expression: E.Expr, boxes: dict) -> tuple[float, float]:
    lo, hi = interval.enclose(expression, boxes)
    return float(np.min(lo)), float(np.max(hi))


def transcendental_ranges(
    system: System, invariant: str, boxes: dict, extra: Sequence[E.Expr] = ()
) -> tuple[dict[str, tuple[float, float]], float | None]:
    """Hull of the arguments of sin, cos and atan (a / b of atan2) over all call sites
    (``extra``: more expressions the harness evaluates, a certificate's V now and next).

    Returns the ranges and the common constant divisor of atan2 (None if not constant).
    """
    roots = list(system.next_state_expressions().values())
    roots += list(system.invariant_expressions(invariant))
    roots.append(system.control)
    roots += list(extra)
    sites: dict[str, list[E.Expr]] = {"sin": [], "cos": [], "atan": []}
    divisors: set[float | None] = set()
    seen: set[int] = set()
    for root in roots:
        for node in E.walk(root):
            if id(node) in seen:
                continue
            seen.add(id(node))
            if isinstance(node, E.Sin):
                sites["sin"].append(node.a)
            elif isinstance(node, E.Cos):
                sites["cos"].append(node.a)
            elif isinstance(node, E.Atan2):
                sites["atan"].append(E.Div(node.a, node.b))
                if isinstance(node.b, E.Const):
                    divisors.add(node.b.value)
                else:
                    divisors.add(None)
                    b_lo, _ = _enclose(node.b, boxes)
                    if not b_lo > 0:
                        raise ExplorerError(
                            "atan2(a, b) needs b > 0 over the cell for the atan encoding"
                        )
    ranges = {}
    for name, args in sites.items():
        if not args:
            continue
        bounds = [_enclose(a, boxes) for a in args]
        lo, hi = min(b[0] for b in bounds), max(b[1] for b in bounds)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ExplorerError(f"unbounded argument range for {name} over the cell")
        ranges[name] = (lo, hi)
    divisor = None
    if len(divisors) == 1:
        (only,) = divisors
        divisor = only
    return ranges, divisor


_LITERAL = re.compile(r"(?<![\w.])(\d+\.\d*(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?![\w.])")


def to_fixed_point(source: str) -> str:
    """The system's generated C with ``double`` -> ``explorer_real`` and literals cast to it."""
    code = re.sub(r"\bdouble\b", "explorer_real", source)
    code = code.replace("#include <math.h>", "/* (math.h not used: fixed point) */")
    return _LITERAL.sub(lambda m: f"((explorer_real){m.group(1)})", code)


class _Literals:
    """C literals in the harness's arithmetic, rounded in a chosen direction for fixed point."""

    def __init__(self, options: HarnessOptions) -> None:
        self.fixed = options.arithmetic == "fixed"
        self.bits = options.fraction_bits

    def __call__(self, value: float, direction: str = "nearest") -> str:
        value = float(value)
        if self.fixed:
            value = float(_encoding.grid(value, self.bits, direction))
            return f"((explorer_real){value.hex()})"
        return value.hex()

    @property
    def ulp(self) -> float:
        return 2.0**-self.bits if self.fixed else 0.0


NARROW_MAX_RADIUS = 1.0
"""Up to this radius the narrow ball's scale S is a power of two >= 1 (exact in fixed point)."""


MAX_SCALE_FACTOR = 64.0
"""The largest power of two written as one literal of the narrow ball's scale: a literal
must fit fixedbv[32][24] (below 128), and CBMC 6.6 casts a larger one to 0."""


def scaled_difference_c(name: str, difference: str, scale: float, lit: _Literals) -> str:
    """C declaring ``name`` = difference * scale (a power of two), each step a variable and a
    factor of at most MAX_SCALE_FACTOR: exact, and no literal or product of literals that
    the fixed-point type cannot hold (CBMC folds the products of an inline expression)."""
    lines, value, step = [], f"({difference})", 0
    while scale > 1.0 or not lines:
        factor = min(scale, MAX_SCALE_FACTOR)
        scale /= factor
        target = name if scale <= 1.0 else f"{name}_{step}"
        lines.append(f"    explorer_real {target} = {value} * {lit(factor)};"
                     " /* exact: a power of two */\n")
        value, step = target, step + 1
    return "".join(lines)


def narrow_scale(norm: Norm, radius: float, lit: _Literals) -> float | None:
    """The narrow ball's scale S (a power of two, r S in (1/2, 1]), or None where the ball
    is squared wide (double, l1/linf, r = 0 or r > NARROW_MAX_RADIUS)."""
    r = float(radius)
    if not (lit.fixed and norm == "l2" and 0 < r <= NARROW_MAX_RADIUS):
        return None
    return 2.0 ** math.floor(math.log2(1.0 / r))


def ball_condition(norm: Norm, e0: str, e1: str, radius: float, lit: _Literals,
                   scaled: tuple[str, str] | None = None) -> str:
    """C condition ||(e0, e1)|| <= radius, over-approximating the exact ball.

    double: the bound is inflated by 2**-40 (relative and absolute), for the rounding of the
    centre and of the norm. fixed point: the ball is around the centre the fixed-point program
    computes; e0 and e1 are exact differences, their squares are exact in ``explorer_wide``
    (2F fraction bits) and the bound is r**2 rounded up to that grid (radius 0: the centre).
    ``scaled`` (the narrow ball, where ``narrow_scale`` gives S): the names of variables
    that hold e0 S and e1 S (exact: S = 2**s >= 1). The condition is |e0|, |e1| <= r rounded
    up (every percept of the ball has them) and (e0 S)**2 + (e1 S)**2 <= (r S)**2 + 2q
    rounded up, squared in explorer_real (each square within one grid step q of the exact
    one). Every percept of the exact ball passes; one that passes has
    |e|**2 <= r**2 + 5 q / S**2 <= r**2 (1 + 20q): the radius is at most 1 + 10q
    (< 1 + 6e-7 for q = 2**-24) times r. The squares stay near 1 (no overflow). The scaled
    differences must be variables, and S is applied in factors of at most 64
    (``scaled_difference_c``): CBMC 6.6 folds (e S) * (e S) into e * e * (S * S), and S * S,
    like a literal S of 128 or more, does not fit the fixed-point type: it becomes 0 and the
    squares vanish (it admitted percepts at 1.12 and 1.14 r).
    """
    if float(radius) == 0.0 and lit.fixed:  # the centre itself: no squares to compute
        return f"({e0}) == 0 && ({e1}) == 0 /* r = 0: the centre */"
    if lit.fixed:  # the centre is the fixed-point program's: no slack for its rounding
        r = float(radius)
    else:
        r = radius * (1 + BALL_SLACK) + BALL_SLACK
    fabs = "explorer_fabs" if lit.fixed else "fabs"
    if norm == "l2":
        r2 = float(np.nextafter(r * r * (1 + 2.0**-45), np.inf)) if r > 0 else 0.0
        scale = narrow_scale(norm, radius, lit) if scaled else None
        if scale is not None:
            box = lit(r, "up")
            s0, s1 = scaled
            bound = lit(r2 * scale * scale + 2 * lit.ulp, "up")
            return (f"{fabs}({e0}) <= {box} && {fabs}({e1}) <= {box} && "
                    f"{s0} * {s0} + {s1} * {s1} <= {bound} "
                    f"/* r = {radius!r}; differences times {scale:g}, squares rounded */")
        if lit.fixed:
            # exact: a difference of grid values squared lies on the grid 2**-2F
            w0, w1 = f"((explorer_wide)({e0}))", f"((explorer_wide)({e1}))"
            bound = float(_encoding.grid(r2, 2 * lit.bits, "up"))
            return (f"{w0} * {w0} + {w1} * {w1} <= ((explorer_wide){bound.hex()}) "
                    f"/* r = {radius!r} */")
        return f"({e0}) * ({e0}) + ({e1}) * ({e1}) <= {r2.hex()} /* r = {radius!r} */"
    if norm == "linf":
        bound = lit(r, "up")
        return f"{fabs}({e0}) <= {bound} && {fabs}({e1}) <= {bound} /* r = {radius!r} */"
    if norm == "l1":
        r1 = float(np.nextafter(r * (1 + 2.0**-45), np.inf))
        return f"{fabs}({e0}) + {fabs}({e1}) <= {lit(r1, 'up')} /* r = {radius!r} */"
    raise ExplorerError(f"unknown norm {norm!r}; choose l2, l1 or linf")


def fixed_sqrt_c(fraction_bits: int) -> str:
    """``explorer_sqrt`` for the fixed-point program: sqrt rounded down to the grid.

    It stays in fixed point: CBMC does not convert between fixedbv and floating point (it
    warns "ignoring typecast" and leaves the result unconstrained), so a sqrt computed in
    double and cast back is any value at all. The root r is pinned by exact squares:
    r * r <= v < (r + q)**2, q = 2**-F, computed in fixedbv[2W][2F], which holds the square
    of every fixed-point value (``explorer_wide`` would wrap around for r above 2**((W-F)/2)
    and let a huge r through). That is one value for each v (a monotone function), so
    V3(next) <= V3(now) compares like the exact roots up to one grid step.
    """
    q = f"((explorer_square){(2.0**-fraction_bits).hex()})"
    return (
        "/* sqrt (V3 only): the largest grid value r >= 0 with r * r <= v (sqrt rounded down\n"
        " * to the grid), pinned by exact squares in a type that holds every square (no\n"
        " * wrap-around). Not through double: CBMC ignores casts between fixedbv and floating\n"
        " * point (the result would be free). */\n"
        "typedef __CPROVER_fixedbv[2 * EXPLORER_FIXED_WIDTH][2 * EXPLORER_FIXED_FRACTION]"
        " explorer_square;\n"
        "static explorer_real explorer_sqrt(explorer_real v) {\n"
        "    if (v <= 0) return 0;\n"
        "    explorer_real r = nondet_explorer_real();\n"
        "    explorer_square low = (explorer_square)r;\n"
        f"    explorer_square high = low + {q};\n"
        "    explorer_square wide_v = (explorer_square)v;\n"
        "    __CPROVER_assume(r >= 0 && low * low <= wide_v && wide_v < high * high);\n"
        "    return r;\n"
        "}\n"
    )


def invariant_comparison(
    system: System, invariant: str, prefix: str, math: dict[str, str]
) -> tuple[str, str]:
    """The C function the invariant's assertion compares, and C to add for it.

    A tracking error sqrt(a) (V3) is compared through its radicand: a, a' >= 0, so
    sqrt(a') <= sqrt(a) exactly when a' <= a. The assertion is the same in exact arithmetic,
    at least as strict in the rounded one (equal rounded roots of a' > a fail it), and CBMC
    encodes no root. Any other tracking error is compared as it is.
    """
    root = system.tracking_errors[invariant].expression
    if not isinstance(root, E.Sqrt):
        return f"{prefix}_{invariant}", ""
    name = f"{prefix}_{invariant}_radicand"
    code = c_backend.c_function(f"double {name}(double d, double psi)", root.a,
                                {"d": "d", "psi": "psi"}, math)
    return name, f"\n/* {invariant} = sqrt({name}): the assertion compares the radicands */\n{code}"


CERTIFICATE_FUNCTION = "certificate"
"""The harness's C function ``PREFIX_certificate(state)``: a certificate's V = max_k V_k(x)."""


def certificate_c(form: InvariantForm, prefix: str, math: dict[str, str],
                  fixed: bool) -> tuple[str, str]:
    """The C function of a certificate's V at a state array, and its code (in double: the
    fixed-point program converts it with the system's C).

    One function per term V_k(x, y, theta), written by ``c_backend`` from the certificate's
    expressions (one temporary per node), and their maximum by comparisons (exact in any
    arithmetic). Fixed point: a literal of 128 or more does not fit fixedbv[32][24] (CBMC
    6.6 casts it to 0), so every literal must stay below ``MAX_SCALE_FACTOR``.
    """
    if fixed:
        for term in form.terms:
            big = [n.value for n in E.walk(term)
                   if isinstance(n, E.Const) and abs(n.value) >= MAX_SCALE_FACTOR]
            if big:
                raise ExplorerError(
                    f"the certificate's V has the literal {big[0]!r}: fixed-point literals "
                    f"must stay below {MAX_SCALE_FACTOR:g} (use --arithmetic double)")
    name = f"{prefix}_{CERTIFICATE_FUNCTION}"
    count = len(form.terms)
    names = {axis: f"s[{k}]" for k, axis in enumerate(STATE_NAMES)}
    terms = share_nodes(form.terms)  # sin(theta / 2) once, not once per occurrence
    code = c_backend.c_function(f"static void {name}_terms(const double *s, double *v)",
                                {f"v[{k}]": t for k, t in enumerate(terms)}, names, math)
    body = [f"    double v[{count}];", f"    {name}_terms(s, v);", "    double top = v[0];"]
    body += [f"    if (v[{k}] > top) top = v[{k}];" for k in range(1, count)]
    maximum = "\n".join([f"static double {name}(const double *s) {{", *body,
                         "    return top;", "}"]) + "\n"
    return name, (f"\n/* the certificate's V = max_k V_k(x) (cert.json: {count} terms, "
                  f"common subexpressions shared) */\n{code}\n{maximum}")


def share_nodes(roots: Sequence[E.Expr]) -> list[E.Expr]:
    """The expressions with structurally equal subexpressions made one node, so that the C
    (one temporary per node) evaluates each once: fewer multiplications and encoding calls
    for CBMC, the same values (the program's sin of one argument is one value)."""
    canonical: dict[tuple, E.Expr] = {}

    def visit(node: E.Expr) -> tuple[tuple, E.Expr]:
        if isinstance(node, E.Const):
            key, rebuilt = ("const", node.value), node
        elif isinstance(node, E.Var):
            key, rebuilt = ("var", node.name), node
        elif isinstance(node, E.Saturate):  # kept as it is
            key, rebuilt = ("node", id(node)), node
        else:  # an operation: its type and its children's keys
            parts = [visit(child) for child in node.children()]
            key = (type(node).__name__, *(k for k, _ in parts))
            rebuilt = type(node)(*(n for _, n in parts))
        return key, canonical.setdefault(key, rebuilt)

    return [visit(root)[1] for root in roots]


def inductive_harness(system: System, form: InvariantForm, *, invariant: str = "V1",
                      bounds: dict[str, Sequence[float]] | None = None,
                      options: HarnessOptions = HarnessOptions(), title: str = "") -> Harness:
    """The harness of "Inv is inductive under perfect perception": every state of ``bounds``
    (default: all of D) inside Inv, with the percept m*(x) itself (A = I, b = 0, radius 0),
    steps to a state in D with V <= c that is not unsafe. ``form``: a sublevel form (a
    certificate's, or a tracking error's Inv_c)."""
    if not form.sublevel:
        raise ExplorerError("inductiveness is a property of an invariant set: give a "
                            "sublevel form or a certificate")
    box = bounds or {k: (lo, hi) for k, lo, hi in form.domain}
    return build_harness(system, invariant=invariant, norm="l2", bounds=box,
                         A=((1.0, 0.0), (0.0, 1.0)), b=(0.0, 0.0), radius=0.0,
                         options=options, title=title or "Inv inductive under perfect "
                         "perception", form=form)


def build_harness(
    system: System,
    *,
    invariant: str,
    norm: Norm,
    bounds: dict[str, Sequence[float]],
    A: Sequence[Sequence[float]],
    b: Sequence[float],
    radius: float,
    percept_domain: dict[str, Sequence[float]] | None = None,
    options: HarnessOptions = HarnessOptions(),
    title: str = "",
    form: InvariantForm = DECREASE,
    piece: Piece | None = None,
) -> Harness:
    """C source of the one-step check of one cell (see the module docstring).

    ``radius`` may be ``math.inf``: then the percept is anywhere in ``percept_domain``.
    ``form``: the invariant form; the sublevel form's assumption and assertions are
    :func:`sublevel_checks`. ``piece``: check only the states of that piece of the cell
    (``_pieces``; a cell's pieces together make the same claim as the cell).
    """
    system.check_invariant(invariant)
    options.resolved()  # an unknown option is refused before any work
    lit = _Literals(options)
    A = np.asarray(A, dtype=float).reshape(2, 2)
    b = np.asarray(b, dtype=float).reshape(2)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
        raise ExplorerError("A and b must be finite")
    state_box = _state_box(system, bounds, options)
    radius = _checked_radius(radius, percept_domain)
    boxes = {k: (np.array(lo), np.array(hi)) for k, (lo, hi) in state_box.items()}
    box = percept_box(system, A, b, radius, percept_domain, boxes, options, lit)
    boxes.update({k: (np.array(lo), np.array(hi)) for k, (lo, hi) in box.items()})
    if lit.fixed:
        _check_fixed_range(options, [*state_box.values(), *box.values()])
    encodings, divisor = harness_encodings(system, invariant, form, piece, boxes, options)
    parts, compared, certificate = _preamble_c(
        system, invariant, norm, radius, state_box, encodings, divisor, options, title, form)
    parts.append(perceive_c(norm, radius, box, state_box, options, lit))
    state_assume, asserts, properties, comparison = property_checks(
        system, invariant, form, piece, compared, certificate, encodings, boxes, options, lit)
    parts.append(main_c(system.name, A, b, state_box, state_assume, asserts, lit))
    return Harness("\n".join(parts), radius, box, encodings, options, properties, form,
                   comparison)


def _state_box(system: System, bounds: dict[str, Sequence[float]],
               options: HarnessOptions) -> dict[str, tuple[float, float]]:
    """The cell's states: x over the system's whole x range (it is not partitioned), y and
    theta in the cell; in fixed point rounded outward to the grid (every fixed-point state
    of the cell, and no fewer)."""
    y_lo, y_hi = (float(v) for v in bounds["y"])
    t_lo, t_hi = (float(v) for v in bounds["theta"])
    if options.arithmetic == "fixed":
        y_lo, t_lo = (float(_encoding.grid(v, options.fraction_bits, "down")) for v in (y_lo, t_lo))
        y_hi, t_hi = (float(_encoding.grid(v, options.fraction_bits, "up")) for v in (y_hi, t_hi))
    x_lo, x_hi = (float(v) for v in system.x_range)
    return {"x": (x_lo, x_hi), "y": (y_lo, y_hi), "theta": (t_lo, t_hi)}


def _checked_radius(radius: float, percept_domain: dict[str, Sequence[float]] | None) -> float:
    radius = float(radius)
    if math.isinf(radius) and percept_domain is None:
        raise ExplorerError("radius inf needs the abstraction's percept_domain")
    if not (radius >= 0) or math.isnan(radius):
        raise ExplorerError(f"radius must be >= 0, got {radius}")
    return radius


def percept_box(system: System, A: np.ndarray, b: np.ndarray, radius: float,
                percept_domain: dict[str, Sequence[float]] | None, boxes: dict,
                options: HarnessOptions, lit: _Literals) -> dict[str, tuple[float, float]]:
    """The box every percept lies in: the percept domain for radius inf, else the hull of
    the ball's centres over the cell (``boxes``) widened by the radius, so that the ball's
    squares are computed on bounded values (no overflow)."""
    box: dict[str, tuple[float, float]] = {}
    if math.isinf(radius):
        for name in ("d", "psi"):
            lo, hi = (float(v) for v in percept_domain[name])
            box[name] = (lo, hi)
        return box
    reach = radius * (1 + BALL_SLACK) + BALL_SLACK + 4 * lit.ulp
    for name, expression in zip(("d", "psi"), _centre_expressions(system, A, b)):
        lo, hi = _widen(*_enclose(expression, boxes), RANGE_SLACK[options.arithmetic])
        box[name] = (lo - reach * (1 + 1e-9), hi + reach * (1 + 1e-9))
    return box


def _check_fixed_range(options: HarnessOptions, spans: list[tuple[float, float]]) -> None:
    """Refuse a state or percept range that fixedbv[W][F] cannot hold with room to spare."""
    limit = 2.0 ** (options.fixed_width - options.fraction_bits - 1) / 2
    if max(max(abs(lo), abs(hi)) for lo, hi in spans) > limit:
        raise ExplorerError(
            f"fixedbv[{options.fixed_width}][{options.fraction_bits}] holds values up to "
            f"{2 * limit:g} (checked: half of that): the state or percept range is too "
            "large for it (use fewer fraction bits or --arithmetic double)"
        )


def harness_encodings(
    system: System, invariant: str, form: InvariantForm, piece: Piece | None, boxes: dict,
    options: HarnessOptions,
) -> tuple[dict[str, _encoding.Approximation], float | None]:
    """The sound encoding of each of sin, cos and atan over its arguments' range in the
    cell (``transcendental_ranges``, widened by ``RANGE_SLACK``), and atan2's constant
    divisor (None if not constant)."""
    precision, tolerance, max_degree = options.resolved()
    fixed = options.arithmetic == "fixed"
    extra: list[E.Expr] = []
    if form.terms:  # the certificate's V at the state and at the next state
        nxt = system.next_state_expressions()
        extra = [*form.terms, *(E.substitute(t, nxt) for t in form.terms)]
        if piece is not None and piece.quantity not in STATE_QUANTITIES:
            raise ExplorerError("a certificate's cell is cut into pieces by y or theta only")
    ranges, divisor = transcendental_ranges(system, invariant, boxes, extra)
    encodings: dict[str, _encoding.Approximation] = {}
    for name, (lo, hi) in ranges.items():
        lo, hi = _widen(lo, hi, RANGE_SLACK[options.arithmetic])
        if fixed:
            lo = float(_encoding.grid(lo, options.fraction_bits, "down"))
            hi = float(_encoding.grid(hi, options.fraction_bits, "up"))
        quotient = 0.0
        if name == "atan":
            t_max = max(abs(lo), abs(hi))
            if fixed:
                q = 2.0**-options.fraction_bits
                a_max = t_max * (abs(divisor) if divisor is not None else 1.0)
                quotient = (a_max / 2 + 1) * q if divisor is not None else 2 * q
            else:
                u = 2.0**-53
                quotient = ((2.0 + u) * u if divisor is not None else u) * t_max
        encodings[name] = _encoding.approximate(
            name, lo, hi, precision=precision, tolerance=tolerance,
            quotient_error=quotient, degree=options.degree, max_degree=max_degree,
            fraction_bits=options.fraction_bits,
        )
    return encodings, divisor


def _preamble_c(
    system: System, invariant: str, norm: Norm, radius: float,
    state_box: dict[str, tuple[float, float]], encodings: dict[str, _encoding.Approximation],
    divisor: float | None, options: HarnessOptions, title: str, form: InvariantForm,
) -> tuple[list[str], str, str | None]:
    """The harness up to the abstraction: the comment naming the check, the header, the
    encodings and the system's C (with the invariant's comparison and a certificate's V).

    Returns (parts, the C function the invariant's assertion compares, the certificate's
    C function or None)."""
    fixed = options.arithmetic == "fixed"
    prefix = system.name
    math_names = {
        "sin": ENCODING_NAMES["sin"], "cos": ENCODING_NAMES["cos"],
        "atan2": ENCODING_NAMES["atan"],
    }
    if fixed:
        math_names.update(fabs="explorer_fabs", sqrt="explorer_sqrt")
    system_c = system.c_source(prefix=prefix, math=math_names)
    compared, compared_c = invariant_comparison(system, invariant, prefix, math_names)
    system_c += compared_c
    certificate = None
    if form.terms:
        certificate, certificate_code = certificate_c(form, prefix, math_names, fixed)
        system_c += certificate_code
    if fixed:
        system_c = to_fixed_point(system_c)
    shown_radius = "inf" if math.isinf(radius) else repr(radius)
    (y_lo, y_hi), (t_lo, t_hi) = state_box["y"], state_box["theta"]
    parts = [
        f"/* CBMC harness generated by explorer.verify{': ' + title if title else ''}.",
        f" * system {system.name}, invariant {invariant}, norm {norm}, radius {shown_radius}",
        f" * cell y in [{y_lo!r}, {y_hi!r}], theta in [{t_lo!r}, {t_hi!r}]",
        f" * encoding {options.name}, mode {options.mode} */",
    ]
    if fixed:
        parts += [
            f"#define EXPLORER_FIXED_WIDTH {options.fixed_width}",
            f"#define EXPLORER_FIXED_FRACTION {options.fraction_bits}",
        ]
    else:
        parts.append("#include <math.h>")
    parts += ['#include "explorer_cbmc.h"', ""]
    if fixed:  # c_source writes every tracking error, V3 too
        parts.append(fixed_sqrt_c(options.fraction_bits))
    parts.append("/* --- sound encodings of the transcendental functions --- */")
    for name, approx in encodings.items():
        parts.append(
            _encoding.c_function(
                ENCODING_NAMES[name], approx, divisor=divisor if name == "atan" else None,
                assume_range=options.lemmas,
            )
        )
    parts.append("/* --- the system (explorer.systems c_source"
                 + (", in fixed point" if fixed else "") + ") --- */")
    parts.append(system_c)
    return parts, compared, certificate


def perceive_c(norm: Norm, radius: float, box: dict[str, tuple[float, float]],
               state_box: dict[str, tuple[float, float]], options: HarnessOptions,
               lit: _Literals) -> str:
    """The abstraction of the cell: the percept type and ``explorer_perceive``, which gives
    any percept of the box ``box`` in the ball, by ``__CPROVER_assume`` (mode ``assume``)
    or as a contract (mode ``contract``)."""
    real = "explorer_real" if lit.fixed else "double"
    box_c = (
        f"d >= {lit(box['d'][0], 'down')} && d <= {lit(box['d'][1], 'up')} && "
        f"psi >= {lit(box['psi'][0], 'down')} && psi <= {lit(box['psi'][1], 'up')}"
    )
    ball_setup = ""
    if math.isinf(radius):
        ball_c = "1 /* radius inf: every percept of the percept domain */"
    else:
        # the narrow ball needs its scaled differences as variables: assume mode only
        scale = narrow_scale(norm, radius, lit) if (
            options.ball == "narrow" and options.mode == "assume") else None
        scaled = ("ball_d", "ball_psi") if scale is not None else None
        if scaled:
            ball_setup = "".join(
                scaled_difference_c(name, e, scale, lit)
                for name, e in zip(scaled, ("d - centre_d", "psi - centre_psi")))
        ball_c = ball_condition(norm, "d - centre_d", "psi - centre_psi", radius, lit, scaled)
    (y_lo, y_hi), (t_lo, t_hi) = state_box["y"], state_box["theta"]
    cell_c = (
        f"y >= {lit(y_lo)} && y <= {lit(y_hi)} && "
        f"theta >= {lit(t_lo)} && theta <= {lit(t_hi)}"
    )
    heading = "/* --- the abstraction of this cell --- */"
    percept_type = f"typedef struct {{ {real} d; {real} psi; }} explorer_percept_t;"
    signature = (
        f"explorer_percept_t explorer_perceive({real} y, {real} theta,\n"
        f"                                     {real} centre_d, {real} centre_psi)"
    )
    if options.mode == "contract":
        function = (
            "/* The perception abstraction as a contract (the paper's listing): for a state in\n"
            " * the cell, the percept lies in the ball around A m*(x) + b. The body is never\n"
            " * analysed: goto-instrument --replace-call-with-contract replaces each call. */\n"
            f"{signature}\n"
            f"__CPROVER_requires({cell_c})\n"
            f"__CPROVER_ensures({_ensures(box_c, ball_c)})\n"
            "{\n"
            "    explorer_percept_t z = {centre_d, centre_psi};\n"
            "    return z;\n"
            "}\n"
        )
    else:
        function = (
            "/* The perception abstraction as an assumption: any percept in the ball. */\n"
            f"static {signature} {{\n"
            f"    __CPROVER_assert({cell_c}, \"abstraction: state in the cell\");\n"
            "    explorer_percept_t z;\n"
            f"    {real} d = nondet_explorer_real();\n"
            f"    {real} psi = nondet_explorer_real();\n"
            f"    __CPROVER_assume({box_c});\n"
            + ball_setup
            + f"    __CPROVER_assume({ball_c});\n"
            "    z.d = d;\n"
            "    z.psi = psi;\n"
            "    return z;\n"
            "}\n"
        )
    return f"{heading}\n{percept_type}\n{function}"


def property_checks(
    system: System, invariant: str, form: InvariantForm, piece: Piece | None, compared: str,
    certificate: str | None, encodings: dict[str, _encoding.Approximation], boxes: dict,
    options: HarnessOptions, lit: _Literals,
) -> tuple[str, list[str], dict[str, str], Comparison]:
    """What ``main`` assumes of the state and asserts of the step: a piece's restriction,
    the invariant form's checks (the decrease V(m*(next)) <= V(m*(now)), by increments
    where ``uses_increments``; the sublevel form's and a certificate's ``sublevel_checks``)
    and the unsafe set.

    Returns (assumption lines, assertion lines, {assertion text: kind}, the comparison)."""
    prefix = system.name
    now_v = f"{compared}(truth[0], truth[1])"
    next_v = f"{compared}(next_truth[0], next_truth[1])"
    state_assume = ""
    if piece is not None:
        state_assume, now_v = _piece_assumption(piece, invariant, prefix, compared, now_v, lit)
    comparison: Comparison = "rounded"
    if form.terms:  # the certificate's V at the state arrays
        level_assume, asserts, properties = sublevel_checks(
            form, "V", f"{certificate}(state)", f"{certificate}(next)", lit)
        state_assume += level_assume
    elif form.sublevel:
        level_assume, asserts, properties = sublevel_checks(
            form, invariant, now_v, next_v, lit, squared=compared != f"{prefix}_{invariant}")
        state_assume += level_assume
    else:
        asserts, properties, comparison = decrease_checks(
            system, invariant, form, now_v, next_v, encodings, boxes, options, lit)
    unsafe_asserts, unsafe_properties = unsafe_checks(system, lit)
    properties.update(unsafe_properties)
    return state_assume, asserts + unsafe_asserts, properties, comparison


def _piece_assumption(piece: Piece, invariant: str, prefix: str, compared: str, now_v: str,
                      lit: _Literals) -> tuple[str, str]:
    """The assumption restricting the state to ``piece`` (``_pieces``), and the C of
    V(m*(now)) for the assertions (the piece's variable when it evaluated the same V)."""
    if piece.quantity not in (*STATE_QUANTITIES, invariant):
        raise ExplorerError(f"a piece by {piece.quantity!r}: choose y, theta or {invariant}")
    real = "explorer_real" if lit.fixed else "double"
    state_assume = ""
    if piece.quantity in STATE_QUANTITIES:
        value_c = f"state_{piece.quantity}"
    else:  # V(now) once, for the piece and the assertions alike
        value_c = "piece_v_now"
        state_assume = f"    {real} piece_v_now = {prefix}_{invariant}(truth[0], truth[1]);\n"
        if compared == f"{prefix}_{invariant}":
            now_v = value_c
    from explorer.verify._pieces import assumption_c  # measured, benchmark only

    return state_assume + assumption_c(piece, value_c, lit), now_v


def decrease_checks(
    system: System, invariant: str, form: InvariantForm, now_v: str, next_v: str,
    encodings: dict[str, _encoding.Approximation], boxes: dict, options: HarnessOptions,
    lit: _Literals,
) -> tuple[list[str], dict[str, str], Comparison]:
    """The decrease form's assertion V(m*(next)) <= V(m*(now)): the program's two values
    compared ("rounded"), or the exact V by increments (``_increments``, "increment").

    Returns (assertion lines, {assertion text: kind}, the comparison)."""
    invariant_text = f"invariant: {invariant}(next) <= {invariant}(now)"
    properties = {invariant_text: "invariant"}
    asserts = [f'    __CPROVER_assert({next_v} <= {now_v}, "{invariant_text}");']
    if not uses_increments(options, form, system, invariant):
        return asserts, properties, "rounded"
    lines = _increments.increment_check(
        system, invariant, encodings=encodings, state_boxes=boxes,
        slack=RANGE_SLACK["fixed"],
        fraction_bits=options.fraction_bits, fixed_width=options.fixed_width,
        literal=lit, text=invariant_text,
    )
    heading = (f"    /* {invariant}(m*(next)) <= {invariant}(m*(now)) for the exact "
               f"{invariant}, by increments (explorer.verify._increments) */")
    return [heading, *lines], properties, "increment"


def unsafe_checks(system: System, lit: _Literals) -> tuple[list[str], dict[str, str]]:
    """One assertion per bound of the unsafe set: the next state is not unsafe.

    Returns (assertion lines, {assertion text: "unsafe"})."""
    fabs = "explorer_fabs" if lit.fixed else "fabs"
    asserts, properties = [], {}
    for bound in system.unsafe:
        k = STATE_NAMES.index(bound.variable)
        text = f"unsafe: next state not unsafe, |{bound.variable}(next)| <= {bound.limit!r}"
        properties[text] = "unsafe"
        asserts.append(
            f'    __CPROVER_assert({fabs}(next[{k}]) <= {lit(bound.limit)}, "{text}");'
        )
    return asserts, properties


def main_c(prefix: str, A: np.ndarray, b: np.ndarray, state_box: dict[str, tuple[float, float]],
           state_assume: str, asserts: list[str], lit: _Literals) -> str:
    """``main``: a nondeterministic state of the cell, its ground truth and ball centre
    c = A m*(x) + b, a percept from ``explorer_perceive``, one step, then the checks."""
    real = "explorer_real" if lit.fixed else "double"
    centre_c = [
        f"{lit(A[k, 0])} * truth[0] + {lit(A[k, 1])} * truth[1] + {lit(b[k])}" for k in range(2)
    ]
    (x_lo, x_hi), (y_lo, y_hi), (t_lo, t_hi) = (state_box[k] for k in ("x", "y", "theta"))
    return (
        "int main(void) {\n"
        "    /* the state: nondeterministic in the cell (x is not partitioned) */\n"
        f"    {real} state_x = explorer_between({lit(x_lo)}, {lit(x_hi)});\n"
        f"    {real} state_y = explorer_between({lit(y_lo)}, {lit(y_hi)});\n"
        f"    {real} state_theta = explorer_between({lit(t_lo)}, {lit(t_hi)});\n"
        f"    {real} state[3] = {{state_x, state_y, state_theta}};\n"
        f"    {real} truth[2];\n"
        f"    {prefix}_ground_truth(state, truth);\n"
        + state_assume
        + f"    {real} centre_d = {centre_c[0]};\n"
        f"    {real} centre_psi = {centre_c[1]};\n"
        "    /* the percept: any value the abstraction allows */\n"
        "    explorer_percept_t z =\n"
        "        explorer_perceive(state_y, state_theta, centre_d, centre_psi);\n"
        f"    {real} percept_d = z.d;\n"
        f"    {real} percept_psi = z.psi;\n"
        f"    {real} percept[2] = {{percept_d, percept_psi}};\n"
        f"    {real} next[3];\n"
        f"    {prefix}_step(state, percept, next);\n"
        f"    {real} next_truth[2];\n"
        f"    {prefix}_ground_truth(next, next_truth);\n"
        + "\n".join(asserts)
        + "\n    return 0;\n}\n"
    )


def sublevel_checks(
    form: InvariantForm, invariant: str, now_v: str, next_v: str, lit: _Literals, *,
    squared: bool = False,
) -> tuple[str, list[str], dict[str, str]]:
    """The sublevel form's part of ``main``: the state is assumed in Inv_c, and the next state
    is asserted in D and at V <= c (the unsafe-set assertions are added for every form).

    Returns (assumption line, assertion lines, {assertion text: kind}). Fixed point: the
    assumption's bound is rounded up (every state of Inv_c is admitted), the assertions'
    bounds inward (a VERIFIED next state lies in the exact Inv_c). ``squared``: ``now_v``
    and ``next_v`` are the radicands of a root-shaped V (``invariant_comparison``), so they
    are compared with c**2 (the same set, since V >= 0 and c >= 0).
    """
    level = float(form.level)
    bound = level * level if squared else level
    assume = (f"    /* the state: in Inv_c = {{x in D : {now_v} <= {level!r}}} */\n"
              f"    __CPROVER_assume({now_v} <= {lit(bound, 'up')});\n")
    text = f"invariant: {invariant}(next) <= c = {level!r}"
    asserts = [f'    __CPROVER_assert({next_v} <= {lit(bound, "down")}, "{text}");']
    properties = {text: "invariant"}
    for axis, lo, hi in form.domain:
        k = STATE_NAMES.index(axis)
        text = f"domain: next state in D, {axis}(next) in [{lo!r}, {hi!r}]"
        properties[text] = "domain"
        asserts.append(f'    __CPROVER_assert(next[{k}] >= {lit(lo, "up")} && '
                       f'next[{k}] <= {lit(hi, "down")}, "{text}");')
    return assume, asserts, properties


def _ensures(box_c: str, ball_c: str) -> str:
    rv = "__CPROVER_return_value"
    text = f"({box_c}) && ({ball_c})"
    for name in ("psi", "d"):
        text = re.sub(rf"(?<![\w.]){name}(?!\w)", f"{rv}.{name}", text)
    return text


# What decides a cell's check besides the abstraction and the system: the harness generator,
# the C header and how CBMC runs it. ``generator_fingerprint`` hashes their text. Not
# ``_pieces.py``: only the benchmark's pieces (``piece=``) read it, never explorer verify.
_GENERATOR_SOURCES = (
    *(Path(__file__).with_name(name) for name in
      ("_harness.py", "_encoding.py", "_increments.py", "_cbmc.py")),
    Path(c_backend.__file__),
    C_DIR / "explorer_cbmc.h",
)


def generator_fingerprint(system: System) -> str:
    """A content hash of everything besides the abstraction that decides a cell's CBMC
    check: the system's C code and the sources that write the harness and run CBMC on it.
    A cached step that ran CBMC keys on it, so a changed encoding checks its cells again
    instead of keeping verdicts of a harness that is no longer written."""
    digest = hashlib.sha256()
    for path in _GENERATOR_SOURCES:
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    digest.update(system.c_source().encode())
    return digest.hexdigest()[:16]
