"""Sound encodings of sin, cos and atan2 for CBMC: a polynomial plus a bounded nondeterminism.

CBMC's C library has no body for ``atan``/``atan2`` and only bounds ``sin``/``cos`` to
[-1, 1], so a harness must bring its own. Each encoding here is, for one argument range
``[lo, hi]`` (computed per cell by interval arithmetic and asserted in the C code):

    p(x)  a polynomial in h = x - centre, evaluated in C in ``float`` or ``double`` (the
          double program) or in the fixed-point type (the fixed-point program)
    f(x)  any value r with  |r - p(x)| <= E   (a nondeterministic choice: ``explorer_enclose``
          for double, ``explorer_perturb`` for fixed point)

where the bound ``E`` is the sum of

* ``fit``:   max |f(x) - p(x)| over [lo, hi] for the exact polynomial with the coefficients as
  stored in C. Bounded by sampling g = f - p on a grid of spacing s (numpy's sin/cos/arctan,
  accurate to a few ulps, plus 1e-14 for that) and adding s**2 / 8 * max|g''| (between two grid
  points, g exceeds the larger sampled |g| by at most s**2/8 max|g''|), where
  max|g''| <= max|f''| + sum k(k-1)|c_k| R**(k-2), max|sin''|, max|cos''| <= 1,
  max|atan''| = 3 sqrt(3) / 8 < 0.65;
* ``evaluation``: the rounding of the C evaluation, by the standard Horner bound
  gamma_2n * sum |c_k| |h|**k (gamma_k = k u / (1 - k u), u the unit roundoff of the
  evaluation type) plus max|p'| times the rounding of h itself (and, for atan2, the rounding
  of the quotient a / b, times atan's Lipschitz constant 1);
* ``libm``: 2**-50, so that every C library whose sin/cos/atan2 return a double within
  2**-50 of the exact value (glibc: < 1 ulp) is one of the behaviours allowed.

For fixed point (grid q = 2**-F): the coefficients, the centre and the range ends lie on the
grid, so h is exact; each of the n products of Horner's scheme may be one ulp off (either
way), which contributes q * sum_{j<n} R**j; atan2's quotient a * (1/b) adds |a| q / 2 + q;
and one more q makes the grid value nearest to f(x) one of the values allowed.

Each bound is multiplied by ``SAFETY`` (2) and rounded up. The C test ``|r - p| <= E`` is done
in double: rounding is monotone and E is a double, so every r whose exact distance to p is at
most E passes (the encoding can only allow more values, never fewer).

With the argument assertion proved by CBMC, a run that VERIFIES therefore covers every
function that returns, for each call, any double within 2**-50 of the exact sin, cos or atan2.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
from numpy.polynomial import chebyshev as C
from numpy.polynomial import polynomial as P

Function = Literal["sin", "cos", "atan"]
Precision = Literal["float", "double", "fixed"]

LIBM_ERROR = 2.0**-50
SAFETY = 2.0
SAMPLES = 2**16 + 1
UNIT_ROUNDOFF = {"double": 2.0**-53, "float": 2.0**-24}
FIXED_FRACTION = 24
"""Fraction bits of the fixed-point program: ``__CPROVER_fixedbv[32][24]`` (range +-128,
resolution 6e-8). The authors used [32][16]; the circuits are as large, and the values of
these systems stay far below 128, so the finer grid costs nothing and removes most
rounding artefacts."""
SECOND_DERIVATIVE_BOUND = {"sin": 1.0, "cos": 1.0, "atan": 0.65}
MAX_DEGREE = 15

_NUMPY = {"sin": np.sin, "cos": np.cos, "atan": np.arctan}


@dataclass(frozen=True)
class Approximation:
    """One polynomial encoding of ``function`` over ``[lo, hi]``.

    ``coefficients[k]`` multiplies ``(x - centre)**k``; they are exactly representable in
    ``precision``. ``error`` bounds |f(x) - p_C(x)| for every double x in [lo, hi], where
    p_C is the C evaluation (``fit + evaluation + libm``, times ``SAFETY``).
    """

    function: Function
    lo: float
    hi: float
    centre: float
    coefficients: tuple[float, ...]
    precision: Precision
    fit: float
    evaluation: float
    error: float
    quotient_error: float = 0.0  # atan2 only: bound on |a * (1/b) - a / b| (already in error)
    fraction_bits: int | None = None  # fixed point only

    @property
    def degree(self) -> int:
        return len(self.coefficients) - 1

    def evaluate(self, x: np.ndarray) -> np.ndarray:
        """The polynomial in numpy double (for tests and replay)."""
        h = np.asarray(x, dtype=float) - self.centre
        return P.polyval(h, np.asarray(self.coefficients))

    def describe(self) -> dict:
        out = asdict(self)
        out["coefficients"] = list(self.coefficients)
        out["degree"] = self.degree
        return out


def grid(value, fraction_bits: int, direction: str = "nearest"):
    """``value`` on the fixed-point grid 2**-F (rounded to nearest, down or up)."""
    q = 2.0**-fraction_bits
    scaled = np.asarray(value, dtype=float) / q
    rounded = {"nearest": np.round, "down": np.floor, "up": np.ceil}[direction](scaled)
    return rounded * q


def _round_coefficients(
    coefficients: np.ndarray, precision: Precision, fraction_bits: int = FIXED_FRACTION
) -> np.ndarray:
    if precision == "fixed":
        return grid(coefficients, fraction_bits)
    if precision == "float":
        return coefficients.astype(np.float32).astype(np.float64)
    return coefficients.astype(np.float64)


def _fit(function: Function, lo: float, hi: float, degree: int) -> tuple[float, np.ndarray]:
    """Chebyshev interpolant of degree ``degree`` on [lo, hi], as monomials in x - centre."""
    centre = 0.5 * (lo + hi)
    radius = 0.5 * (hi - lo)
    f = _NUMPY[function]
    if radius == 0.0 or degree == 0:
        return centre, np.array([float(f(centre))])
    cheb = C.chebinterpolate(lambda s: f(centre + radius * s), degree)
    in_s = C.cheb2poly(cheb)  # monomials in s = h / radius
    scale = radius ** np.arange(len(in_s), dtype=float)
    return centre, in_s / scale


def _fit_error(function: Function, lo: float, hi: float, centre: float, c: np.ndarray) -> float:
    """Rigorous bound on max |f - p| over [lo, hi] (sampling + second-derivative term)."""
    radius = max(hi - centre, centre - lo, 0.0)
    x = np.linspace(lo, hi, SAMPLES)
    sampled = float(np.max(np.abs(_NUMPY[function](x) - P.polyval(x - centre, c))))
    k = np.arange(len(c), dtype=float)
    p2 = float(np.sum(k * (k - 1) * np.abs(c) * radius ** np.maximum(k - 2, 0)))
    spacing = (hi - lo) / (SAMPLES - 1)
    return sampled + 1e-14 + spacing**2 / 8.0 * (SECOND_DERIVATIVE_BOUND[function] + p2)


def _fixed_evaluation_error(c: np.ndarray, radius: float, fraction_bits: int) -> float:
    """Fixed point: x and the centre lie on the grid, so h is exact and the coefficients are
    exact; each of the n products p * h may be off by one ulp q, and an error e made before
    a later product is multiplied by |h| <= R: total <= q * sum_{j < n} R**j."""
    q = 2.0**-fraction_bits
    n = len(c) - 1
    return q * float(sum(max(radius, 0.0) ** j for j in range(n)))


def _evaluation_error(c: np.ndarray, radius: float, precision: Precision) -> float:
    """Rounding of h = x - centre (cast to ``precision``) and of Horner's scheme in it."""
    u = UNIT_ROUNDOFF[precision]
    n = max(len(c) - 1, 1)
    gamma = 2 * n * u / (1 - 2 * n * u)
    k = np.arange(len(c), dtype=float)
    # |h| grows by the rounding of h: take radius (1 + 2u) as the largest |h| evaluated.
    h_max = radius * (1 + 2 * u)
    horner = gamma * float(np.sum(np.abs(c) * h_max**k))
    derivative = float(np.sum(k[1:] * np.abs(c[1:]) * h_max ** (k[1:] - 1))) if n else 0.0
    h_rounding = (2.0**-53 + u * (1 + 2.0**-53)) * radius  # double subtraction, then the cast
    return horner + derivative * h_rounding


