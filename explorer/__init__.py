"""explorer: safe, intelligible, precise abstractions of CNN-based perception.

The pipeline: ``systems`` holds each case study's mathematics
once; ``scene`` and ``data`` render and label camera images; ``perception`` runs the CNNs;
``abstraction`` fits per-cell affine centres and proves safe radii; ``verify`` checks the
composed C code with CBMC; ``report`` and ``ui`` show the results.
"""

from explorer.errors import ExplorerError as ExplorerError

__version__ = "0.1.0"

# Pyomo finds the PyNumero library built by scripts/setup.sh inside the project.
from explorer.tools import configure_environment as _configure_environment

_configure_environment()
