"""Vectorised numpy evaluation of expressions over batches."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from explorer.systems import expr as E


def evaluate(root: E.Expr, env: Mapping[str, np.ndarray | float]) -> np.ndarray:
    """Value of ``root`` with each variable bound to an array (broadcast together)."""

    def var(node: E.Var) -> np.ndarray:
        try:
            return np.asarray(env[node.name], dtype=float)
        except KeyError:
            raise KeyError(f"no value given for variable {node.name!r}") from None

    def saturate(node, arg, inside, above, below):
        # Branch order as in the C code: the high test first, then the low one.
        return np.where(arg >= node.limit, above, np.where(arg <= -node.limit, below, inside))

    handlers = {
        E.Const: lambda n: np.float64(n.value),
        E.Var: var,
        E.Add: lambda n, a, b: a + b,
        E.Sub: lambda n, a, b: a - b,
        E.Mul: lambda n, a, b: a * b,
        E.Div: lambda n, a, b: a / b,
        E.Neg: lambda n, a: -a,
        E.Square: lambda n, a: a * a,
        E.Sqrt: lambda n, a: np.sqrt(a),
        E.Abs: lambda n, a: np.abs(a),
        E.Sin: lambda n, a: np.sin(a),
        E.Cos: lambda n, a: np.cos(a),
        E.Atan2: lambda n, a, b: np.arctan2(a, b),
        E.Saturate: saturate,
    }
    return np.asarray(E.fold(root, handlers), dtype=float)


def branch_index(root: E.Saturate, env: Mapping[str, np.ndarray | float]) -> np.ndarray:
    """Which branch each sample takes: index into ``expr.BRANCHES``."""
    arg = evaluate(root.arg, env)
    return np.where(arg >= root.limit, 1, np.where(arg <= -root.limit, 2, 0))
