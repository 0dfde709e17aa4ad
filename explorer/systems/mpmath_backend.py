"""Exact evaluation of expressions with mpmath (60 significant digits by default).

A back end like ``numpy_backend``: one handler per node type (``HANDLERS``), walked by
``expr.fold``. ``explorer.verify`` replays CBMC counterexamples with it, to tell failures
of the mathematics from artefacts of floating or fixed point.
"""

from __future__ import annotations

from collections.abc import Mapping

import mpmath

from explorer.systems import expr as E

DIGITS = 60


def _saturate(node: E.Saturate, arg, inside, above, below):
    # Branch order as in the C code: the high test first, then the low one.
    if arg >= node.limit:
        return above
    if arg <= -node.limit:
        return below
    return inside


HANDLERS = {
    E.Const: lambda node: mpmath.mpf(node.value),
    E.Add: lambda node, a, b: a + b,
    E.Sub: lambda node, a, b: a - b,
    E.Mul: lambda node, a, b: a * b,
    E.Div: lambda node, a, b: a / b,
    E.Neg: lambda node, a: -a,
    E.Square: lambda node, a: a * a,
    E.Sqrt: lambda node, a: mpmath.sqrt(a),
    E.Abs: lambda node, a: abs(a),
    E.Sin: lambda node, a: mpmath.sin(a),
    E.Cos: lambda node, a: mpmath.cos(a),
    E.Atan2: lambda node, a, b: mpmath.atan2(a, b),
    E.Saturate: _saturate,
}


def evaluate(root: E.Expr, env: Mapping[str, float], digits: int = DIGITS) -> mpmath.mpf:
    """The expression at the given (double) variable values, in ``digits``-digit arithmetic."""
    with mpmath.workdps(digits):
        values = {k: mpmath.mpf(v) for k, v in env.items()}

        def var(node: E.Var) -> mpmath.mpf:
            try:
                return values[node.name]
            except KeyError:
                raise KeyError(f"no value given for variable {node.name!r}") from None

        return +E.fold(root, {**HANDLERS, E.Var: var})
