"""Paths as explorer's records write them: relative, so a record says the same on every machine.

A description that a run writes (the weights' ``SYSTEM.json``: its ``command``, the
configuration's ``source``, the data folders) names the files it used. Written absolute,
it would name one machine's folders; written relative, it reads the same wherever the
project or the run folder lies.

* ``run_relative``: relative to the current folder (the run folder) when the path lies in
  it, else unchanged: a path that still opens the same file from here, to pass on.
* ``recorded_path``: for a record only: ``run_relative``, else relative to the repository
  (e.g. ``configs/perception/gem.json``), else unchanged.
* ``recorded_command``: a command line with each absolute path word made ``run_relative``.
"""

from __future__ import annotations

import os
import shlex
from collections.abc import Iterable
from pathlib import Path

from explorer.tools import PROJECT_ROOT


def _inside(path: Path, root: Path) -> str | None:
    """``path`` relative to ``root`` (posix), or None when it lies outside."""
    try:
        return Path(os.path.realpath(path)).relative_to(os.path.realpath(root)).as_posix()
    except ValueError:
        return None


def run_relative(path: str | os.PathLike[str]) -> Path:
    """``path`` relative to the current folder when it lies inside it, else as given."""
    path = Path(path)
    if not path.is_absolute():
        return path
    inside = _inside(path, Path.cwd())
    return Path(inside) if inside is not None else path


def recorded_path(path: str | os.PathLike[str]) -> str:
    """``path`` as a record writes it: relative to the current folder, else to the
    repository, else as given (a folder of the user's outside both)."""
    path = Path(path)
    if not path.is_absolute():
        return path.as_posix()
    for root in (Path.cwd(), PROJECT_ROOT):
        inside = _inside(path, root)
        if inside is not None:
            return inside
    return str(path)


def _recorded_word(word: str) -> str:
    option, equals, value = word.partition("=")
    if equals and option.startswith("-") and os.path.isabs(value):
        return f"{option}={run_relative(value).as_posix()}"
    return run_relative(word).as_posix() if os.path.isabs(word) else word


def recorded_command(words: Iterable[str]) -> str:
    """The shell words joined (quoted where needed), absolute paths made ``run_relative``:
    the command reruns the same from the same run folder."""
    return " ".join(shlex.quote(_recorded_word(w)) for w in words)
