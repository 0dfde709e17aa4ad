"""The decrease form's invariant in exact arithmetic, checked by increments.

The rounded comparison evaluates V(m*(next)) and V(m*(now)) as two separate fixed-point
circuits, and the SAT solver has to find out, bit by bit, how the same polynomial behaves at
two nearby points: most of a GEM cell's time. Here V(m*(now)) is evaluated once, and the
increment V(m*(next)) - V(m*(now)) is computed from the percepts' increment
k = m*(next) - m*(now) (exact in fixed point) by rules that need no such proof::

    (a + b)' = a' + b'      (c a)' = c a'      (a b)' = a' b1 + a0 b'      (a^2)' = a' (a0 + a1)
    |a|'     = |a0 + a'| - |a0|
    f(a)'    = a' Q(h, a')  for f = sin, cos, atan and its polynomial p (``_encoding``):
               p(h + k) - p(h) = k Q(h, k), Q by the divided-difference Horner scheme

(a0, a1: a's value at m*(now) and m*(next); a': its increment). Every value and increment is
computed in the fixed-point type and carries a rigorous bound on its distance to the *exact*
value (real arithmetic, the exact sin, cos and atan, the literals as the double values the
system defines): each product may be one grid step q off, a literal off the grid by its
distance to it, an argument error moves sin, cos and atan by at most as much (they are
1-Lipschitz), and f(a1) - f(a0) differs from p(a1) - p(a0) by at most twice the polynomial's
fit error (times ``_encoding.SAFETY``, as in the encodings). The bounds come from interval
enclosures of every operand over the cell, the ball's bounding box and the next states
(``explorer.systems.interval``), rounded up to the grid.

The assertion is then made about every pair of grid values within those bounds: for
V = |s|, ``|s0 + k| <= |s0|`` with s0 and k nondeterministic within the bounds of the
computed s(now) and increment; for V = sqrt(a) (compared through its radicand) and any other
V, ``k <= 0``. The bounds' ends are grid values, so the box holds the grid neighbours of the
exact pair, and both comparisons fail at a grid neighbour whenever they fail at the exact pair
(the boundary lines k = 0 and k = -2 s0 pass through grid points). So a VERIFIED harness
proves V(m*(next)) <= V(m*(now)) for the exact V at the percepts the fixed-point program's
ground truth gives for its state and next state: a statement about the mathematics of the
invariant, where the rounded comparison was one about its fixed-point evaluation.

A tracking error with a node these rules do not cover (a division, a root inside, a
saturation, atan2 with a divisor that is not a positive constant) or with values too large
for the fixed-point type keeps the rounded comparison (``supported`` decides, before the
harness calls ``increment_check``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from explorer.errors import ExplorerError
from explorer.systems import System, interval
from explorer.systems import expr as E
from explorer.verify import _encoding

PERCEPT_INDEX = {"d": 0, "psi": 1}
FUNCTIONS: dict[type, str] = {E.Sin: "sin", E.Cos: "cos", E.Atan2: "atan"}


class Unsupported(Exception):
    """V has a node the increment rules do not cover (the rounded comparison is kept)."""


def supported(system: System, invariant: str) -> bool:
    """Whether the rules cover the tracking error's expression (decided by its nodes alone)."""
    return supported_expression(system.tracking_errors[invariant].expression)


def supported_expression(root: E.Expr) -> bool:
    """``supported`` for a tracking error's expression in d and psi."""
    if isinstance(root, (E.Abs, E.Sqrt)):
        root = root.a
    allowed = (E.Var, E.Const, E.Neg, E.Add, E.Sub, E.Mul, E.Square, E.Abs, E.Sin, E.Cos,
               E.Atan2)
    for node in E.walk(root):
        if not isinstance(node, allowed):
            return False
        if isinstance(node, E.Var) and node.name not in PERCEPT_INDEX:
            return False
        if isinstance(node, E.Atan2) and not (
            isinstance(node.b, E.Const) and node.b.value > 0
        ):
            return False
        if isinstance(node, (E.Square, E.Sin, E.Cos, E.Atan2)) and not E.free_variables(node.a):
            return False  # a constant argument (fold it in the system's definition)
        if isinstance(node, E.Mul):
            constant = [not E.free_variables(side) for side in (node.a, node.b)]
            if all(constant) or any(
                c and not isinstance(side, E.Const) for c, side in zip(constant, (node.a, node.b))
            ):
                return False  # a constant factor must be a literal
    return bool(E.free_variables(root))


