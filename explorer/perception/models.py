"""Perception models behind one interface: the shipped CNNs, ONNX, TorchScript, Python.

    >>> from explorer.perception.models import load_model
    >>> model = load_model("gem")                            # the shipped LaneNet-style CNN
    >>> model = load_model("gem", "my/lanes.onnx")           # + my/lanes.json (its input)
    >>> model = load_model("gem", "my/lanes.pt")             # TorchScript (never a pickle)
    >>> model = load_model("gem", "my/adapter.py:make")      # or "package.module:make"
    >>> z, flags = model.perceive(images)    # (N, H, W, 3) uint8 -> (N, 2) [d, psi], (N,)
    >>> model.record                         # kind, source, sha256, input: what made z

SPEC (``--model`` on the commands):

* a registry name: ``lanenet`` (gem) or ``resnet`` (agbot), the shipped CNNs (``--weights``
  swaps their state_dict); no SPEC: the system's default (``DEFAULT_MODEL``);
* ``PATH.onnx`` (ONNX Runtime, CPU) or ``PATH.pt`` / ``.pth`` / ``.ts`` (TorchScript), with a
  description (``MODEL_SCHEMA``: input size, first row, normalisation, layout, and whether
  the output is ``percepts`` (N, 2) or ``lane_logits`` (N, 1, h, w) for the lane geometry)
  in ``PATH.json`` beside it or given as ``--model-config FILE|JSON``;
* ``FILE.py:NAME`` or ``package.module:NAME``: ``NAME()`` (or ``NAME(system=...)``) returns
  a callable from camera images (N, H, W, 3) uint8 RGB to percepts (N, 2) float, or to
  ``(percepts, flags)``; a NaN row is "no percept" (flag 1 unless the flags say otherwise).

The conventions (d, psi signs and units, NaN) are in docs/perception_adapters.md.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import json
import sys
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from explorer.errors import ExplorerError
from explorer.perception.infer import file_sha256
from explorer.perception.network import one_line

MODEL_SCHEMA = "explorer.model/1"
# The shipped models: registry name -> the shipped weights it loads (explorer/weights/
# NAME.pt and .json). A system names its default by those weights (System.perception).
REGISTRY = {"lanenet": "gem", "resnet": "agbot"}
DEFAULT_MODEL = {weights: name for name, weights in REGISTRY.items()}
ONNX_SUFFIXES = (".onnx",)
TORCHSCRIPT_SUFFIXES = (".pt", ".pth", ".ts")
FLAG_REASONS = {0: "ok", 1: "no lane or row found (no percept)", 2: "perception error"}


@dataclass(frozen=True)
class ModelSource:
    """Where a model comes from, resolved but not loaded (cheap: hashes files only)."""

    kind: str  # "shipped", "onnx", "torchscript", "python"
    system: str  # the system's spec (a name, or where to load it: workers load it again)
    spec: str  # the SPEC as given (registry name, path, or module:function)
    path: Path | None  # the file whose sha256 identifies the model
    config: dict[str, Any] | None = None  # description of an ONNX / TorchScript model
    weights: str | None = None  # the shipped kind's state_dict folder or file

    def record(self) -> dict[str, Any]:
        """What the samples manifest and abstraction.json record (and cache keys hash)."""
        out: dict[str, Any] = {"kind": self.kind, "source": self.spec,
                               "sha256": file_sha256(self.path) if self.path else None}
        if self.kind == "shipped":
            from explorer.perception.infer import read_meta, weights_paths

            _, js = weights_paths(shipped_weights(self.system), self.weights)
            meta = read_meta(js)
            out["sha256"] = meta.get("sha256") or out["sha256"]
            out["source"] = self.spec if self.weights is None else str(self.weights)
            out["architecture"] = meta.get("model")
            out["input"] = meta.get("input")
        elif self.config is not None:
            out["input"] = self.config["input"]
            out["output"] = self.config.get("output")
            out["config_sha256"] = hashlib.sha256(
                json.dumps(self.config, sort_keys=True).encode()).hexdigest()
        else:
            out["input"] = None  # a Python adapter takes the scene camera's images
        return out

    def content_key(self) -> dict[str, Any]:
        """What identifies the model by content, for cache keys: its ``record`` without the
        file's path (the same bytes elsewhere are the same model), with the function name
        of a Python adapter (one file can hold several), and the sha256 of the file that is
        loaded (a shipped-kind record quotes the one its weights' JSON states)."""
        key = {k: v for k, v in self.record().items() if k != "source"}
        if self.kind == "python":
            key["function"] = self.spec.rpartition(":")[2]
        if self.kind == "shipped":
            key["file_sha256"] = file_sha256(self.path)
            if self.weights is None:
                key["source"] = self.spec  # a registry name, not a path
        return key


class PerceptionModel:
    """A loaded model: ``perceive(images) -> (z (N, 2), flags (N,))`` and its record."""

    def __init__(self, source: ModelSource, perceive: Callable[..., Any],
                 image_shape: tuple[int, int, int] | None, pipeline: Any = None,
                 flag_reasons: dict[int, str] | None = None) -> None:
        self.source = source
        self.record = source.record()
        self.image_shape = image_shape  # (H, W, 3) it takes; None: any
        self.pipeline = pipeline  # the LanePipeline / CropPipeline behind it, if any
        self.flag_reasons = {**FLAG_REASONS, **(flag_reasons or {})}
        self._perceive = perceive

    @property
    def name(self) -> str:
        return f"{self.source.kind} model {self.source.spec}"

    def perceive(self, images: Any, batch_size: int = 32) -> tuple[np.ndarray, np.ndarray]:
        """Percepts ``(N, 2)`` float64 [d, psi] (NaN where flagged) and flags ``(N,)``."""
        try:
            out = self._perceive(images, batch_size)
        except ExplorerError as error:
            raise ExplorerError(f"{self.name}: {error}") from None
        except Exception as error:  # noqa: BLE001 - the user's code: one line, not a traceback
            raise ExplorerError(
                f"{self.name} raised {type(error).__name__}: {one_line(error)}"
            ) from None
        return as_percepts(out, _count(images), self.name)


def as_percepts(out: Any, n: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    """A model's output (z, or (z, flags)) as checked ``(z float64 (n, 2), flags int32 (n,))``.

    NaN rows without a flag get flag 1 (no percept); flagged rows become NaN.
    """
    flags = None
    if isinstance(out, tuple) and len(out) == 2:
        out, flags = out
    try:
        z = np.asarray(out)
    except Exception:  # noqa: BLE001
        z = np.asarray(None)
    if z.dtype == object or z.ndim == 0:
        raise ExplorerError(f"{name} returned {type(out).__name__}; percepts are a float "
                            "array (N, 2) (d in m, psi in rad)")
    if z.shape != (n, 2):
        raise ExplorerError(f"{name} returned shape {z.shape} for {n} images; percepts are "
                            f"({n}, 2): (d, psi)")
    if not np.issubdtype(z.dtype, np.floating):
        raise ExplorerError(f"{name} returned {z.dtype} percepts; percepts are float "
                            "(d in m, psi in rad), NaN for no percept")
    z = z.astype(np.float64)
    if flags is None:
        flags = np.zeros(n, dtype=np.int32)
    else:
        flags = np.asarray(flags)
        if flags.shape != (n,) or not np.issubdtype(flags.dtype, np.integer):
            raise ExplorerError(f"{name} returned flags {flags.dtype} {flags.shape}; flags are "
                                f"({n},) integers (0: ok)")
        flags = flags.astype(np.int32)
    missing = ~np.isfinite(z).all(axis=1)
    flags = np.where(missing & (flags == 0), 1, flags).astype(np.int32)
    z[flags != 0] = np.nan
    return z, flags


# ---------------------------------------------------------------------- resolving SPEC
def shipped_weights(system: str) -> str | None:
    """The shipped weights ``system`` (a spec) perceives with by default: its
    ``System.perception``, when that names weights of a shipped model; else None."""
    from explorer.systems import get_system

    perception = get_system(system).perception
    return perception if perception in DEFAULT_MODEL else None


def resolve(system: str, spec: str | None = None, *, weights: str | Path | None = None,
            config: str | Path | dict[str, Any] | None = None) -> ModelSource:
    """The model ``spec`` names for ``system`` (a ``--system`` spec; see the module
    docstring), checked; no ``spec``: the shipped model of the system's
    ``System.perception``."""
    from explorer.systems import get_system

    system = str(system).strip()
    definition = get_system(system)
    own = shipped_weights(system)
    text = DEFAULT_MODEL.get(own) if spec is None else str(spec).strip()
    if text is None:
        raise ExplorerError(f"{definition.name!r} has no shipped perception model: pass "
                            "your own with --model PATH.onnx|PATH.pt|FILE.py:NAME")
    if weights is not None and text not in REGISTRY:
        raise ExplorerError("--weights replaces the shipped CNN's state_dict; it does not go "
                            f"with --model {text}")
    if config is not None and not text.lower().endswith(ONNX_SUFFIXES + TORCHSCRIPT_SUFFIXES):
        raise ExplorerError("--model-config describes an ONNX or TorchScript model, not "
                            f"{text}")
    if text in REGISTRY:
        if REGISTRY[text] != own:
            default = DEFAULT_MODEL.get(own) or "none"
            raise ExplorerError(f"--model {text} is {REGISTRY[text]}'s shipped CNN, not "
                                f"{definition.name}'s (its default is {default})")
        from explorer.perception.infer import weights_paths

        pt, _ = weights_paths(own, weights)
        return ModelSource("shipped", system, text, pt, weights=None if weights is None
                           else str(Path(weights).resolve()))
    lower = text.lower()
    if lower.endswith(ONNX_SUFFIXES + TORCHSCRIPT_SUFFIXES):
        path = Path(text).expanduser().resolve()
        if not path.is_file():
            raise ExplorerError(f"--model {text}: no such file")
        kind = "onnx" if lower.endswith(ONNX_SUFFIXES) else "torchscript"
        if kind == "torchscript":
            check_torchscript_file(path)
        described = read_model_config(path, config, definition.name)
        return ModelSource(kind, system, str(path), path, config=described)
    if ":" in text:
        module, _, name = text.rpartition(":")
        if module.endswith(".py"):
            path = Path(module).expanduser().resolve()
            if not path.is_file():
                raise ExplorerError(f"--model {text}: no such file {module}")
            return ModelSource("python", system, f"{path}:{name}", path)
        if module and name.isidentifier():
            found = importlib.util.find_spec(module) if _importable(module) else None
            if found is None or not found.origin:
                raise ExplorerError(f"--model {text}: no module {module!r} on the Python path")
            return ModelSource("python", system, text, Path(found.origin))
    raise ExplorerError(
        f"--model {text!r}: expected a shipped model ({', '.join(REGISTRY)}), PATH.onnx, "
        "PATH.pt (TorchScript), FILE.py:NAME or package.module:NAME"
    )


def _importable(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def check_torchscript_file(path: Path) -> None:
    """Refuse anything but a TorchScript archive, before torch reads a byte of it."""
    head = path.read_bytes()[:4]
    if head[:1] == b"\x80":
        raise ExplorerError(f"{path} is a Python pickle, not TorchScript; explorer never loads "
                            "pickles: save the model with torch.jit.script(model).save(path) "
                            "or export it to ONNX")
    if head != b"PK\x03\x04":
        raise ExplorerError(f"{path} is not a TorchScript archive (torch.jit.save writes a zip)")
    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
    if not any("/code/" in n for n in names) or not any(n.endswith("constants.pkl")
                                                        for n in names):
        raise ExplorerError(f"{path} is a torch.save pickle (a state_dict or a pickled module), "
                            "not TorchScript; explorer never loads pickles: save it with "
                            "torch.jit.script(model).save(path), or give a state_dict of the "
                            "shipped CNN with --weights")


def read_model_config(path: Path, config: str | Path | dict[str, Any] | None,
                      system: str) -> dict[str, Any]:
    """The description of an ONNX / TorchScript model: ``config`` (a file, JSON text or a
    dict), else ``PATH.json`` beside the model."""
    from explorer.perception.infer import HEADS
    from explorer.perception.network import InputSpec

    if isinstance(config, dict):
        where, data = "--model-config", config
    else:
        text = None if config is None else str(config).strip()
        if text is not None and text.startswith("{"):
            where, raw = "--model-config", text
        else:
            file = Path(text) if text is not None else path.with_suffix(".json")
            where = str(file)
            if not file.is_file():
                raise ExplorerError(
                    f"{path.name} needs a description of its input: write {file} "
                    f'({{"schema": "{MODEL_SCHEMA}", "input": {{"width": W, "height": H}}, '
                    f'"output": "percepts"}}) or pass --model-config'
                )
            raw = file.read_text(encoding="utf-8")
        try:
            data = json.loads(raw)
        except json.JSONDecodeError as error:
            raise ExplorerError(f"{where}: not valid JSON ({error})") from None
    if not isinstance(data, dict) or data.get("schema") != MODEL_SCHEMA:
        raise ExplorerError(f'{where}: expected an object with "schema": "{MODEL_SCHEMA}"')
    known = {"schema", "system", "input", "output", "targets", "geometry", "camera", "notes"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ExplorerError(f"{where}: unknown keys {unknown}; known: {sorted(known)}")
    if data.get("system") not in (None, system):
        raise ExplorerError(f"{where} describes a model of {data['system']!r}, not {system!r}")
    output = data.get("output", "percepts")
    if output not in HEADS:
        raise ExplorerError(f"{where}: output {output!r}; choose {' or '.join(HEADS)}")
    targets = data.get("targets")
    if targets is not None and not (
        isinstance(targets, dict) and {"mean", "scale"} <= set(targets) <= {"mean", "scale",
                                                                           "names"}
        and all(len(np.atleast_1d(targets[k])) == 2 for k in ("mean", "scale"))
    ):
        raise ExplorerError(f'{where}: "targets" is {{"mean": [d, psi], "scale": [d, psi]}} '
                            "(percepts = output * scale + mean)")
    spec = InputSpec.from_json(data.get("input"), where)
    return {**data, "output": output, "input": spec.to_json()}


# ---------------------------------------------------------------------- loading
def load_model(system: str, spec: str | None = None, *, weights: str | Path | None = None,
               config: str | Path | dict[str, Any] | None = None,
               threads: int | None = 2) -> PerceptionModel:
    """Load the model ``spec`` names for ``system`` (``resolve``), ready to ``perceive``."""
    return load_source(resolve(system, spec, weights=weights, config=config), threads=threads)


def load_source(source: ModelSource, threads: int | None = 2) -> PerceptionModel:
    from explorer.perception import infer

    if source.kind == "shipped":
        pipe = infer.load_pipeline(source.system, source.weights, threads=threads)
        return PerceptionModel(source, pipe.perceive, pipe.image_shape, pipe)
    if source.kind in ("onnx", "torchscript"):
        from explorer.perception.network import InputSpec, OnnxNetwork, TorchNetwork

        meta = source.config or {}
        spec = InputSpec.from_json(meta["input"], source.spec)
        if source.kind == "onnx":
            network: Any = OnnxNetwork(str(source.path), spec, threads)
        else:
            import torch

            try:
                module = torch.jit.load(str(source.path), map_location="cpu")
            except Exception as error:  # noqa: BLE001
                raise ExplorerError(f"{source.path}: torch.jit.load failed: "
                                    f"{one_line(error)}") from None
            network = TorchNetwork(module, threads)
        from explorer.systems import get_system, require_scene

        scene = require_scene(get_system(source.system), "--model")
        pipe = infer.HEADS[meta["output"]](network, meta, threads=threads, system=scene)
        return PerceptionModel(source, pipe.perceive, pipe.image_shape, pipe)
    return _load_python(source)


def _load_python(source: ModelSource) -> PerceptionModel:
    module_name, _, name = source.spec.rpartition(":")
    try:
        if module_name.endswith(".py"):
            path = Path(module_name)
            unique = "explorer_user_model_" + hashlib.sha256(str(path).encode()).hexdigest()[:12]
            spec = importlib.util.spec_from_file_location(unique, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[unique] = module  # dataclasses and pickling look modules up here
            spec.loader.exec_module(module)
        else:
            module = importlib.import_module(module_name)
    except Exception as error:  # noqa: BLE001 - the user's code
        raise ExplorerError(f"--model {source.spec}: importing it raised "
                            f"{type(error).__name__}: {one_line(error)}") from None
    make = getattr(module, name, None)
    if not callable(make):
        raise ExplorerError(f"--model {source.spec}: {module_name} has no function {name!r}")
    try:
        takes_system = "system" in inspect.signature(make).parameters
        fn = make(system=source.system) if takes_system else make()
    except Exception as error:  # noqa: BLE001
        raise ExplorerError(f"--model {source.spec}: {name}() raised {type(error).__name__}: "
                            f"{one_line(error)}") from None
    if not callable(fn):
        raise ExplorerError(f"--model {source.spec}: {name}() returned "
                            f"{type(fn).__name__}, not a callable images -> percepts")
    from explorer.perception.infer import check_images
    from explorer.scene import load_spec
    from explorer.systems import get_system, require_scene

    camera = load_spec(require_scene(get_system(source.system), "--model")).camera

    def perceive(images: Any, batch_size: int) -> Any:
        images = check_images(images, camera.height, camera.width)
        if len(images) == 0:
            return np.zeros((0, 2)), np.zeros(0, dtype=np.int32)
        parts = [fn(images[k : k + batch_size]) for k in range(0, len(images), batch_size)]
        if len(parts) == 1:
            return parts[0]
        checked = [as_percepts(p, len(images[k : k + batch_size]), f"--model {source.spec}")
                   for p, k in zip(parts, range(0, len(images), batch_size))]
        return np.concatenate([z for z, _ in checked]), np.concatenate([f for _, f in checked])

    reasons = getattr(fn, "flag_reasons", None)
    return PerceptionModel(source, perceive, (camera.height, camera.width, 3),
                           flag_reasons=dict(reasons) if isinstance(reasons, dict) else None)


# An explicit LRU rather than functools.lru_cache: its key is the resolved model's content
# (``cached_model``), which the call's arguments do not show.
_CACHE: dict[tuple[Any, ...], PerceptionModel] = {}
_CACHE_SIZE = 4


def cached_model(system: str, spec: str | None, weights: str | None = None,
                 config: Any = None, threads: int | None = 1) -> PerceptionModel:
    """``load_model`` once per process (workers keep their model across jobs).

    Keyed by the model's content (``ModelSource.content_key``), not by its SPEC: a file
    rewritten in place is loaded again; and by the system's definition, which the loaded
    model is built for (a Python adapter's ``make(system)``, the scene camera's image size).
    The cache keeps the last few models only."""
    from explorer.systems import definition_hash, get_system

    source = resolve(system, spec, weights=weights, config=config)
    key = (definition_hash(get_system(system)),
           json.dumps(source.content_key(), sort_keys=True, default=str), threads)
    model = _CACHE.pop(key, None) or load_source(source, threads=threads)
    _CACHE[key] = model  # the most recently used last
    while len(_CACHE) > _CACHE_SIZE:
        del _CACHE[next(iter(_CACHE))]
    return model


def _count(images: Any) -> int:
    shape = getattr(images, "shape", None)
    if shape is not None and len(shape) == 3:
        return 1
    return len(images)
