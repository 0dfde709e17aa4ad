"""The documentation site builds with ``mkdocs build --strict`` (a broken link, a missing
anchor or a page left out of the navigation fails), its generated reference pages match the
code, and the README's links into docs/ lead to pages that exist."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _generator():
    spec = importlib.util.spec_from_file_location("gen_reference",
                                                  ROOT / "scripts" / "gen_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_site_builds_strict(tmp_path):
    site = tmp_path / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1",
           "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet",
         "--config-file", str(ROOT / "mkdocs.yml"), "--site-dir", str(site)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    cli = (site / "reference" / "cli" / "index.html").read_text(encoding="utf-8")
    assert 'id="explorer-verify"' in cli
    api = (site / "reference" / "api" / "systems" / "index.html").read_text(encoding="utf-8")
    assert "get_system" in api and "register" in api  # mkdocstrings rendered the docstrings
    home = (site / "index.html").read_text(encoding="utf-8")
    assert "contact_sheet.png" in home and (site / "contact_sheet.png").is_file()


def test_the_generated_reference_pages_match_the_code():
    generator = _generator()
    assert generator.stale_pages() == [], "run: .venv/bin/python scripts/gen_reference.py"


def test_the_cli_page_has_every_command_and_the_scale_page_every_scale():
    from explorer.cli import COMMANDS
    from explorer.pipeline.scales import SCALE_NAMES
    from explorer.systems import SYSTEM_NAMES

    generator = _generator()
    cli = generator.render_cli()
    assert [line[len("## explorer "):] for line in cli.splitlines()
            if line.startswith("## explorer ")] == list(COMMANDS)
    assert "usage: explorer verify" in cli
    assert max(len(line) for line in cli.splitlines() if not line.startswith("|")) <= 200
    scales = generator.render_scales()
    for name in SYSTEM_NAMES:
        assert f"\n## {name}: " in scales
    header = next(line for line in scales.splitlines() if line.startswith("| | `"))
    assert header == "| | " + " | ".join(f"`{s}`" for s in SCALE_NAMES) + " |"


def test_the_readme_links_lead_to_pages_that_exist():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    targets = re.findall(r"\]\((docs/[^)#\s]+)", text)
    assert targets, "the README links into docs/"
    missing = [t for t in targets if not (ROOT / t).is_file()]
    assert missing == []