@dataclass(frozen=True)
class _Term:
    """One node of V: C names of its fixed-point value at m*(now) and of its increment, the
    bounds on their distances to the exact ones, and bounds on the exact |value| at m*(now)
    and m*(next)."""

    value: str
    inc: str | None  # None: the increment is exactly 0 (a constant)
    e_value: float
    e_inc: float
    now: float
    next: float

    @property
    def delta(self) -> float:
        """Bound on the exact |increment|."""
        return self.now + self.next


class _Builder:
    def __init__(self, encodings: dict[str, _encoding.Approximation], fraction_bits: int,
                 fixed_width: int, boxes_now: dict, boxes_next: dict,
                 literal: Callable[[float], str]) -> None:
        self.encodings = encodings
        self.q = 2.0**-fraction_bits
        self.bits = fraction_bits
        # every operand below sqrt(half the range), so no product can overflow
        self.limit = math.sqrt(2.0 ** (fixed_width - fraction_bits - 1) / 2)
        self.boxes_now, self.boxes_next = boxes_now, boxes_next
        self.lit = literal
        self.lines: list[str] = []
        self.memo: dict[int, _Term] = {}
        self.count = 0

    def temp(self, text: str) -> str:
        name = f"inc_{self.count}"
        self.count += 1
        self.lines.append(f"    explorer_real {name} = {text};")
        return name

    def magnitudes(self, node: E.Expr) -> tuple[float, float]:
        out = []
        for boxes in (self.boxes_now, self.boxes_next):
            lo, hi = interval.enclose(node, boxes)
            m = float(np.max(np.maximum(np.abs(lo), np.abs(hi))))
            if not math.isfinite(m) or m > self.limit:
                raise Unsupported(f"a value of V reaches {m:g}: too large for the check")
            out.append(m)
        return out[0], out[1]

    def checked(self, term: _Term) -> _Term:
        if max(term.e_value, term.e_inc) > self.limit or term.delta > self.limit:
            raise Unsupported("the error bounds are too large for the check")
        return term

    def term(self, node: E.Expr) -> _Term:
        key = id(node)
        if key not in self.memo:
            self.memo[key] = self.checked(self._term(node))
        return self.memo[key]

    def _term(self, node: E.Expr) -> _Term:
        q = self.q
        now, nxt = self.magnitudes(node)
        if isinstance(node, E.Var):
            if node.name not in PERCEPT_INDEX:
                raise Unsupported(f"V reads {node.name!r}, not a percept")
            k = PERCEPT_INDEX[node.name]
            return _Term(f"truth[{k}]", f"inc_truth_{k}", 0.0, 0.0, now, nxt)
        if isinstance(node, E.Const):
            rounded = float(_encoding.grid(node.value, self.bits))
            return _Term(self.lit(node.value), None, abs(node.value - rounded), 0.0, now, nxt)
        if isinstance(node, E.Neg):
            a = self.term(node.a)
            return _Term(self.temp(f"-{a.value}"), a.inc and self.temp(f"-{a.inc}"),
                         a.e_value, a.e_inc, now, nxt)
        if isinstance(node, (E.Add, E.Sub)):
            a, b = self.term(node.a), self.term(node.b)
            op = "+" if isinstance(node, E.Add) else "-"
            if a.inc is None and b.inc is None:
                inc = None
            elif b.inc is None:
                inc = a.inc
            elif a.inc is None:
                inc = b.inc if op == "+" else self.temp(f"-{b.inc}")
            else:
                inc = self.temp(f"{a.inc} {op} {b.inc}")
            return _Term(self.temp(f"{a.value} {op} {b.value}"), inc,
                         a.e_value + b.e_value, a.e_inc + b.e_inc, now, nxt)
        if isinstance(node, E.Mul):
            return self._product(node, now, nxt)
        if isinstance(node, E.Square):
            a = self.term(node.a)
            if a.inc is None:
                raise Unsupported("the square of a constant")
            value = self.temp(f"{a.value} * {a.value}")
            both = self.temp(f"{a.value} + {a.value} + {a.inc}")  # a0 + a1
            e_both = 2 * a.e_value + a.e_inc
            inc = self.temp(f"{a.inc} * {both}")
            return _Term(value, inc,
                         q + a.e_value * (2 * a.now + a.e_value),
                         q + a.e_inc * (a.now + a.next + e_both) + a.delta * e_both, now, nxt)
        if isinstance(node, E.Abs):
            a = self.term(node.a)
            value = self.temp(f"explorer_fabs({a.value})")
            if a.inc is None:
                return _Term(value, None, a.e_value, 0.0, now, nxt)
            inc = self.temp(f"explorer_fabs({a.value} + {a.inc}) - {value}")
            return _Term(value, inc, a.e_value, 2 * a.e_value + a.e_inc, now, nxt)
        if type(node) in FUNCTIONS:
            return self._function(node, now, nxt)
        raise Unsupported(f"V has a {type(node).__name__} node")

    def _product(self, node: E.Mul, now: float, nxt: float) -> _Term:
        q = self.q
        a, b = self.term(node.a), self.term(node.b)
        if isinstance(node.b, E.Const):
            a, b = b, a
            node_a = node.b
        else:
            node_a = node.a
        if isinstance(node_a, E.Const):  # c x: c on the grid is c~, off it by e_c
            c = abs(node_a.value) + a.e_value
            if b.inc is None:
                raise Unsupported("a product of constants")
            return _Term(self.temp(f"{a.value} * {b.value}"), self.temp(f"{a.value} * {b.inc}"),
                         q + c * b.e_value + a.e_value * b.now,
                         q + c * b.e_inc + a.e_value * b.delta, now, nxt)
        if a.inc is None or b.inc is None:
            raise Unsupported("a product with a constant sub-expression")
        # (a b)' = a' b1 + a0 b', with b1 = b0 + b'
        b1 = self.temp(f"{b.value} + {b.inc}")
        e_b1 = b.e_value + b.e_inc
        inc = self.temp(f"{a.inc} * {b1} + {a.value} * {b.inc}")
        e_value = q + a.e_value * (b.now + b.e_value) + a.now * b.e_value
        e_inc = (2 * q + a.e_inc * (b.next + e_b1) + a.delta * e_b1
                 + a.e_value * (b.delta + b.e_inc) + a.now * b.e_inc)
        return _Term(self.temp(f"{a.value} * {b.value}"), inc, e_value, e_inc, now, nxt)

    def _function(self, node: E.Expr, now: float, nxt: float) -> _Term:
        q = self.q
        name = FUNCTIONS[type(node)]
        approx = self.encodings.get(name)
        if approx is None:
            raise Unsupported(f"no encoding of {name}")
        a = self.term(node.a)
        if a.inc is None:
            raise Unsupported(f"{name} of a constant")
        if isinstance(node, E.Atan2):  # atan(a / b) for a constant b > 0, a * (1 / b)
            b = node.b.value  # a positive constant (``supported``)
            inv = float(_encoding.grid(1.0 / b, self.bits))
            off = abs(inv - 1.0 / b)
            x0 = self.temp(f"{a.value} * {self.lit(inv)}")
            dx = self.temp(f"{a.inc} * {self.lit(inv)}")
            e_x0 = q + (a.now + a.e_value) * off + a.e_value / b
            e_dx = q + (a.delta + a.e_inc) * off + a.e_inc / b
        else:
            x0, dx, e_x0, e_dx = a.value, a.inc, a.e_value, a.e_inc
        lo, hi = self.lit(approx.lo), self.lit(approx.hi)
        self.lines.append(
            f"    __CPROVER_assert({x0} >= {lo} && {x0} <= {hi} && {x0} + {dx} >= {lo} && "
            f"{x0} + {dx} <= {hi}, \"encoding: {name} argument of V at now and next in "
            f"[{approx.lo:.6g}, {approx.hi:.6g}]\");"
        )
        h = self.temp(f"{x0} - {self.lit(approx.centre)}")  # exact: both on the grid
        c = approx.coefficients
        n = len(c) - 1
        radius = max(approx.hi - approx.centre, approx.centre - approx.lo)
        size_p = {n: abs(c[n])}  # bounds on |p_k| and |D_k| (below): no product may overflow
        for k in range(n - 1, -1, -1):
            size_p[k] = abs(c[k]) + radius * size_p[k + 1]
        size_q = {n - 1: abs(c[n])}
        for k in range(n - 2, -1, -1):
            size_q[k] = radius * size_q[k + 1] + size_p[k + 1]
        if max(radius, *size_p.values(), *size_q.values()) > self.limit:
            raise Unsupported(f"the {name} polynomial's values are too large for the check")
        # Horner at h, keeping the partial values p_k (p_n = c_n, p_k = p_{k+1} h + c_k)
        partial = {n: self.lit(c[n])}
        e_partial = {n: 0.0}
        for k in range(n - 1, -1, -1):
            partial[k] = self.temp(f"{partial[k + 1]} * {h} + {self.lit(c[k])}")
            e_partial[k] = q + radius * e_partial[k + 1]
        if n == 0:
            inc, e_poly = None, 0.0
        else:
            # Q = D_0: D_{n-1} = c_n, D_k = D_{k+1} (h + k) + p_{k+1}
            hb = self.temp(f"{h} + {dx}")
            quotient, e_quotient = self.lit(c[n]), 0.0
            for k in range(n - 2, -1, -1):
                quotient = self.temp(f"{quotient} * {hb} + {partial[k + 1]}")
                e_quotient = q + radius * e_quotient + e_partial[k + 1]
            inc = self.temp(f"{dx} * {quotient}")
            width = approx.hi - approx.lo  # |dx|: both arguments are asserted in the range
            e_poly = q + width * e_quotient
        # |f(x0) - p~(x0)| <= approx.error (fit, rounding, one ulp); f is 1-Lipschitz
        e_value = approx.error + e_x0
        e_inc = _encoding.SAFETY * 2 * approx.fit + e_poly + 2 * e_x0 + e_dx
        if inc is None:
            return _Term(partial[0], None, e_value, 0.0, now, nxt)
        return _Term(partial[0], inc, e_value, e_inc, now, nxt)


