"""Where explorer finds its external tools: CBMC, kissat, CaDiCaL and Ipopt (through Pyomo).

``scripts/setup.sh`` puts them under ``<project>/.tools`` (``EXPLORER_TOOLS`` overrides the
folder, for the set-up script and for this module alike): wrappers in ``.tools/bin`` and
Pyomo's PyNumero library in ``.tools/pyomo``. Lookups try ``.tools/bin`` first, then ``PATH``,
and raise :class:`~explorer.errors.MissingToolError` naming the set-up command when a tool is
absent, so callers never show a traceback for a missing install.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path

from explorer.errors import SETUP_COMMAND, MissingToolError

PROJECT_ROOT = Path(__file__).resolve().parent.parent
"""The checkout that holds the ``explorer`` package (and ``.tools``, ``scripts``)."""


def tools_dir() -> Path:
    """The folder the set-up script installs tools into."""
    override = os.environ.get("EXPLORER_TOOLS")
    return Path(override).resolve() if override else PROJECT_ROOT / ".tools"


def find_tool(name: str) -> Path:
    """Path of an executable: ``<tools>/bin/NAME`` first, then ``PATH``.

    Raises:
        MissingToolError: neither place has it.
    """
    bin_dir = tools_dir() / "bin"
    candidate = bin_dir / name
    # is_file follows links, so a dangling link (e.g. a removed system cbmc) falls through.
    if candidate.is_file() and os.access(candidate, os.X_OK):
        return candidate
    found = shutil.which(name)
    if found:
        return Path(found)
    raise MissingToolError(name, fix=SETUP_COMMAND, detail=f"not in {bin_dir} nor on PATH")


def cbmc_path() -> Path:
    return find_tool("cbmc")


def goto_cc_path() -> Path:
    return find_tool("goto-cc")


def goto_instrument_path() -> Path:
    return find_tool("goto-instrument")


def kissat_path() -> Path:
    return find_tool("kissat")


def cadical_path() -> Path:
    return find_tool("cadical")


def pyomo_config_dir() -> Path:
    """Where the set-up script builds PyNumero (Pyomo's ``PYOMO_CONFIG_DIR``)."""
    return tools_dir() / "pyomo"


def configure_environment() -> None:
    """Point Pyomo at the project's PyNumero build unless the user chose another place.

    Pyomo reads ``PYOMO_CONFIG_DIR`` once, when it is first imported, so if it is already
    imported with its default (``~/.pyomo``) we update its cached value as well.
    """
    if "PYOMO_CONFIG_DIR" in os.environ:
        return
    config_dir = pyomo_config_dir()
    if not config_dir.is_dir():
        return
    os.environ["PYOMO_CONFIG_DIR"] = str(config_dir)
    envvar = sys.modules.get("pyomo.common.envvar")
    if envvar is not None:
        vars(envvar)["PYOMO_CONFIG_DIR"] = str(config_dir)


def ipopt_available() -> tuple[bool, str]:
    """Whether Pyomo's ``cyipopt`` solver can run, and in words why (not).

    The fix for any False is :data:`explorer.errors.SETUP_COMMAND`.

    Checks the pieces without solving: Pyomo, the cyipopt module and the PyNumero ASL library.
    ``SolverFactory('cyipopt').available()`` alone is not enough: it says True even without
    the ASL library.
    """
    configure_environment()
    try:
        import cyipopt
        import pyomo.environ  # noqa: F401  (registers the solver plugins)
        from pyomo.contrib.pynumero.asl import AmplInterface
        from pyomo.opt import SolverFactory
    except ImportError as error:
        return False, f"cannot import {error.name or error}"
    if not AmplInterface.available():
        where = os.environ.get("PYOMO_CONFIG_DIR", "~/.pyomo")
        return False, f"PyNumero ASL library not found in {where}/lib"
    if not SolverFactory("cyipopt").available(exception_flag=False):
        return False, "Pyomo's cyipopt solver is not available"
    version = ".".join(str(part) for part in cyipopt.IPOPT_VERSION)
    return (
        True,
        f"Ipopt {version} (cyipopt {cyipopt.__version__}), PyNumero {AmplInterface.libname}",
    )


@contextlib.contextmanager
def quiet_c_output() -> Iterator[None]:
    """Silence C-level prints to stdout and stderr (pybullet announces its build time at
    import, in every process that imports it)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    try:
        with open(os.devnull, "w") as devnull:
            for fd in saved:
                os.dup2(devnull.fileno(), fd)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)


def import_pybullet():
    """``pybullet``, imported without its build-time banner (printed once per process)."""
    if "pybullet" not in sys.modules:
        with quiet_c_output():
            import pybullet  # noqa: F401
    return sys.modules["pybullet"]
