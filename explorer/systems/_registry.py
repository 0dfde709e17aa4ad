"""Where systems come from: the built-ins, ``register``, entry points, modules and files.

A *system spec* is one of

* a registered name: the built-ins (``gem``, ``agbot``), names given to ``register`` in
  this process, and the entry points of the group ``explorer.systems`` of installed
  packages (``[project.entry-points."explorer.systems"] mine = "pkg.mod:build"``);
* ``package.module:function``, imported;
* ``path/to/file.py:function``, loaded from the file (relative paths from the working
  directory; recorded as absolute paths).

The function takes no arguments and returns an ``explorer.systems.System``. A loaded
system remembers its spec (``System.source``), so what it produced (samples manifests,
abstraction.json) records how to load it again: ``system_record`` gives
``{"name", "source", "hash"}``, where ``hash`` is a digest of the definition (generated C
of every expression, constants, domain, unsafe set, tracking errors...), and
``system_for_document`` loads a recorded system back and refuses one whose definition
changed since.
"""

from __future__ import annotations

import copy
import hashlib
import importlib
import importlib.metadata
import importlib.util
import json
import re
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from explorer.errors import ExplorerError
from explorer.systems import agbot, gem
from explorer.systems.system import System

ENTRY_POINT_GROUP = "explorer.systems"
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_-]*$")

_BUILTIN: dict[str, Callable[[], System]] = {"gem": gem.build, "agbot": agbot.build}
# name -> build of ``register``: a registry, not a cache (an evicted entry would be a
# registration forgotten); it holds what the process registered
_REGISTERED: dict[str, Callable[[], System]] = {}
# canonical spec -> (content key, System). A file's content key is its bytes' digest: an
# edited file is loaded again and its entry replaced, never served stale; a name's and a
# module's key is "" (Python imports a module once per process). One entry per spec the
# process named, so those specs bound it
_CACHE: dict[str, tuple[str, System]] = {}
# name -> {source: System} of systems loaded from modules or files in this process, so
# later lookups by the name alone (``get_system(doc["system"])``) find them when only one
# source of that name was loaded; a reloaded source replaces its entry
_LOADED_BY_NAME: dict[str, dict[str, System]] = {}


def register(name: str, build: Callable[[], System]) -> None:
    """Make ``build`` (no arguments, returns a System) available as ``name`` in this process.

    Worker processes (``--jobs`` > 1) start afresh and do not see it: for those, give the
    system as ``FILE.py:function`` or ``package.module:function``, or as an entry point.
    """
    key = _check_name(name)
    if key in _BUILTIN:
        raise ExplorerError(f"cannot register {name!r}: a built-in system has that name")
    if not callable(build):
        raise ExplorerError(f"register({name!r}, ...): build must be a function, "
                            f"got {type(build).__name__}")
    _REGISTERED[key] = build
    _LOADED_BY_NAME.pop(key, None)
    _CACHE.pop(key, None)


def known_names() -> tuple[str, ...]:
    """Names usable as ``--system NAME``: built-ins, registered ones, entry points."""
    return tuple(dict.fromkeys([*_BUILTIN, *_REGISTERED, *_entry_points(), *_LOADED_BY_NAME]))


def canonical_source(spec: str) -> str:
    """The spec as recorded: names lower case, file paths absolute."""
    text = str(spec).strip()
    if not text:
        raise ExplorerError("empty system: give a name, package.module:function or "
                            "FILE.py:function")
    target, sep, function = text.rpartition(":")
    if not sep or not target:
        return text.lower()
    if not function.isidentifier():
        raise ExplorerError(f"--system {text}: {function!r} is not a function name")
    if _is_file(target):
        return f"{Path(target).expanduser().resolve()}:{function}"
    return f"{target}:{function}"


