"""A perception network's input contract and its runtimes (torch, TorchScript, ONNX Runtime).

A network takes a float32 batch built from camera images by ``InputSpec.prepare`` (the rows
from ``top`` down, area-resized to ``width x height``, scaled to [0, 1], minus ``mean``,
divided by ``std``, laid out NCHW or NHWC) and returns one array: segmentation logits or
(normalised) percepts; what the output means is the pipeline's business (``infer``).

The shipped CNNs use ``mean = 0.5, std = 1`` (pixels in [-0.5, 0.5]) and NCHW, the
defaults here, so their percepts are the same bytes whichever runtime computes them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from explorer.errors import ExplorerError

PIXEL_MEAN = 0.5  # the shipped CNNs' normalisation: x / 255 - 0.5 (std 1)
LAYOUTS = ("NCHW", "NHWC")


@dataclass(frozen=True)
class InputSpec:
    """What a network takes: size, first camera row, normalisation and layout."""

    width: int
    height: int
    top: int = 0  # first camera row of the region of interest
    mean: tuple[float, float, float] = (PIXEL_MEAN,) * 3
    std: tuple[float, float, float] = (1.0, 1.0, 1.0)
    layout: str = "NCHW"

    @classmethod
    def from_json(cls, data: Mapping[str, Any] | None, where: str) -> InputSpec:
        """From a JSON ``input`` entry; ``where`` names the file in errors."""
        if not isinstance(data, Mapping):
            raise ExplorerError(f'{where}: needs an "input" object with "width" and "height"')
        known = {"width", "height", "top", "mean", "std", "layout"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ExplorerError(f"{where}: unknown input keys {unknown}; known: {sorted(known)}")
        try:
            width, height, top = int(data["width"]), int(data["height"]), int(data.get("top", 0))
        except (KeyError, TypeError, ValueError):
            raise ExplorerError(f'{where}: "input" needs integer "width" and "height"') from None
        if width < 1 or height < 1 or top < 0:
            raise ExplorerError(f"{where}: input size {width}x{height}, top {top} is invalid")
        mean = _triple(data.get("mean", PIXEL_MEAN), "mean", where)
        std = _triple(data.get("std", 1.0), "std", where)
        if min(std) <= 0:
            raise ExplorerError(f"{where}: input std must be positive, not {list(std)}")
        layout = str(data.get("layout", "NCHW")).upper()
        if layout not in LAYOUTS:
            raise ExplorerError(f"{where}: input layout {layout!r}; choose NCHW or NHWC")
        return cls(width, height, top, mean, std, layout)

    def to_json(self) -> dict[str, Any]:
        return {"width": self.width, "height": self.height, "top": self.top,
                "mean": list(self.mean), "std": list(self.std), "layout": self.layout}

    def prepare(self, images: np.ndarray) -> np.ndarray:
        """Camera images ``(N, H, W, 3)`` uint8 -> the network's float32 input batch."""
        small = resize_batch(images[:, self.top :], self.width, self.height)
        x = small.astype(np.float32) / np.float32(255.0)
        x = (x - np.asarray(self.mean, np.float32)) / np.asarray(self.std, np.float32)
        if self.layout == "NCHW":
            x = x.transpose(0, 3, 1, 2)
        return np.ascontiguousarray(x, dtype=np.float32)

    def shape(self, n: int | str = "N") -> tuple[Any, ...]:
        if self.layout == "NCHW":
            return (n, 3, self.height, self.width)
        return (n, self.height, self.width, 3)


def resize_batch(images: np.ndarray, width: int, height: int) -> np.ndarray:
    """Area-resample a ``(N, H, W, 3)`` uint8 batch to ``(N, height, width, 3)``."""
    import cv2

    if images.shape[1:3] == (height, width):
        return images
    out = np.empty((images.shape[0], height, width, 3), dtype=np.uint8)
    for k, im in enumerate(images):
        out[k] = cv2.resize(im, (width, height), interpolation=cv2.INTER_AREA)
    return out


def _triple(value: Any, name: str, where: str) -> tuple[float, float, float]:
    values = [value] * 3 if isinstance(value, (int, float)) else value
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        out = ()
    if len(out) != 3:
        raise ExplorerError(f"{where}: input {name} must be a number or 3 numbers (R, G, B)")
    return out  # type: ignore[return-value]


class TorchNetwork:
    """A torch module (eager or TorchScript) run under ``inference_mode`` on the CPU.

    Convolutions run in ``torch.channels_last`` memory format (the module is converted in
    place): on this machine's CPUs the LaneNet forward is about 30 % cheaper and the ResNet
    about 10 % (``benchmarks/bench_perception.py``), and the percepts agree with the
    contiguous format's to float rounding (at most 1.1e-7 over 96 images per system).
    A module that cannot be converted runs as it is.
    """

    runtime = "torch"

    def __init__(self, module: Any, threads: int | None = 2) -> None:
        import torch

        self.module = module.eval()
        self.threads = threads
        try:
            self.module.to(memory_format=torch.channels_last)
            self.memory_format = torch.channels_last
        except (RuntimeError, TypeError, AttributeError):
            self.memory_format = torch.contiguous_format

    def __call__(self, x: np.ndarray) -> np.ndarray:
        import torch

        if self.threads:
            torch.set_num_threads(int(self.threads))
        tensor = torch.from_numpy(x)
        if tensor.dim() == 4:
            tensor = tensor.contiguous(memory_format=self.memory_format)
        with torch.inference_mode():
            out = self.module(tensor)
        if isinstance(out, (tuple, list)):
            out = out[0]
        if not isinstance(out, torch.Tensor):
            raise ExplorerError(f"the network returned {type(out).__name__}, not a tensor")
        return out.numpy()


class OnnxNetwork:
    """An ONNX model run by ONNX Runtime on the CPU (one input, first output used)."""

    runtime = "onnxruntime"

    def __init__(self, path: str, spec: InputSpec, threads: int | None = 2) -> None:
        import onnxruntime as ort

        options = ort.SessionOptions()
        if threads:
            options.intra_op_num_threads = int(threads)
            options.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(
                str(path), sess_options=options, providers=["CPUExecutionProvider"]
            )
        except Exception as error:  # noqa: BLE001 - ORT raises its own types
            raise ExplorerError(f"{path}: ONNX Runtime cannot load it: {one_line(error)}") from None
        inputs = self.session.get_inputs()
        if len(inputs) != 1:
            raise ExplorerError(f"{path}: the model has {len(inputs)} inputs; it must take one "
                                "image batch")
        self.input_name = inputs[0].name
        _check_static_shape(path, inputs[0].shape, spec)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        try:
            return np.asarray(self.session.run(None, {self.input_name: x})[0])
        except Exception as error:  # noqa: BLE001
            raise ExplorerError(f"ONNX Runtime failed on a {x.shape} batch: "
                                f"{one_line(error)}") from None


def _check_static_shape(path: str, shape: list[Any], spec: InputSpec) -> None:
    """A model whose fixed input size disagrees with its description fails here, not later."""
    want = spec.shape()
    if len(shape) != 4:
        raise ExplorerError(f"{path}: input has shape {shape}; expected 4 dimensions {want}")
    for got, expected in zip(shape[1:], want[1:]):
        if isinstance(got, int) and got != expected:
            raise ExplorerError(
                f"{path}: the model expects input {shape} but its description says "
                f"{spec.layout} {want} ({spec.width}x{spec.height}): fix the JSON's \"input\""
            )


def one_line(error: BaseException) -> str:
    text = " ".join(str(error).split())
    return text[:300] + (" ..." if len(text) > 300 else "")
