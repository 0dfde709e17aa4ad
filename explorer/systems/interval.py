"""Rigorous interval enclosures of expressions over batches of boxes.

The kernel functions take and return arrays of lower and upper bounds and round outward:
each result is widened past the floating-point value so that it contains the exact real
value of the operation for every real argument in the boxes. Elementary functions from
numpy are accurate to a few ulps; the enclosures widen them by ``_TRANSCENDENTAL_SLACK``
(absolute, many ulps for values of magnitude <= 2) before rounding outward.

``enclose(expr, boxes)`` walks an expression with these kernels. Unknown nodes are an error
(never a silent wrong answer).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from explorer.systems import expr as E

Interval = tuple[np.ndarray, np.ndarray]

_NEG_INF = -np.inf
_POS_INF = np.inf
_TRANSCENDENTAL_SLACK = 2.0**-48  # about 3.6e-15; numpy's sin/cos/atan err by < 4 ulp
_TWO_PI = 2.0 * np.pi


def _down(x: np.ndarray) -> np.ndarray:
    return np.nextafter(x, _NEG_INF)


def _up(x: np.ndarray) -> np.ndarray:
    return np.nextafter(x, _POS_INF)


def point(value: np.ndarray | float) -> Interval:
    v = np.asarray(value, dtype=float)
    return v, v


def add(al, ah, bl, bh) -> Interval:
    return _down(al + bl), _up(ah + bh)


def sub(al, ah, bl, bh) -> Interval:
    return _down(al - bh), _up(ah - bl)


def neg(al, ah) -> Interval:
    return -ah, -al


def mul(al, ah, bl, bh) -> Interval:
    products = np.stack(np.broadcast_arrays(al * bl, al * bh, ah * bl, ah * bh))
    return _down(products.min(axis=0)), _up(products.max(axis=0))


def div(al, ah, bl, bh) -> Interval:
    al, ah, bl, bh = np.broadcast_arrays(al, ah, bl, bh)
    spans_zero = (bl <= 0) & (bh >= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        quotients = np.stack((al / bl, al / bh, ah / bl, ah / bh))
    lo = np.where(spans_zero, _NEG_INF, _down(quotients.min(axis=0)))
    hi = np.where(spans_zero, _POS_INF, _up(quotients.max(axis=0)))
    return lo, hi


def square(al, ah) -> Interval:
    al, ah = np.broadcast_arrays(al, ah)
    lo_sq, hi_sq = al * al, ah * ah
    contains_zero = (al <= 0) & (ah >= 0)
    lo = np.where(contains_zero, 0.0, _down(np.minimum(lo_sq, hi_sq)))
    return np.maximum(lo, 0.0), _up(np.maximum(lo_sq, hi_sq))


def sqrt(al, ah) -> Interval:
    lo = np.sqrt(np.maximum(al, 0.0))
    hi = np.sqrt(np.maximum(ah, 0.0))
    # sqrt is correctly rounded (IEEE), one ulp outward suffices.
    return np.maximum(_down(lo), 0.0), _up(hi)


def fabs(al, ah) -> Interval:
    al, ah = np.broadcast_arrays(al, ah)
    lo = np.where(al >= 0, al, np.where(ah <= 0, -ah, 0.0))
    hi = np.maximum(np.abs(al), np.abs(ah))
    return lo, hi


def _contains_phase(al, ah, phase) -> np.ndarray:
    """Whether [al, ah] holds a point phase + 2 k pi (tested on a slightly wider interval)."""
    pad = 1e-12 * (1.0 + np.abs(al) + np.abs(ah))
    k = np.ceil((al - pad - phase) / _TWO_PI)
    return phase + k * _TWO_PI <= ah + pad


def _trig(al, ah, fn, phase_max, phase_min) -> Interval:
    al, ah = np.broadcast_arrays(np.asarray(al, float), np.asarray(ah, float))
    fl, fh = fn(al), fn(ah)
    lo = np.minimum(fl, fh) - _TRANSCENDENTAL_SLACK
    hi = np.maximum(fl, fh) + _TRANSCENDENTAL_SLACK
    wide = ~np.isfinite(al) | ~np.isfinite(ah) | (ah - al >= _TWO_PI)
    hi = np.where(wide | _contains_phase(al, ah, phase_max), 1.0, hi)
    lo = np.where(wide | _contains_phase(al, ah, phase_min), -1.0, lo)
    return np.maximum(lo, -1.0), np.minimum(hi, 1.0)


def sin(al, ah) -> Interval:
    return _trig(al, ah, np.sin, 0.5 * np.pi, -0.5 * np.pi)


def cos(al, ah) -> Interval:
    return _trig(al, ah, np.cos, 0.0, np.pi)


def atan2(al, ah, bl, bh) -> Interval:
    """atan2(a, b) for b > 0 (then atan(a / b), monotone in a / b); else the sound [-pi, pi]."""
    al, ah, bl, bh = np.broadcast_arrays(al, ah, bl, bh)
    corners = np.stack(
        (np.arctan2(al, bl), np.arctan2(al, bh), np.arctan2(ah, bl), np.arctan2(ah, bh))
    )
    positive_b = bl > 0
    lo = np.where(positive_b, corners.min(axis=0) - _TRANSCENDENTAL_SLACK, -np.pi)
    hi = np.where(positive_b, corners.max(axis=0) + _TRANSCENDENTAL_SLACK, np.pi)
    return _down(lo), _up(hi)


def hull(*intervals: tuple[Interval, np.ndarray]) -> Interval:
    """Hull of the intervals whose mask is True (element-wise); NaN-free if any is active."""
    lo = hi = None
    for (il, ih), active in intervals:
        il = np.where(active, il, _POS_INF)
        ih = np.where(active, ih, _NEG_INF)
        lo = il if lo is None else np.minimum(lo, il)
        hi = ih if hi is None else np.maximum(hi, ih)
    return lo, hi


def saturate(limit: float, arg: Interval, inside: Interval, above: Interval, below: Interval):
    """Enclosure of the saturated value over the branches the argument box can take."""
    al, ah = arg
    takes_above = ah >= limit
    takes_below = al <= -limit
    takes_inside = (al < limit) & (ah > -limit)
    return hull((inside, takes_inside), (above, takes_above), (below, takes_below))


def enclose(root: E.Expr, boxes: Mapping[str, Interval | float]) -> Interval:
    """Enclosure ``(lo, hi)`` of ``root`` when each variable ranges over its box.

    A variable may be bound to a float (a point) or to ``(lo, hi)`` arrays; arrays
    broadcast, so one call encloses a whole batch of boxes. The ``inside`` branch of a
    Saturate node is enclosed with its argument clipped to [-limit, limit], the only values
    for which that branch is taken.
    """

    def var(node: E.Var) -> Interval:
        try:
            bound = boxes[node.name]
        except KeyError:
            raise KeyError(f"no box given for variable {node.name!r}") from None
        if isinstance(bound, tuple):
            return np.asarray(bound[0], float), np.asarray(bound[1], float)
        return point(bound)

    unary = {
        E.Neg: neg, E.Square: square, E.Sqrt: sqrt, E.Abs: fabs, E.Sin: sin, E.Cos: cos,
    }
    binary = {E.Add: add, E.Sub: sub, E.Mul: mul, E.Div: div, E.Atan2: atan2}

    def evaluate(node: E.Expr, memo: dict[int, Interval]) -> Interval:
        key = id(node)
        if key in memo:
            return memo[key]
        kind = type(node)
        if kind is E.Const:
            out = point(node.value)
        elif kind is E.Var:
            out = var(node)
        elif kind in unary:
            out = unary[kind](*evaluate(node.a, memo))
        elif kind in binary:
            out = binary[kind](*evaluate(node.a, memo), *evaluate(node.b, memo))
        elif kind is E.Saturate:
            arg = evaluate(node.arg, memo)
            clipped = (np.maximum(arg[0], -node.limit), np.minimum(arg[1], node.limit))
            # Only the argument is overridden; the rest of the tree may be shared.
            inside = evaluate(node.inside, {**memo, id(node.arg): clipped})
            out = saturate(
                node.limit, arg, inside, evaluate(node.above, memo), evaluate(node.below, memo)
            )
        else:
            raise TypeError(f"no interval rule for {kind.__name__}")
        memo[key] = out
        return out

    lo, hi = evaluate(root, {})
    return np.broadcast_arrays(np.asarray(lo, float), np.asarray(hi, float))
