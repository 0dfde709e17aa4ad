"""``ruff check`` passes on the whole repository (package, tests, benchmarks, scripts and the
notebooks' code cells), with the rules of pyproject.toml; and it fails on a file that breaks
one, so a passing run means something."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUFF = Path(sys.executable).with_name("ruff")


def ruff_check(*paths: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(RUFF), "check", "--no-cache", *map(str, paths)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120, check=False)


def test_ruff_check_passes():
    result = ruff_check(ROOT)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]


def test_ruff_check_fails_on_a_broken_file(tmp_path):
    broken = tmp_path / "broken.py"
    broken.write_text("import os\n\n\ndef f():\n    return undefined_name\n")
    result = ruff_check(broken)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "F401" in result.stdout and "F821" in result.stdout
