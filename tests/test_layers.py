"""The layer contracts of pyproject.toml hold (``lint-imports``), they cover every private
module, and they catch an import against the data flow."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def lint_imports(root: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` on the package under ``root`` (not an installed copy)."""
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run([str(LINT_IMPORTS), "--config", str(root / "pyproject.toml"),
                           "--no-cache"], cwd=root, env=env, capture_output=True, text=True,
                          timeout=300, check=False)


def contracts() -> list[dict]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return config["tool"]["importlinter"]["contracts"]


def test_lint_imports_passes():
    result = lint_imports(ROOT)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]
    assert "0 broken" in result.stdout


def test_every_private_module_is_protected():
    """Each ``package/_module.py`` is in a protected contract that admits only its package."""
    private = {}
    for path in (ROOT / "explorer").rglob("_*.py"):
        if path.name in ("__init__.py", "__main__.py"):
            continue
        parts = path.relative_to(ROOT).with_suffix("").parts
        private[".".join(parts)] = ".".join(parts[:-1])
    protected = {}
    for contract in contracts():
        if contract["type"] == "protected":
            for module in contract["protected_modules"]:
                protected[module] = contract["allowed_importers"]
    assert private, "the package has private modules"
    assert set(protected) == set(private)
    for module, package in private.items():
        assert protected[module] == [package], module


def test_an_import_against_the_data_flow_breaks_the_contract(tmp_path):
    """The contract is not vacuous: systems (the bottom layer) importing ui breaks it, and so
    does a private module imported from another package."""
    copy = tmp_path / "repo"
    shutil.copytree(ROOT / "explorer", copy / "explorer",
                    ignore=shutil.ignore_patterns("*.pt", "__pycache__", "weights"))
    shutil.copy(ROOT / "pyproject.toml", copy / "pyproject.toml")
    expr = copy / "explorer" / "systems" / "expr.py"
    expr.write_text(expr.read_text() + "\nimport explorer.ui.widgets  # noqa\n")
    simulate = copy / "explorer" / "simulate.py"
    simulate.write_text(simulate.read_text() + "\nimport explorer.scene._road  # noqa\n")
    result = lint_imports(copy)
    assert result.returncode != 0
    assert "explorer.systems.expr -> explorer.ui.widgets" in result.stdout
    assert "explorer.simulate -> explorer.scene._road" in result.stdout
