"""The shipped CNNs as files any runtime reads: ONNX and TorchScript, each with its JSON.

    >>> export_onnx("gem", "out/gem.onnx")             # + out/gem.json (explorer.model/1)
    >>> export_torchscript("agbot", "out/agbot.pt")    # + out/agbot.json
    >>> add_output_bias("out/agbot.onnx", "out/agbot-bias.onnx", [0.2, 0.0])  # perturbed
    >>> shift_when_dark("out/gem.onnx", "out/gem-dawn.onnx", pixels=8, below=-0.23)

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
    inner = _detach_output(model, source)
    value = numpy_helper.from_array(np.asarray(bias, dtype=np.float32), name="explorer_bias")
    model.graph.initializer.append(value)
    model.graph.node.append(helper.make_node("Add", [inner, "explorer_bias"],
                                             [model.graph.output[0].name]))
    return _save_perturbed(model, source, out, "output bias added (add_output_bias)")


def shift_when_dark(source: str | Path, out: str | Path, *, pixels: int = 8,
                    below: float = -0.23, sharpness: float = 100.0) -> Path:
    """A copy of the ONNX lane network ``source`` whose marking logits move ``pixels``
    to the right on dark images: a network that drifts at dawn.

    The gate is ``sigmoid(sharpness * (below - mean of the network input))``: the shipped
    GEM input averages about -0.14 by day and -0.32 at dawn (pixels / 255 - 0.5), so
    ``below = -0.23`` shifts dawn images only. Logits ``(N, 1, h, w)``; the left edge
    column is repeated into the gap."""
    import onnx
    from onnx import helper, numpy_helper

    source, out = Path(source), Path(out)
    model = onnx.load(str(source))
    dims = [d.dim_value for d in model.graph.output[0].type.tensor_type.shape.dim]
    if len(dims) != 4 or not dims[3] or not 0 < int(pixels) < dims[3]:
        raise ExplorerError(f"{source}: shift_when_dark needs (N, 1, h, w) logits of a fixed "
                            f"width and 0 < pixels < w, not {dims} and {pixels}")
    width, pixels = dims[3], int(pixels)
    image = model.graph.input[0].name
    inner = _detach_output(model, source)
    consts = {"explorer_below": np.float32(below), "explorer_sharpness": np.float32(sharpness),
              "explorer_axes": np.array([1, 2, 3], np.int64),
              "explorer_start": np.array([0], np.int64),
              "explorer_end": np.array([width - pixels], np.int64),
              "explorer_width_axis": np.array([3], np.int64),
              "explorer_pads": np.array([0, 0, 0, pixels, 0, 0, 0, 0], np.int64)}
    model.graph.initializer.extend(numpy_helper.from_array(np.asarray(v), name=k)
                                   for k, v in consts.items())
    node = helper.make_node
    model.graph.node.extend([
        node("ReduceMean", [image, "explorer_axes"], ["explorer_mean"], keepdims=1),
        node("Sub", ["explorer_below", "explorer_mean"], ["explorer_dark"]),
        node("Mul", ["explorer_dark", "explorer_sharpness"], ["explorer_gate_in"]),
        node("Sigmoid", ["explorer_gate_in"], ["explorer_gate"]),
        node("Slice", [inner, "explorer_start", "explorer_end", "explorer_width_axis"],
             ["explorer_cut"]),
        node("Pad", ["explorer_cut", "explorer_pads"], ["explorer_shifted"], mode="edge"),
        node("Sub", ["explorer_shifted", inner], ["explorer_change"]),
        node("Mul", ["explorer_gate", "explorer_change"], ["explorer_gated"]),
        node("Add", [inner, "explorer_gated"], [model.graph.output[0].name]),
    ])
    return _save_perturbed(model, source, out,
                           f"logits shifted {pixels} px right when the input mean < {below} "
                           "(shift_when_dark)")


def _detach_output(model: Any, source: Path) -> str:
    """Rename the graph's output inside the graph, so new nodes can compute the output."""
    graph = model.graph
    if len(graph.output) != 1:
        raise ExplorerError(f"{source}: a perturbation needs a model with one output")
    old = graph.output[0].name
    inner = old + "_unperturbed"
    for node in graph.node:
        node.output[:] = [inner if name == old else name for name in node.output]
    return inner


def _save_perturbed(model: Any, source: Path, out: Path, note: str) -> Path:
    import onnx

    onnx.checker.check_model(model)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    onnx.save(model, str(tmp))
    os.replace(tmp, out)
    described = source.with_suffix(".json")
    if described.is_file():
        data = json.loads(described.read_text(encoding="utf-8"))
        data["notes"] = f"{data.get('notes', '')}; {note}".lstrip("; ")
        _write_description(out, data)
    return out
