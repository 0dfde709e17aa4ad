"""The case studies, each defined once (``gem``, ``agbot``), and their back ends.

    >>> from explorer.systems import get_system
    >>> gem = get_system("gem")
    >>> gem.step([0.0, 0.5, 0.1], [-0.5, -0.1])       # numpy
    >>> gem.c_source()                                 # C for CBMC
    >>> gem.pyomo_invariant("V1", env, "unsaturated")  # Pyomo terms of one branch
    >>> gem.enclose_invariant("V1", boxes)             # rigorous intervals

Adding a system means adding one module with a ``build() -> System`` and one line in
``_BUILDERS``.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

from explorer.errors import ExplorerError
from explorer.systems import agbot, gem
from explorer.systems.system import PERCEPT_NAMES as PERCEPT_NAMES
from explorer.systems.system import STATE_NAMES as STATE_NAMES
from explorer.systems.system import System as System
from explorer.systems.system import SystemInputError as SystemInputError
from explorer.systems.system import TrackingError as TrackingError
from explorer.systems.system import UnsafeBound as UnsafeBound

_BUILDERS: dict[str, Callable[[], System]] = {"gem": gem.build, "agbot": agbot.build}
SYSTEM_NAMES: tuple[str, ...] = tuple(_BUILDERS)


@cache
def get_system(name: str) -> System:
    """The system called ``name`` ("gem" or "agbot")."""
    try:
        builder = _BUILDERS[str(name).strip().lower()]
    except KeyError:
        raise ExplorerError(
            f"unknown system {name!r}; known systems: {', '.join(SYSTEM_NAMES)}"
        ) from None
    return builder()