def _outward(value: float, fraction_bits: int) -> float:
    """A bound on the grid, rounded up (the fit bounds in it already carry SAFETY)."""
    return float(_encoding.grid(np.nextafter(value, np.inf), fraction_bits, "up"))


def percept_boxes(system: System, state_boxes: dict, slack: float) -> tuple[dict, dict]:
    """Boxes of (d, psi) = m*(now) over the state box, and of m*(next) over state and percept,
    widened by ``slack`` (relative and absolute): the program's next state differs from the
    exact one by its encodings' errors and its rounding."""
    truth = system.ground_truth_exprs
    next_state = system.next_state_expressions()
    now, nxt = {}, {}
    for name in PERCEPT_INDEX:
        now[name] = interval.enclose(truth[name], state_boxes)
        lo, hi = interval.enclose(E.substitute(truth[name], next_state), state_boxes)
        nxt[name] = (lo - slack * (1 + np.abs(lo)), hi + slack * (1 + np.abs(hi)))
    return now, nxt


def increment_check(system: System, invariant: str, *, encodings, state_boxes: dict,
                    slack: float, fraction_bits: int, fixed_width: int,
                    literal: Callable[[float], str], text: str) -> list[str]:
    """C for ``main`` that asserts V(m*(next)) <= V(m*(now)) by increments, for a V that
    ``supported`` accepts. ``state_boxes`` holds the state and percept boxes, ``slack``
    widens the next percepts' boxes (``percept_boxes``); ``literal`` writes a grid literal;
    ``text`` is the assertion's description. Raises ExplorerError when the rules do not
    cover V or a cell's values are too large for the check."""
    boxes_now, boxes_next = percept_boxes(system, state_boxes, slack)
    builder = _Builder(encodings, fraction_bits, fixed_width, boxes_now, boxes_next, literal)
    for name, k in PERCEPT_INDEX.items():
        builder.lines.append(f"    explorer_real inc_truth_{k} = next_truth[{k}] - truth[{k}];"
                             f" /* {name}: exact */")
    root = system.tracking_errors[invariant].expression
    try:
        inner = builder.term(root.a if isinstance(root, (E.Abs, E.Sqrt)) else root)
    except Unsupported as error:
        raise ExplorerError(
            f"the increment check of {invariant} cannot be built for this cell ({error}); "
            "choose the rounded comparison (HarnessOptions(comparison='rounded'))"
        ) from None
    e_value = _outward(inner.e_value, fraction_bits)
    e_inc = _outward(inner.e_inc, fraction_bits)
    lines = builder.lines
    lines.append(f"    explorer_real inc_k = explorer_perturb({inner.inc}, {literal(e_inc)});")
    if isinstance(root, E.Abs):
        lines.append(f"    explorer_real inc_s = explorer_perturb({inner.value}, "
                     f"{literal(e_value)});")
        lines.append(f'    __CPROVER_assert(explorer_fabs(inc_s + inc_k) <= explorer_fabs(inc_s), '
                     f'"{text}");')
    else:  # V itself or sqrt(V's radicand): V(next) <= V(now) when the increment is <= 0
        lines.append(f'    __CPROVER_assert(inc_k <= 0, "{text}");')
    return lines
