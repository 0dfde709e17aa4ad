"""The case studies, each defined once (``gem``, ``agbot``), their back ends, and yours.

    >>> from explorer.systems import get_system
    >>> gem = get_system("gem")
    >>> gem.step([0.0, 0.5, 0.1], [-0.5, -0.1])       # numpy
    >>> gem.c_source()                                 # C for CBMC
    >>> gem.pyomo_invariant("V1", env, "unsaturated")  # Pyomo terms of one branch
    >>> gem.enclose_invariant("V1", boxes)             # rigorous intervals

A system of your own is a function returning a ``System``. Every command's ``--system``
takes it as ``path/to/file.py:build`` or ``package.module:build``; ``register("mine",
build)`` names it in this process, and installed packages name theirs with an entry point
of the group ``explorer.systems`` (``explorer.systems._registry``).
"""

from __future__ import annotations

from explorer.systems._registry import ENTRY_POINT_GROUP as ENTRY_POINT_GROUP
from explorer.systems._registry import canonical_source as canonical_source
from explorer.systems._registry import definition_hash as definition_hash
from explorer.systems._registry import known_names as known_names
from explorer.systems._registry import load_system as load_system
from explorer.systems._registry import register as register
from explorer.systems._registry import require_scene as require_scene
from explorer.systems._registry import system_for_document as system_for_document
from explorer.systems._registry import system_record as system_record
from explorer.systems.system import PERCEPT_NAMES as PERCEPT_NAMES
from explorer.systems.system import STATE_NAMES as STATE_NAMES
from explorer.systems.system import System as System
from explorer.systems.system import SystemInputError as SystemInputError
from explorer.systems.system import TrackingError as TrackingError
from explorer.systems.system import UnsafeBound as UnsafeBound

SYSTEM_NAMES: tuple[str, ...] = ("gem", "agbot")  # the built-in case studies


def get_system(spec: str | System) -> System:
    """The system ``spec`` names: a registered name, ``module:function`` or ``FILE.py:function``."""
    return load_system(spec)
