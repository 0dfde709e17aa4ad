"""A small expression language in which each case study is written once.

Every back end (numpy evaluation, Pyomo, interval enclosure, C source) walks the same tree,
so the four can never disagree about a formula. Nodes are immutable and compared by
identity: a shared sub-expression (the next state used by several tracking errors) is one
object, and every walker memoises on ``id(node)`` so it is evaluated once.

Nodes:
    Const(value)                 a float literal (the double is the exact value meant)
    Var(name)                    a state, percept or control variable
    Add, Sub, Mul, Div           binary arithmetic
    Neg, Square, Sqrt, Abs       unary
    Sin, Cos                     trigonometry (radians)
    Atan2(a, b)                  atan2 as in C; the back ends require b > 0 where they
                                 rewrite it as atan(a / b) (Pyomo, intervals)
    Saturate(arg, limit, inside, above, below)
                                 the saturated controller: ``above`` if arg >= limit,
                                 ``below`` if arg <= -limit, else ``inside`` (built from
                                 the same ``arg`` object, see ``saturate``). Each choice is
                                 one controller branch.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Literal

BranchName = Literal["unsaturated", "saturated_high", "saturated_low"]
BRANCHES: tuple[BranchName, ...] = ("unsaturated", "saturated_high", "saturated_low")


class Expr:
    """Base class; the arithmetic operators build trees."""

    __slots__ = ()

    def __add__(self, other: ExprLike) -> Expr:
        return Add(self, lift(other))

    def __radd__(self, other: ExprLike) -> Expr:
        return Add(lift(other), self)

    def __sub__(self, other: ExprLike) -> Expr:
        return Sub(self, lift(other))

    def __rsub__(self, other: ExprLike) -> Expr:
        return Sub(lift(other), self)

    def __mul__(self, other: ExprLike) -> Expr:
        return Mul(self, lift(other))

    def __rmul__(self, other: ExprLike) -> Expr:
        return Mul(lift(other), self)

    def __truediv__(self, other: ExprLike) -> Expr:
        return Div(self, lift(other))

    def __rtruediv__(self, other: ExprLike) -> Expr:
        return Div(lift(other), self)

    def __neg__(self) -> Expr:
        return Neg(self)

    def children(self) -> tuple[Expr, ...]:
        return ()


ExprLike = Expr | float | int


@dataclass(frozen=True, eq=False)
class Const(Expr):
    value: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", float(self.value))


@dataclass(frozen=True, eq=False)
class Var(Expr):
    name: str


@dataclass(frozen=True, eq=False)
class _Binary(Expr):
    a: Expr
    b: Expr

    def children(self) -> tuple[Expr, ...]:
        return (self.a, self.b)


@dataclass(frozen=True, eq=False)
class _Unary(Expr):
    a: Expr

    def children(self) -> tuple[Expr, ...]:
        return (self.a,)


class Add(_Binary):
    pass


class Sub(_Binary):
    pass


class Mul(_Binary):
    pass


class Div(_Binary):
    pass


class Atan2(_Binary):
    pass


class Neg(_Unary):
    pass


class Square(_Unary):
    pass


class Sqrt(_Unary):
    pass


class Abs(_Unary):
    pass


class Sin(_Unary):
    pass


class Cos(_Unary):
    pass


@dataclass(frozen=True, eq=False)
class Saturate(Expr):
    arg: Expr
    limit: float
    inside: Expr
    above: Expr
    below: Expr

    def __post_init__(self) -> None:
        if not self.limit > 0:
            raise ValueError(f"saturation limit must be positive, got {self.limit}")
        object.__setattr__(self, "limit", float(self.limit))

    def children(self) -> tuple[Expr, ...]:
        return (self.arg, self.inside, self.above, self.below)

    def branch(self, name: BranchName) -> Expr:
        """The expression of one branch."""
        if name == "unsaturated":
            return self.inside
        if name == "saturated_high":
            return self.above
        if name == "saturated_low":
            return self.below
        raise ValueError(f"unknown branch {name!r}; branches are {BRANCHES}")


def lift(value: ExprLike) -> Expr:
    if isinstance(value, Expr):
        return value
    if isinstance(value, (int, float)):
        return Const(float(value))
    raise TypeError(f"cannot use {type(value).__name__} in an expression")


def saturate(
    arg: ExprLike,
    limit: float,
    inside: Callable[[Expr], ExprLike],
    above: ExprLike,
    below: ExprLike,
) -> Saturate:
    """``above`` if arg >= limit, ``below`` if arg <= -limit, else ``inside(arg)``."""
    arg = lift(arg)
    return Saturate(arg, limit, lift(inside(arg)), lift(above), lift(below))


def sin(a: ExprLike) -> Expr:
    return Sin(lift(a))


def cos(a: ExprLike) -> Expr:
    return Cos(lift(a))


def atan2(a: ExprLike, b: ExprLike) -> Expr:
    return Atan2(lift(a), lift(b))


def fabs(a: ExprLike) -> Expr:
    return Abs(lift(a))


def sqrt(a: ExprLike) -> Expr:
    return Sqrt(lift(a))


def square(a: ExprLike) -> Expr:
    return Square(lift(a))


def walk(root: Expr) -> Iterator[Expr]:
    """Every node once, children before parents."""
    seen: set[int] = set()
    stack: list[tuple[Expr, bool]] = [(root, False)]
    while stack:
        node, expanded = stack.pop()
        if id(node) in seen:
            continue
        if expanded:
            seen.add(id(node))
            yield node
        else:
            stack.append((node, True))
            stack.extend((child, False) for child in node.children() if id(child) not in seen)


def free_variables(root: Expr) -> set[str]:
    """Names of the variables the expression depends on."""
    names: set[str] = set()
    for node in walk(root):
        if isinstance(node, Var):
            names.add(node.name)
    return names


def saturations(root: Expr) -> list[Saturate]:
    """The Saturate nodes of an expression, in a fixed order."""
    return [node for node in walk(root) if isinstance(node, Saturate)]


def _rebuild(root: Expr, override: Callable[[Expr, Callable[[Expr], Expr]], Expr | None]) -> Expr:
    """The tree rebuilt bottom-up; ``override(node, rebuild)`` gives a node's replacement,
    or None to rebuild it from its (rebuilt) children. Shared sub-trees stay shared."""
    memo: dict[int, Expr] = {}

    def rebuild(node: Expr) -> Expr:
        key = id(node)
        if key in memo:
            return memo[key]
        out = override(node, rebuild)
        if out is not None:
            pass
        elif isinstance(node, (Var, Const)):
            out = node
        elif isinstance(node, Saturate):
            out = Saturate(
                rebuild(node.arg), node.limit, rebuild(node.inside),
                rebuild(node.above), rebuild(node.below),
            )
        elif isinstance(node, _Binary):
            out = type(node)(rebuild(node.a), rebuild(node.b))
        elif isinstance(node, _Unary):
            out = type(node)(rebuild(node.a))
        else:  # pragma: no cover - every node type is handled above
            raise TypeError(f"unknown node {type(node).__name__}")
        memo[key] = out
        return out

    return rebuild(root)


def substitute(root: Expr, mapping: Mapping[str, Expr]) -> Expr:
    """The expression with variables replaced; shared sub-trees stay shared."""
    return _rebuild(root, lambda node, _: mapping.get(node.name, node)
                    if isinstance(node, Var) else None)


def without_zero_terms(root: Expr) -> Expr:
    """The expression with products by the constant 0 and sums with 0 folded away (a
    learned coefficient of exactly 0 then costs no operation in any back end)."""
    def zero(node: Expr) -> bool:
        return isinstance(node, Const) and node.value == 0.0

    def fold_zero(node: Expr, rebuild: Callable[[Expr], Expr]) -> Expr | None:
        if not isinstance(node, (Add, Mul)):
            return None
        a, b = rebuild(node.a), rebuild(node.b)
        if isinstance(node, Mul):
            return Const(0.0) if zero(a) or zero(b) else Mul(a, b)
        return b if zero(a) else a if zero(b) else Add(a, b)

    return _rebuild(root, fold_zero)


def replace_node(root: Expr, target: Expr, replacement: Expr) -> Expr:
    """The expression with the node ``target`` (by identity) replaced."""
    return _rebuild(root, lambda node, _: replacement if node is target else None)


def choose_branches(root: Expr, choice: Mapping[int, BranchName]) -> Expr:
    """Replace every Saturate node (keyed by ``id``) by the named branch's expression."""
    return _rebuild(root, lambda node, rebuild: rebuild(node.branch(choice[id(node)]))
                    if isinstance(node, Saturate) else None)


def squared(root: Expr) -> Expr:
    """A smooth expression for ``root ** 2`` when root is |a| or sqrt(a) (tracking errors).

    Optimisers need smooth constraints: ``V(next) >= V(now)`` for V = |a| is
    ``a_next**2 >= a_now**2``. Derived from the one definition, never written by hand.
    """
    if isinstance(root, Abs):
        return Square(root.a)
    if isinstance(root, Sqrt):
        return root.a
    return Square(root)


def fold(root: Expr, handlers: Mapping[type, Callable[..., object]]) -> object:
    """Evaluate bottom-up with ``handlers[type](node, *child_values)``; memoised per node."""
    values: dict[int, object] = {}
    for node in walk(root):
        handler = handlers.get(type(node))
        if handler is None:
            raise TypeError(f"no handler for {type(node).__name__}")
        values[id(node)] = handler(node, *(values[id(c)] for c in node.children()))
    return values[id(root)]
