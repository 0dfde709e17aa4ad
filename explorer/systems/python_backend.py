"""Python-syntax text of expressions, and a small evaluator for such text.

The text is what a certificate file records so that any reader can evaluate the formula
without explorer: numbers, the state names, ``+ - * / **``, parentheses and the functions
abs, min, max, sin, cos, tan, atan, sqrt, exp. ``evaluate_text`` reads it back with numpy
(``max``/``min`` element-wise), after checking that it uses nothing else.
"""

from __future__ import annotations

import ast
import functools
from collections.abc import Mapping

import numpy as np

from explorer.errors import ExplorerError
from explorer.systems import expr as E

FUNCTIONS = {
    "abs": np.abs,
    "min": lambda *a: functools.reduce(np.minimum, a),  # np.minimum's third argument is out
    "max": lambda *a: functools.reduce(np.maximum, a),
    "sin": np.sin, "cos": np.cos,
    "tan": np.tan, "atan": np.arctan, "sqrt": np.sqrt, "exp": np.exp,
}
POWERS = range(1, 9)
"""Integer exponents ``**`` may have in a formula read into expressions."""
_OPERATORS = (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow, ast.USub, ast.UAdd)


def to_python(root: E.Expr) -> str:
    """The expression as Python text (fully parenthesised; numbers read back exactly)."""

    def const(node: E.Const) -> str:
        text = repr(node.value)
        if text in ("inf", "-inf", "nan"):
            raise ExplorerError(f"cannot write {text} in a formula")
        return f"({text})" if text.startswith("-") else text

    def atan2(node: E.Atan2, a: str, b: str) -> str:
        if not (isinstance(node.b, E.Const) and node.b.value > 0):
            raise ExplorerError("atan2(a, b) is written as atan(a / b) only for a constant b > 0")
        return f"atan({a} / {b})"

    def saturate(node: E.Saturate, *_: str) -> str:
        raise ExplorerError("a saturated expression has no formula in the certificate syntax")

    handlers = {
        E.Const: const,
        E.Var: lambda n: n.name,
        E.Add: lambda n, a, b: f"({a} + {b})",
        E.Sub: lambda n, a, b: f"({a} - {b})",
        E.Mul: lambda n, a, b: f"({a} * {b})",
        E.Div: lambda n, a, b: f"({a} / {b})",
        E.Neg: lambda n, a: f"(-{a})",
        E.Square: lambda n, a: f"({a} ** 2)",
        E.Sqrt: lambda n, a: f"sqrt({a})",
        E.Abs: lambda n, a: f"abs({a})",
        E.Sin: lambda n, a: f"sin({a})",
        E.Cos: lambda n, a: f"cos({a})",
        E.Atan2: atan2,
        E.Saturate: saturate,
    }
    return str(E.fold(root, handlers))


def max_text(parts: list[str]) -> str:
    """``max(a, b, ...)`` (the single part itself when there is one)."""
    return parts[0] if len(parts) == 1 else f"max({', '.join(parts)})"


def evaluate_text(text: str, env: Mapping[str, np.ndarray | float]) -> np.ndarray:
    """Value of formula ``text`` (the syntax of the module docstring) with numpy arrays."""
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as error:
        raise ExplorerError(f"formula {text[:60]!r} is not Python syntax: {error.msg}") from None
    for node in ast.walk(tree):
        if isinstance(node, ast.Name):
            if node.id not in env and node.id not in FUNCTIONS:
                raise ExplorerError(f"formula uses unknown name {node.id!r}")
        elif isinstance(node, ast.Call):
            if not (isinstance(node.func, ast.Name) and node.func.id in FUNCTIONS) \
                    or node.keywords:
                raise ExplorerError("formula calls something other than "
                                    f"{', '.join(FUNCTIONS)}")
        elif isinstance(node, ast.Constant):
            if not isinstance(node.value, (int, float)) or isinstance(node.value, bool):
                raise ExplorerError(f"formula holds a non-number {node.value!r}")
        elif not isinstance(node, (ast.Expression, ast.BinOp, ast.UnaryOp, ast.Load,
                                   *_OPERATORS)):
            raise ExplorerError(f"formula holds a {type(node).__name__}, which the "
                                "certificate syntax does not allow")
    namespace = {**FUNCTIONS, **{k: np.asarray(v, float) for k, v in env.items()}}
    with np.errstate(all="ignore"):
        return np.asarray(eval(compile(tree, "<formula>", "eval"), {"__builtins__": {}},
                               namespace), float)


def from_python(text: str) -> list[E.Expr]:
    """The terms of formula ``text`` as expressions: V = max(terms) for a top-level max,
    else the one term. Nested max and min are written with |.|, tan as sin / cos, x ** n
    (n = 1 to 8) by squaring; exp, which no back end of explorer has, is an error."""
    try:
        tree = ast.parse(text, mode="eval").body
    except SyntaxError as error:
        raise ExplorerError(f"formula {text[:60]!r} is not Python syntax: {error.msg}") from None
    if isinstance(tree, ast.Call) and isinstance(tree.func, ast.Name) \
            and tree.func.id == "max" and len(tree.args) >= 1:
        return [_to_expr(arg) for arg in tree.args]
    return [_to_expr(tree)]


def _to_expr(node: ast.AST) -> E.Expr:
    binary = {ast.Add: E.Add, ast.Sub: E.Sub, ast.Mult: E.Mul, ast.Div: E.Div}
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) \
            and not isinstance(node.value, bool):
        return E.Const(float(node.value))
    if isinstance(node, ast.Name):
        return E.Var(node.id)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        inner = _to_expr(node.operand)
        return E.Neg(inner) if isinstance(node.op, ast.USub) else inner
    if isinstance(node, ast.BinOp) and type(node.op) in binary:
        return binary[type(node.op)](_to_expr(node.left), _to_expr(node.right))
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow) \
            and isinstance(node.right, ast.Constant) and node.right.value in POWERS:
        return _power(_to_expr(node.left), int(node.right.value))
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and not node.keywords:
        args = [_to_expr(a) for a in node.args]
        unary = {"abs": E.Abs, "sin": E.Sin, "cos": E.Cos, "sqrt": E.Sqrt}
        name = node.func.id
        if name in unary and len(args) == 1:
            return unary[name](args[0])
        if name == "tan" and len(args) == 1:
            return E.Sin(args[0]) / E.Cos(args[0])
        if name == "atan" and len(args) == 1:
            return E.Atan2(args[0], E.Const(1.0))
        if name in ("max", "min") and len(args) >= 2:
            out = args[0]
            sign = 1.0 if name == "max" else -1.0
            for other in args[1:]:
                out = 0.5 * (out + other + sign * E.fabs(out - other))
            return out
    raise ExplorerError(f"formula part {ast.unparse(node)[:60]!r} has no expression in "
                        "explorer's back ends (numbers, names, + - * /, ** 1 to 8, abs, sin, "
                        "cos, tan, sqrt, atan, min, max)")


def _power(base: E.Expr, n: int) -> E.Expr:
    """base ** n by squaring (the interval arithmetic encloses a square tighter than a
    product); the one ``base`` object is shared."""
    if n == 1:
        return base
    half = _power(base, n // 2)
    return E.Square(half) if n % 2 == 0 else base * E.Square(half)
