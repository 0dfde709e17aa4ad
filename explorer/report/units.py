"""Numbers for people: the one place that says how a length, an angle, a share or a radius
is written in the notebook, the panel, the viewer and the report.

Lengths in metres, angles in degrees (the systems work in radians; only text converts),
shares in percent, radii as the norm's plain number with what "none" and "inf" mean.

    >>> metres(0.12345), degrees(0.1), percent(0.553)
    ('+0.123 m', '+5.73 deg', '55.3 %')
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

NO_BALL = "none (no safe ball)"
EVERY_PERCEPT_SAFE = "inf (every percept is safe)"


def metres(value: float, digits: int = 3, sign: bool = True) -> str:
    return f"{value:{'+' if sign else ''}.{digits}f} m"


def degrees(radians: float, digits: int = 2, sign: bool = True) -> str:
    return f"{math.degrees(radians):{'+' if sign else ''}.{digits}f} deg"


def percent(share: float | None, digits: int = 1) -> str:
    """A share in [0, 1] as "55.3 %"; None or NaN as "n/a"."""
    if share is None or (isinstance(share, float) and math.isnan(share)):
        return "n/a"
    return f"{100 * share:.{digits}f} %"


def interval(low: float, high: float, unit: str) -> str:
    """``[low, high]`` in metres (``unit="m"``) or, given in radians, in degrees (``"deg"``)."""
    if unit == "deg":
        return f"[{math.degrees(low):+.2f}, {math.degrees(high):+.2f}] deg"
    return f"[{low:+.3f}, {high:+.3f}] {unit}"


def radius(value: float | None, rigorous: bool = True) -> str:
    """A ball radius: "none (no safe ball)", "inf (...)", or 4 significant digits; a radius
    without a rigorous certificate says so ("0.1234, not rigorous")."""
    if value is None:
        return NO_BALL
    text = EVERY_PERCEPT_SAFE if math.isinf(value) else f"{value:.4g}"
    return text if rigorous else f"{text}, not rigorous"


def number(value: Any) -> str:
    """Any value of a record (float, list, mapping) with floats at 4 significant digits."""
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(number(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return ", ".join(f"{k} {number(v)}" for k, v in value.items())
    return str(value)


def percept_error(mean_abs: Any) -> str:
    """The mean absolute percept error (d in m, psi in rad) as "d 0.123 m, psi 1.23 deg"."""
    d, psi = (float(v) for v in mean_abs)
    return f"d {metres(d, sign=False)}, psi {degrees(psi, sign=False)}"


def mean_percept_error(errors: Any) -> str:
    """The mean |z - z*| of percept errors (n, 2) (d in m, psi in rad) over the percepts
    that found a lane, and how many did not: "d 0.123 m, psi 1.23 deg (2 of 800 percepts
    found no lane)"."""
    import numpy as np

    errors = np.abs(np.asarray(errors, float).reshape(-1, 2))
    found = np.isfinite(errors).all(axis=1)
    if not found.any():
        return f"none: no percept of {len(errors)} found a lane"
    text = percept_error(errors[found].mean(axis=0))
    missing = int((~found).sum())
    return text + (f" ({missing} of {len(errors)} percepts found no lane)" if missing else "")
