"""Interval forward-mode differentiation of ``explorer.systems.expr`` trees (a back end
like ``numpy_backend``, with one rule per node type in ``RULES``), and the mean-value form
built on it.

The certificate needs tight interval bounds of V(next)**2 - V(now)**2 over small boxes. The
natural interval extension (``explorer.systems.interval.enclose``) suffers from the
dependency problem there: both terms vary by about the same amount over a box and the
difference of their enclosures is far wider than the range of the difference. The
mean-value form

    F(X) is contained in F(m) + sum_i G_i(X) * (X_i - m_i)

with G_i(X) an enclosure of the (generalised) partial derivatives over the box X and m its
midpoint overestimates only quadratically in the box width. ``enclose_with_gradient`` walks an
expression once and returns the value enclosure and the gradient enclosures over a batch of
boxes; ``mean_value_enclosure`` combines them with the natural extension (the intersection of
two enclosures is an enclosure).

Soundness notes:

* Every interval operation uses the outward-rounded kernels of
  ``explorer.systems.interval``.
* ``Abs`` and ``Saturate`` are not differentiable everywhere, but they are Lipschitz, and for a
  Lipschitz function Lebourg's mean-value theorem holds with the Clarke generalised gradient,
  which is contained in the hull of the one-sided gradients: ``sign`` in [-1, 1] for ``Abs``
  where its argument's box holds 0, the hull of the active branches for ``Saturate``. That
  needs the saturated function to be *continuous* (the inside branch meets the saturated
  constants at +-limit); :func:`saturations_continuous` checks this, and callers must fall
  back to the natural extension if it fails.
* ``Sqrt`` at 0 and division by a box holding 0 give infinite derivative bounds (still
  sound); the intersection with the natural extension then keeps the result useful.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from explorer.systems import expr as E
from explorer.systems import interval as I
from explorer.systems import numpy_backend

Interval = tuple[np.ndarray, np.ndarray]
# value interval and a list (one per differentiation variable) of gradient intervals;
# a gradient entry of None means "identically zero".
Dual = tuple[Interval, list[Interval | None]]


def _zero_like(value: Interval) -> Interval:
    z = np.zeros_like(np.asarray(value[0], float))
    return z, z


def _g_add(ga: list, gb: list) -> list:
    out = []
    for a, b in zip(ga, gb):
        if a is None:
            out.append(b)
        elif b is None:
            out.append(a)
        else:
            out.append(I.add(*a, *b))
    return out


def _g_neg(ga: list) -> list:
    return [None if a is None else I.neg(*a) for a in ga]


def _g_scale(ga: list, factor: Interval) -> list:
    """Each gradient entry times an interval factor."""
    return [None if a is None else I.mul(*a, *factor) for a in ga]


def _g_hull(parts: Sequence[tuple[list, np.ndarray]], template: Interval) -> list:
    """Element-wise hull of gradient lists over the active parts (mask per part)."""
    n = len(parts[0][0])
    out: list[Interval | None] = []
    for k in range(n):
        entries = [(g[k], mask) for g, mask in parts]
        if all(e is None for e, _ in entries):
            out.append(None)
            continue
        filled = [((e if e is not None else _zero_like(template)), mask) for e, mask in entries]
        out.append(I.hull(*filled))
    return out


# ---------------------------------------------------------------------- rules
# RULES[type](node, *child duals) -> Dual, for every node type but Const, Var and Saturate
# (those need the walk's context: the number of variables, the boxes, a re-evaluation).


def _add(node, a: Dual, b: Dual) -> Dual:
    return I.add(*a[0], *b[0]), _g_add(a[1], b[1])


def _sub(node, a: Dual, b: Dual) -> Dual:
    return I.sub(*a[0], *b[0]), _g_add(a[1], _g_neg(b[1]))


def _mul(node, a: Dual, b: Dual) -> Dual:
    return I.mul(*a[0], *b[0]), _g_add(_g_scale(a[1], b[0]), _g_scale(b[1], a[0]))


def _div(node, a: Dual, b: Dual) -> Dual:
    q = I.div(*a[0], *b[0])
    inv_b = I.div(1.0, 1.0, *b[0])
    # (a / b)' = a' / b - (a / b) b' / b
    return q, _g_add(_g_scale(a[1], inv_b), _g_neg(_g_scale(_g_scale(b[1], q), inv_b)))


def _neg(node, a: Dual) -> Dual:
    return I.neg(*a[0]), _g_neg(a[1])


def _square(node, a: Dual) -> Dual:
    return I.square(*a[0]), _g_scale(a[1], I.mul(2.0, 2.0, *a[0]))


def _sqrt(node, a: Dual) -> Dual:
    s = I.sqrt(*a[0])
    two_s = I.mul(2.0, 2.0, *s)
    return s, _g_scale(a[1], I.div(1.0, 1.0, *two_s))


def _abs(node, a: Dual) -> Dual:
    al, ah = np.broadcast_arrays(*a[0])
    sign_lo = np.where(al > 0, 1.0, -1.0)
    sign_hi = np.where(ah < 0, -1.0, 1.0)
    return I.fabs(*a[0]), _g_scale(a[1], (sign_lo, sign_hi))


def _sin(node, a: Dual) -> Dual:
    return I.sin(*a[0]), _g_scale(a[1], I.cos(*a[0]))


def _cos(node, a: Dual) -> Dual:
    return I.cos(*a[0]), _g_neg(_g_scale(a[1], I.sin(*a[0])))


def _atan2(node, a: Dual, b: Dual) -> Dual:
    value = I.atan2(*a[0], *b[0])
    inv = I.div(1.0, 1.0, *I.add(*I.square(*a[0]), *I.square(*b[0])))
    # d atan2(a, b) = (b da - a db) / (a^2 + b^2)
    grad = _g_add(_g_scale(_g_scale(a[1], b[0]), inv), _g_neg(_g_scale(_g_scale(b[1], a[0]), inv)))
    return value, grad


RULES: dict[type, Callable[..., Dual]] = {
    E.Add: _add, E.Sub: _sub, E.Mul: _mul, E.Div: _div, E.Neg: _neg, E.Square: _square,
    E.Sqrt: _sqrt, E.Abs: _abs, E.Sin: _sin, E.Cos: _cos, E.Atan2: _atan2,
}


def _saturate(node: E.Saturate, evaluate: Callable[[E.Expr, dict], Dual],
              memo: dict[int, Dual]) -> Dual:
    """The hull of the active branches; ``inside`` is evaluated with its argument clipped to
    [-limit, limit], the only values for which that branch is taken."""
    arg, garg = evaluate(node.arg, memo)
    clipped = (np.maximum(arg[0], -node.limit), np.minimum(arg[1], node.limit))
    inside = evaluate(node.inside, {**memo, id(node.arg): (clipped, garg)})
    above, below = evaluate(node.above, memo), evaluate(node.below, memo)
    al, ah = arg
    takes_above = ah >= node.limit
    takes_below = al <= -node.limit
    takes_inside = (al < node.limit) & (ah > -node.limit)
    value = I.saturate(node.limit, arg, inside[0], above[0], below[0])
    grad = _g_hull(
        [(inside[1], takes_inside), (above[1], takes_above), (below[1], takes_below)], value,
    )
    return value, grad


def enclose_with_gradient(
    root: E.Expr,
    boxes: Mapping[str, Interval | float],
    variables: Sequence[str],
) -> Dual:
    """Value and gradient enclosures of ``root`` over a batch of boxes.

    Args:
        root: the expression.
        boxes: variable name -> float (a point) or ``(lo, hi)`` arrays (broadcast together).
        variables: the names to differentiate with respect to (each must be in ``boxes``).

    Returns:
        ``((lo, hi), [(glo, ghi) or None per variable])``; None is a zero derivative.
    """
    index = {name: k for k, name in enumerate(variables)}
    n = len(variables)

    def var(node: E.Var) -> Dual:
        try:
            bound = boxes[node.name]
        except KeyError:
            raise KeyError(f"no box given for variable {node.name!r}") from None
        value = (
            (np.asarray(bound[0], float), np.asarray(bound[1], float))
            if isinstance(bound, tuple)
            else I.point(bound)
        )
        grad: list[Interval | None] = [None] * n
        if node.name in index:
            one = np.ones_like(value[0])
            grad[index[node.name]] = (one, one)
        return value, grad

    def evaluate(node: E.Expr, memo: dict[int, Dual]) -> Dual:
        key = id(node)
        if key in memo:
            return memo[key]
        kind = type(node)
        if kind is E.Const:
            out: Dual = (I.point(node.value), [None] * n)
        elif kind is E.Var:
            out = var(node)
        elif kind is E.Saturate:
            out = _saturate(node, evaluate, memo)
        elif kind in RULES:
            out = RULES[kind](node, *(evaluate(child, memo) for child in node.children()))
        else:
            raise TypeError(f"no interval derivative rule for {kind.__name__}")
        memo[key] = out
        return out

    return evaluate(root, {})


def mean_value_enclosure(
    root: E.Expr,
    lo: Mapping[str, np.ndarray],
    hi: Mapping[str, np.ndarray],
    fixed: Mapping[str, float] | None = None,
) -> tuple[Interval, list[Interval | None]]:
    """Enclosure of ``root`` over boxes ``[lo, hi]``: mean-value form meet natural extension.

    Args:
        root: expression; its ``Saturate`` nodes must be continuous
            (:func:`saturations_continuous`).
        lo, hi: variable name -> arrays of box bounds, one entry per box (same names).
        fixed: variables bound to a point for every box.

    Returns:
        The enclosure ``(lo, hi)`` and the gradient enclosures (for choosing split axes).
    """
    names = list(lo)
    fixed = dict(fixed or {})
    boxes = {**fixed, **{k: (lo[k], hi[k]) for k in names}}
    (vlo, vhi), grad = enclose_with_gradient(root, boxes, names)
    mid = {k: 0.5 * (lo[k] + hi[k]) for k in names}
    flo, fhi = I.enclose(root, {**fixed, **{k: (mid[k], mid[k]) for k in names}})
    mlo, mhi = flo, fhi
    for k, g in zip(names, grad):
        if g is None:
            continue
        dev = I.sub(lo[k], hi[k], mid[k], mid[k])
        mlo, mhi = I.add(mlo, mhi, *I.mul(*g, *dev))
    with np.errstate(invalid="ignore"):
        out_lo = np.maximum(vlo, np.where(np.isnan(mlo), -np.inf, mlo))
        out_hi = np.minimum(vhi, np.where(np.isnan(mhi), np.inf, mhi))
    return (out_lo, out_hi), grad


def saturations_continuous(root: E.Expr, fixed: Mapping[str, float] | None = None) -> bool:
    """Whether every Saturate node of ``root`` meets its saturated values at +-limit.

    The inside branch is evaluated with its argument set to +-limit (other variables are
    irrelevant for the controllers of this project: the inside branch depends on the
    argument only; if it depends on anything else the check is done at the given ``fixed``
    values, or fails).
    """
    for node in E.saturations(root):
        for edge, other in ((node.limit, node.above), (-node.limit, node.below)):
            memo_env = dict(fixed or {})
            try:
                inside = _evaluate_with(node.inside, node.arg, edge, memo_env)
                outside = numpy_backend.evaluate(other, memo_env)
            except KeyError:
                return False
            if not np.allclose(inside, outside, rtol=1e-12, atol=1e-12):
                return False
    return True


def _evaluate_with(root: E.Expr, arg: E.Expr, value: float, env: Mapping[str, float]) -> float:
    placeholder = "__saturation_argument__"
    swapped = E.replace_node(root, arg, E.Var(placeholder))
    return float(numpy_backend.evaluate(swapped, {**env, placeholder: value}))