def load_system(spec: str | System) -> System:
    """The System that ``spec`` names (see the module docstring); a System is returned as is."""
    if isinstance(spec, System):
        return spec
    source = canonical_source(spec)
    target, sep, function = source.rpartition(":")
    if not sep or not target:
        return _by_name(source, str(spec))
    if _is_file(target):
        path = Path(target)
        if not path.is_file():
            raise ExplorerError(f"--system {spec}: no such file {path}")
        content = hashlib.sha256(path.read_bytes()).hexdigest()
    else:
        content = ""
    cached = _CACHE.get(source)
    if cached is not None and cached[0] == content:
        return cached[1]
    build = _file_function(path, function, spec) if _is_file(target) \
        else _module_function(target, function, spec)
    system = _built(build, source, str(spec))
    _remember_name(system, build)
    _CACHE[source] = (content, system)
    return system


def definition_hash(system: System) -> str:
    """A digest of everything that defines ``system`` (never of where it was loaded from)."""
    definition = {
        "c": system.c_source(prefix="system"),
        "describe": system.describe(),
        "x_range": list(system.x_range),
        "default_invariant": system.default_invariant,
        "control": system.control_name,
        "scene": system.scene,
        "perception": system.perception,
        "test_sets": dict(system.test_sets),
    }
    text = json.dumps(definition, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def system_record(system: System) -> dict[str, str]:
    """How to load ``system`` again: ``{"name", "source", "hash"}``."""
    return {"name": system.name, "source": system.source or system.name,
            "hash": definition_hash(system)}


def system_for_document(doc: Mapping[str, Any], spec: str | None = None,
                        what: str = "the abstraction") -> System:
    """The system an abstraction document (or a samples manifest) was made with.

    ``doc["system_record"]`` (name, source, hash) says where to load it from; documents
    written before it existed name a built-in system in ``doc["system"]``. ``spec`` (a
    ``--system`` option) overrides the recorded source, e.g. after the file moved. The
    loaded definition must hash as recorded: a changed system is an error naming both.
    """
    record = doc.get("system_record")
    named = doc.get("system")
    if isinstance(named, Mapping):
        named = named.get("name")
    if not isinstance(record, Mapping):
        if spec is None and named is None:
            raise ExplorerError(f"{what}: no system recorded; pass --system NAME, "
                                "package.module:function or FILE.py:function")
        system = load_system(spec if spec is not None else str(named))
        if named is not None and spec is not None and system.name != str(named).lower():
            raise ExplorerError(f"system {spec} is {system.name!r}, not {named!r}, the "
                                f"system of {what}")
        return system
    system = load_system(spec if spec is not None else str(record.get("source")))
    if spec is not None and system.name != record.get("name"):
        raise ExplorerError(f"system {spec} is {system.name!r}, not "
                            f"{record.get('name')!r}, the system of {what}")
    recorded = record.get("hash")
    if recorded is not None:
        actual = definition_hash(system)
        if actual != recorded:
            raise ExplorerError(
                f"the definition of system {record.get('name')!r} "
                f"({spec or record.get('source')}) changed since {what} was made: "
                f"its hash is now {actual[:16]}, {what} records {str(recorded)[:16]}; "
                "recompute it, or restore the definition"
            )
    return system


def require_scene(system: System, command: str) -> str:
    """The scene name of ``system``, or a clear error that ``command`` needs one."""
    if system.scene is None:
        raise ExplorerError(
            f"system {system.name!r} has no scene, and {command} renders camera images: "
            "give its System a scene (scenes/<name>.json), or bring samples with "
            "`explorer import`"
        )
    return system.scene


# ---------------------------------------------------------------------- internals
def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise ExplorerError(f"bad system name {name!r}: letters, digits, '_' or '-', "
                            "starting with a letter")
    return name.lower()


def _is_file(target: str) -> bool:
    return target.endswith(".py") or "/" in target or "\\" in target


def _entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    return {ep.name.lower(): ep for ep in importlib.metadata.entry_points(
        group=ENTRY_POINT_GROUP)}


def _by_name(name: str, spec: str) -> System:
    if name in _CACHE:
        return _CACHE[name][1]
    build = _BUILTIN.get(name) or _REGISTERED.get(name)
    if build is None:
        point = _entry_points().get(name)
        if point is not None:
            try:
                build = point.load()
            except Exception as error:  # noqa: BLE001 - a third-party package's failure
                raise ExplorerError(f"--system {spec}: entry point {point.value} failed to "
                                    f"load: {type(error).__name__}: {error}") from None
    if build is None:
        loaded = _LOADED_BY_NAME.get(name, {})
        if len(loaded) == 1:
            return next(iter(loaded.values()))
        if loaded:
            raise ExplorerError(f"system name {name!r} is ambiguous here: loaded from "
                                f"{' and '.join(sorted(loaded))}; give its source")
        raise ExplorerError(f"unknown system {spec!r}; known systems: "
                            f"{', '.join(known_names())} (or give package.module:function "
                            "or FILE.py:function)")
    system = _built(build, name, spec)
    _CACHE[name] = ("", system)
    return system


def _module_function(module_name: str, function: str, spec: str) -> Callable[[], System]:
    try:
        module = importlib.import_module(module_name)
    except Exception as error:  # noqa: BLE001 - the user's module: report, never a traceback
        raise ExplorerError(f"--system {spec}: module {module_name} failed to import: "
                            f"{type(error).__name__}: {error}") from None
    return _function(module, function, spec)


def _file_function(path: Path, function: str, spec: str) -> Callable[[], System]:
    # a module name of its own per file, so two files called system.py do not collide
    name = "explorer_user_system_" + hashlib.sha256(str(path).encode()).hexdigest()[:12]
    loader_spec = importlib.util.spec_from_file_location(name, path)
    if loader_spec is None or loader_spec.loader is None:
        raise ExplorerError(f"--system {spec}: {path} is not a Python file")
    module = importlib.util.module_from_spec(loader_spec)
    sys.modules[name] = module  # dataclasses and pickling look their module up here
    try:
        loader_spec.loader.exec_module(module)
    except Exception as error:  # noqa: BLE001 - the user's file: report, never a traceback
        sys.modules.pop(name, None)
        where = ""
        if isinstance(error, SyntaxError) and error.lineno:
            where = f" (line {error.lineno})"
        raise ExplorerError(f"--system {spec}: {path} failed to import{where}: "
                            f"{type(error).__name__}: {error}") from None
    return _function(module, function, spec)


def _function(module: Any, function: str, spec: str) -> Callable[[], System]:
    build = getattr(module, function, None)
    if build is None:
        where = getattr(module, "__file__", None) or module.__name__
        raise ExplorerError(f"--system {spec}: {where} has no function {function!r}")
    if not callable(build):
        raise ExplorerError(f"--system {spec}: {function!r} is a {type(build).__name__}, "
                            "not a function")
    return build


def _built(build: Callable[[], System], source: str, spec: str) -> System:
    try:
        system = build()
    except ExplorerError as error:
        raise ExplorerError(f"--system {spec}: {error}") from None
    except Exception as error:  # noqa: BLE001 - the user's definition: report it in one line
        raise ExplorerError(f"--system {spec}: building the system failed: "
                            f"{type(error).__name__}: {error}") from None
    if not isinstance(system, System):
        raise ExplorerError(f"--system {spec}: the function returned "
                            f"{type(system).__name__}, not an explorer.systems.System")
    if system.source not in (None, source):  # a System built once and shared: copy it
        system = copy.copy(system)
    system.source = source
    return system


def _remember_name(system: System, build: Callable[[], System]) -> None:
    name = system.name.lower()
    same = _BUILTIN.get(name, _REGISTERED.get(name))
    if same is build:  # e.g. explorer.systems.gem:build
        return
    if same is not None:
        raise ExplorerError(f"system from {system.source} is named {system.name!r}, like a "
                            "registered system: give it a name of its own")
    _LOADED_BY_NAME.setdefault(name, {})[system.source or name] = system
