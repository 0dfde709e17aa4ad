"""A template of the user's own: V written as a formula with free parameters p0, p1, ...

    explorer certificate SYSTEM --template "max(y + p0 * sin(theta), -y - p0 * sin(theta))"

The formula is in the certificate's Python syntax (``explorer.systems.python_backend``):
numbers, the partition domain's state names (``y``, ``theta``), the parameters ``p0``,
``p1``, ..., ``+ - * /``, ``**`` with an integer exponent 1 to 8, parentheses and the
functions abs, min, max, sin, cos, tan, atan, sqrt (exp has no interval enclosure in
explorer and is refused). A top-level max gives V's pieces. It is read with ``ast`` and
checked node by node before it becomes an expression tree; nothing of it is evaluated as
Python. Every parameter is searched in the same box (``DEFAULT_BOUNDS``, or ``bounds``).
"""

from __future__ import annotations

import ast
import re

from explorer.abstraction.synthesis.templates import Template
from explorer.errors import ExplorerError
from explorer.systems import System
from explorer.systems.python_backend import FUNCTIONS, POWERS, from_python

DEFAULT_BOUNDS = (-10.0, 10.0)
PARAMETER = re.compile(r"p(0|[1-9][0-9]*)")
_OPERATORS = (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow, ast.USub, ast.UAdd)
_REFUSED = {"exp": "exp has no interval enclosure in explorer's back ends"}


def expression_template(text: str, system: System,
                        bounds: tuple[float, float] = DEFAULT_BOUNDS) -> Template:
    """The template of formula ``text`` over ``system``'s domain (see the module docstring);
    a one-line error for bad syntax, an unknown name or function, or no parameter."""
    where = f"template {text.strip()[:60]!r}"
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as error:
        raise ExplorerError(f"{where} is not a formula: {error.msg}") from None
    states = tuple(system.domain)
    calls = {id(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)}
    parameters: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            name = node.func.id if isinstance(node.func, ast.Name) else ast.unparse(node.func)
            if name in _REFUSED:
                raise ExplorerError(f"{where}: {_REFUSED[name]}")
            if name not in FUNCTIONS or node.keywords or not node.args:
                raise ExplorerError(f"{where}: unknown function {name!r}; use "
                                    f"{', '.join(f for f in FUNCTIONS if f not in _REFUSED)}")
        elif isinstance(node, ast.Name) and id(node) not in calls:
            if PARAMETER.fullmatch(node.id):
                parameters.add(node.id)
            elif node.id not in states:
                raise ExplorerError(f"{where}: unknown name {node.id!r}; use the state names "
                                    f"{', '.join(states)} and parameters p0, p1, ...")
        elif isinstance(node, ast.Constant):
            if not isinstance(node.value, (int, float)) or isinstance(node.value, bool):
                raise ExplorerError(f"{where}: {node.value!r} is not a number")
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
            if not (isinstance(node.right, ast.Constant) and node.right.value in POWERS):
                raise ExplorerError(f"{where}: ** takes an integer exponent 1 to 8, not "
                                    f"{ast.unparse(node.right)!r}")
        elif not isinstance(node, (ast.Expression, ast.BinOp, ast.UnaryOp, ast.Load,
                                   ast.Name, *_OPERATORS)):
            raise ExplorerError(f"{where}: a {type(node).__name__} is not allowed in a "
                                "template (numbers, names, + - * / **, functions)")
    if not parameters:
        raise ExplorerError(f"{where} has no free parameters: nothing to search; name them "
                            "p0, p1, ...")
    names = tuple(sorted(parameters, key=lambda p: int(p[1:])))
    return Template(text.strip(), names, tuple(bounds for _ in names),
                    tuple(from_python(text.strip())))
