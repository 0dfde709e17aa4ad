"""CPU threading set-up for torch on small, shared machines.

OpenMP's default wait policy lets idle worker threads spin; on a machine with more runnable
processes than cores (two shared cores, several jobs) every parallel region then waits for
descheduled spinners, and a training step becomes 3-10x slower (measured here: 2 threads
active 10-19 s per LaneNet batch, passive 1.5-4 s, under a load average of 9 on 2 cores).
``passive_openmp`` asks for the passive policy; it must run before torch is first imported,
so the command-line entry points call it at the top of ``main``.
"""

from __future__ import annotations

import os
import sys


def passive_openmp() -> bool:
    """Set ``OMP_WAIT_POLICY=PASSIVE`` unless the user chose a policy or torch is loaded.

    Returns whether the policy is in effect for the torch this process will load.
    """
    if "torch" in sys.modules:
        return os.environ.get("OMP_WAIT_POLICY", "").upper() == "PASSIVE"
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    return os.environ["OMP_WAIT_POLICY"].upper() == "PASSIVE"
