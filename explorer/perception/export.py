"""The shipped CNNs as files any runtime reads: ONNX and TorchScript, each with its JSON.

    >>> export_onnx("gem", "out/gem.onnx")             # + out/gem.json (explorer.model/1)
    >>> export_torchscript("agbot", "out/agbot.pt")    # + out/agbot.json
    >>> add_output_bias("out/gem.onnx", "out/gem-drift.onnx", bias)   # a perturbed copy

``explorer perceive gem --model out/gem.onnx`` then gives the shipped percepts (to float
rounding); the perturbed copy is how notebook 04 shows what a drifting network does to the
abstraction. The description written beside each file says what the network takes (input
size, first row, normalisation, layout) and what it returns (``lane_logits`` for the lane
geometry or ``percepts``), as ``explorer.perception.models`` reads it.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from explorer.errors import ExplorerError


def description(pipe: Any) -> dict[str, Any]:
    """The ``explorer.model/1`` description of a shipped pipeline (``load_pipeline``)."""
    from explorer.perception.infer import ARCHITECTURE_HEADS
    from explorer.perception.models import MODEL_SCHEMA

    meta = pipe.meta
    out: dict[str, Any] = {
        "schema": MODEL_SCHEMA,
        "system": pipe.system,
        "input": pipe.input.to_json(),
        "output": ARCHITECTURE_HEADS[meta["model"]["kind"]],
        "notes": f"exported from the shipped {meta['model']['kind']} weights "
                 f"(sha256 {meta.get('sha256')})",
    }
    for key in ("targets", "geometry", "camera"):
        if meta.get(key) is not None:
            out[key] = meta[key]
    return out


def _write_description(model_path: Path, data: dict[str, Any]) -> Path:
    path = model_path.with_suffix(".json")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def _example(pipe: Any):
    import torch

    spec = pipe.input
    return torch.zeros(spec.shape(1), dtype=torch.float32)


def export_onnx(system: str, out: str | Path, *, weights: str | Path | None = None) -> Path:
    """Write the shipped CNN of ``system`` as ONNX (batch size free) and its description."""
    import torch

    from explorer.perception.infer import load_pipeline

    pipe = load_pipeline(system, weights)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    with warnings.catch_warnings():
        # The TorchScript-based exporter needs no onnxscript; torch says it is deprecated.
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(pipe.model, (_example(pipe),), str(tmp), input_names=["image"],
                          output_names=["output"], dynamic_axes={"image": {0: "n"},
                                                                 "output": {0: "n"}},
                          dynamo=False)
    os.replace(tmp, out)
    _write_description(out, description(pipe))
    return out


def export_torchscript(system: str, out: str | Path, *,
                       weights: str | Path | None = None) -> Path:
    """Write the shipped CNN of ``system`` as TorchScript (``torch.jit.trace``) + description."""
    import torch

    from explorer.perception.infer import load_pipeline

    pipe = load_pipeline(system, weights)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with torch.inference_mode(False), torch.no_grad():
        traced = torch.jit.trace(pipe.model, (_example(pipe),))
    tmp = out.with_name(out.name + ".tmp")
    traced.save(str(tmp))
    os.replace(tmp, out)
    _write_description(out, description(pipe))
    return out


def add_output_bias(source: str | Path, out: str | Path, bias: Any) -> Path:
    """A copy of the ONNX model ``source`` whose output has ``bias`` added (broadcast: a
    number, or an array shaped like one output, e.g. ``(1, 1, h, w)`` logits), with the
    same description. A perturbed network for comparisons, built without retraining."""
    import onnx
    from onnx import helper, numpy_helper

    source, out = Path(source), Path(out)
    model = onnx.load(str(source))
    graph = model.graph
    if len(graph.output) != 1:
        raise ExplorerError(f"{source}: add_output_bias needs a model with one output")
    old = graph.output[0].name
    inner = old + "_before_bias"
    for node in graph.node:
        node.output[:] = [inner if name == old else name for name in node.output]
    value = numpy_helper.from_array(np.asarray(bias, dtype=np.float32), name="explorer_bias")
    graph.initializer.append(value)
    graph.node.append(helper.make_node("Add", [inner, "explorer_bias"], [old]))
    onnx.checker.check_model(model)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    onnx.save(model, str(tmp))
    os.replace(tmp, out)
    described = source.with_suffix(".json")
    if described.is_file():
        data = json.loads(described.read_text(encoding="utf-8"))
        data["notes"] = f"{data.get('notes', '')}; output bias added (add_output_bias)".lstrip("; ")
        _write_description(out, data)
    return out