def approximate(
    function: Function,
    lo: float,
    hi: float,
    *,
    precision: Precision = "double",
    tolerance: float = 1e-9,
    degree: int | None = None,
    quotient_error: float = 0.0,
    max_degree: int = MAX_DEGREE,
    fraction_bits: int = FIXED_FRACTION,
) -> Approximation:
    """The lowest-degree encoding of ``function`` on [lo, hi] whose bound is <= tolerance.

    With ``degree`` given, that degree is used whatever the bound. ``quotient_error``
    (atan2: the rounding of the argument a / b) is added to the bound.
    """
    lo, hi = float(lo), float(hi)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ValueError(f"bad range [{lo}, {hi}] for {function}")
    degrees = [degree] if degree is not None else range(max_degree + 1)
    best = None
    fixed = precision == "fixed"
    for n in degrees:
        centre, raw = _fit(function, lo, hi, n)
        if fixed:
            centre = float(grid(centre, fraction_bits))
        c = _round_coefficients(raw, precision, fraction_bits)
        radius = max(hi - centre, centre - lo)
        fit = _fit_error(function, lo, hi, centre, c)
        if fixed:
            evaluation = _fixed_evaluation_error(c, radius, fraction_bits)
            # one ulp so that the grid value nearest to f(x) is allowed
            representable = 2.0**-fraction_bits
        else:
            evaluation = _evaluation_error(c, radius, precision)
            representable = LIBM_ERROR
        total = SAFETY * (fit + evaluation + quotient_error + representable)
        error = float(np.nextafter(total, np.inf))
        if fixed:
            error = float(grid(error, fraction_bits, "up"))
        candidate = Approximation(
            function, lo, hi, centre, tuple(float(v) for v in c), precision,
            fit, evaluation, error, quotient_error, fraction_bits if fixed else None,
        )
        if best is None or candidate.error < best.error:
            best = candidate
        if error <= tolerance:
            return candidate
    assert best is not None
    return best  # tolerance not reached: the degree with the smallest bound


