"""scripts/setup.sh: its parts that can be checked without reinstalling anything."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from explorer import tools

SETUP = tools.PROJECT_ROOT / "scripts" / "setup.sh"


def bash(script: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["bash", "-c", script],
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
        env={**os.environ, **env},
    )


def test_script_parses() -> None:
    done = bash(f"bash -n {SETUP}")
    assert done.returncode == 0, done.stderr


def test_no_mirror_host_hard_coded() -> None:
    # Mirrors come from the machine's own apt sources at run time.
    text = SETUP.read_text()
    assert "debian.org" not in text
    assert "http://" not in text and "https://" not in text


def test_mirrors_derived_from_deb822_and_one_line_sources(tmp_path: Path) -> None:
    deb822 = tmp_path / "debian.sources"
    deb822.write_text(
        "Types: deb\n"
        "URIs: http://mirror.example/debian http://second.example/debian\n"
        "Suites: bookworm bookworm-updates\n"
        "Components: main\n"
        "\n"
        "Types: deb\n"
        "URIs: http://security.example/debian-security\n"
        "Suites: bookworm-security\n"
        "Components: main\n"
    )
    one_line = tmp_path / "sources.list"
    one_line.write_text(
        "deb [arch=amd64 signed-by=/k.gpg] http://third.example/debian bookworm main\n"
        "deb-src http://src.example/debian bookworm main\n"
        "deb http://third.example/debian bookworm-updates main\n"
    )
    done = bash(f"source {SETUP} && debian_mirrors bookworm {deb822} {one_line}")
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [
        "http://mirror.example/debian",
        "http://second.example/debian",
        "http://third.example/debian",
    ]


def test_check_mode_reports_nothing_missing_after_setup() -> None:
    done = bash(f"bash {SETUP} --check")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "MISSING" not in done.stdout
    assert "venv" in done.stdout and "tiny check OK" in done.stdout


def test_check_mode_on_empty_folders_reports_and_creates_nothing(tmp_path: Path) -> None:
    venv, tools_folder = tmp_path / "venv", tmp_path / "tools"
    done = bash(f"bash {SETUP} --check", EXPLORER_VENV=str(venv), EXPLORER_TOOLS=str(tools_folder))
    assert done.returncode == 1
    assert done.stdout.count("MISSING: would") == 3, done.stdout
    assert "sudo bash scripts/setup.sh" in done.stdout
    assert not venv.exists() and not tools_folder.exists()


def test_unknown_argument_is_refused() -> None:
    done = bash(f"bash {SETUP} --frobnicate")
    assert done.returncode != 0
    assert "unknown argument" in done.stderr


@pytest.mark.cbmc
def test_cbmc_wrapper_is_relocatable() -> None:
    # The wrapper finds its root from its own location, so .tools can move with the checkout.
    wrapper = tools.cbmc_path()
    text = wrapper.read_text(errors="replace") if wrapper.stat().st_size < 10_000 else ""
    if "ld-linux" not in text:
        pytest.skip("CBMC is the system package here (Debian 13), not the private wrapper")
    assert str(tools.tools_dir()) not in text
    assert "unset LD_LIBRARY_PATH LD_PRELOAD" in text


def test_debian13_links_system_tools_into_tools_bin(tmp_path: Path) -> None:
    # On Debian 13 apt installs cbmc, kissat and cadical; the script links them into <tools>/bin.
    system_bin = tmp_path / "usr-bin"
    system_bin.mkdir()
    for name in ("cbmc", "goto-cc", "goto-instrument", "kissat", "cadical"):
        (system_bin / name).write_text("#!/bin/sh\n")
        (system_bin / name).chmod(0o755)
    tools_folder = tmp_path / "tools"
    done = bash(
        f"source {SETUP} && TOOLS={tools_folder} && PATH={system_bin}:$PATH && link_system_cbmc"
    )
    assert done.returncode == 0, done.stderr
    for name in ("cbmc", "goto-cc", "goto-instrument", "kissat", "cadical"):
        link = tools_folder / "bin" / name
        assert link.is_symlink() and link.resolve() == system_bin / name
