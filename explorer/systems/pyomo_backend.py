"""Pyomo expressions for one controller branch at a time.

Ipopt needs smooth problems, so a Saturate node is never translated as such: the caller
picks a branch for every Saturate node, and ``to_pyomo`` returns the branch's expression
together with the guard constraints under which that branch is the one taken (the closure
of the branch's region, as a solver works with closed sets).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from explorer.systems import expr as E


@dataclass(frozen=True)
class Guard:
    """``lower <= expression <= upper`` (either bound may be None)."""

    expression: Any
    lower: float | None
    upper: float | None


def to_pyomo(
    root: E.Expr,
    env: Mapping[str, Any],
    branch: E.BranchName | Mapping[int, E.BranchName] = "unsaturated",
) -> tuple[Any, list[Guard]]:
    """Translate ``root`` with variables bound to Pyomo variables or expressions.

    Args:
        root: the expression.
        env: variable name -> Pyomo Var, expression or float.
        branch: one branch name for every Saturate node, or a mapping from ``id(node)``.

    Returns:
        The Pyomo expression and the guards of the chosen branches.
    """
    import pyomo.environ as pyo

    guards: list[Guard] = []
    memo: dict[int, Any] = {}

    def chosen(node: E.Saturate) -> E.BranchName:
        return branch if isinstance(branch, str) else branch[id(node)]

    def build(node: E.Expr) -> Any:
        key = id(node)
        if key in memo:
            return memo[key]
        kind = type(node)
        if kind is E.Const:
            out = node.value
        elif kind is E.Var:
            try:
                out = env[node.name]
            except KeyError:
                raise KeyError(f"no Pyomo value given for variable {node.name!r}") from None
        elif kind is E.Add:
            out = build(node.a) + build(node.b)
        elif kind is E.Sub:
            out = build(node.a) - build(node.b)
        elif kind is E.Mul:
            out = build(node.a) * build(node.b)
        elif kind is E.Div:
            out = build(node.a) / build(node.b)
        elif kind is E.Neg:
            out = -build(node.a)
        elif kind is E.Square:
            a = build(node.a)
            out = a * a
        elif kind is E.Sqrt:
            out = pyo.sqrt(build(node.a))
        elif kind is E.Abs:
            out = abs(build(node.a))
        elif kind is E.Sin:
            out = pyo.sin(build(node.a))
        elif kind is E.Cos:
            out = pyo.cos(build(node.a))
        elif kind is E.Atan2:
            if not isinstance(node.b, E.Const) or node.b.value <= 0:
                raise ValueError("Pyomo back end: atan2(a, b) needs a positive constant b")
            # atan2(a, b) == atan(a / b) for b > 0: the smooth form Ipopt can use.
            out = pyo.atan(build(node.a) / node.b.value)
        elif kind is E.Saturate:
            name = chosen(node)
            arg = build(node.arg)
            if name == "unsaturated":
                guards.append(Guard(arg, -node.limit, node.limit))
            elif name == "saturated_high":
                guards.append(Guard(arg, node.limit, None))
            elif name == "saturated_low":
                guards.append(Guard(arg, None, -node.limit))
            else:
                raise ValueError(f"unknown branch {name!r}; branches are {E.BRANCHES}")
            out = build(node.branch(name))
        else:
            raise TypeError(f"no Pyomo rule for {kind.__name__}")
        memo[key] = out
        return out

    return build(root), guards