def c_float_literal(value: float, precision: Precision) -> str:
    """An exact C literal: hexadecimal (``f`` suffix for float; a cast for fixed point)."""
    text = float(value).hex()
    if precision == "float":
        return text + "f"
    if precision == "fixed":
        return f"((explorer_real){text})"
    return text


def c_function(name: str, approx: Approximation, *, divisor: float | None = None,
               assume_range: bool = False) -> str:
    """C for one encoding: ``explorer_real NAME(explorer_real x)`` (``(a, b)`` for atan2).

    For atan2 with a constant divisor ``b`` the argument is ``a * (1 / b)`` (one
    multiplication by a constant instead of a division; its rounding is in the bound) and
    the code asserts that ``b`` is that constant; with ``divisor=None`` it divides and
    asserts b > 0 (atan2(a, b) = atan(a / b) only there). Polynomials are evaluated in
    ``float`` or ``double`` for the double program, in explorer_real for fixed point.
    ``assume_range``: the argument range, once asserted, is also assumed (a lemma).
    """
    precision = approx.precision
    t = {"float": "float", "double": "double", "fixed": "explorer_real"}[precision]
    lit = lambda v: c_float_literal(v, precision)
    real_lit = (lambda v: c_float_literal(v, "fixed")) if precision == "fixed" else (
        lambda v: float(v).hex())
    lines = []
    fn = approx.function
    if fn == "atan":
        lines.append(f"static explorer_real {name}(explorer_real a, explorer_real b) {{")
        if divisor is not None:
            inv = 1.0 / divisor
            if precision == "fixed":
                inv = float(grid(inv, approx.fraction_bits or FIXED_FRACTION))
            lines.append(
                f"    __CPROVER_assert(b == {real_lit(divisor)}, "
                f'"encoding: {name} divisor is {divisor!r}");'
            )
            lines.append(f"    explorer_real x = a * {real_lit(inv)}; /* a * (1 / {divisor!r}) */")
        else:
            lines.append(f'    __CPROVER_assert(b > 0, "encoding: {name} divisor > 0");')
            lines.append("    explorer_real x = a / b;")
    else:
        lines.append(f"static explorer_real {name}(explorer_real x) {{")
    in_range = f"x >= {real_lit(approx.lo)} && x <= {real_lit(approx.hi)}"
    lines.append(
        f"    __CPROVER_assert({in_range}, "
        f'"encoding: {name} argument in [{approx.lo:.6g}, {approx.hi:.6g}]");'
    )
    if assume_range:  # proven just above, so assuming it excludes no execution
        lines.append(f"    __CPROVER_assume({in_range});")
    lines.append(f"    {t} h = ({t})(x - {real_lit(approx.centre)});")
    coefficients = approx.coefficients
    lines.append(f"    {t} p = {lit(coefficients[-1])};")
    for value in reversed(coefficients[:-1]):
        lines.append(f"    p = p * h + {lit(value)};")
    enclose = "explorer_perturb" if precision == "fixed" else "explorer_enclose"
    lines.append(
        f"    return {enclose}((explorer_real)p, {real_lit(approx.error)}); "
        f"/* degree {approx.degree}, |error| <= {approx.error:.3g} */"
    )
    lines.append("}")
    return "\n".join(lines) + "\n"
