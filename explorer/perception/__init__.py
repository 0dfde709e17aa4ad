"""Perception CNNs of the two case studies: training, inference and the lane geometry.

    >>> from explorer.perception import load_pipeline
    >>> pipe = load_pipeline("gem")            # shipped weights (explorer/weights/gem.*)
    >>> z, flags = pipe.perceive(images)       # (N, H, W, 3) uint8 -> (N, 2) [d, psi], (N,)

* ``gem``: a LaneNet-style segmentation CNN (``lanenet``) + inverse perspective mapping,
  grouping and degree-1 line fits of the ego lane (``lane_geometry``). Unfound lanes are
  flagged (flag 1, NaN percept).
* ``agbot``: a ResNet-18-style CNN (``resnet``) regressing (d, psi).

``train.train`` trains either on rendered data (``explorer train``); ``infer.perceive_dataset``
fills a samples table (``explorer perceive``). ``models.load_model(system, SPEC)`` loads any
perception model behind the same ``perceive``: the two shipped CNNs (registry entries
``lanenet`` and ``resnet``), ONNX, TorchScript or a Python function (``--model SPEC``;
docs/perception_adapters.md); ``check.check_model`` tries one on a few rendered images and
``export`` writes the shipped CNNs as ONNX / TorchScript. Importing this package does not import
torch; the names below are loaded on first use.
"""

from __future__ import annotations

from typing import Any

from explorer.perception._threads import passive_openmp as passive_openmp
from explorer.perception.lane_geometry import GeometryConfig as GeometryConfig
from explorer.perception.lane_geometry import GroundProjector as GroundProjector
from explorer.perception.lane_geometry import LaneFit as LaneFit
from explorer.perception.lane_geometry import MarkingLine as MarkingLine
from explorer.perception.lane_geometry import fit_ego_lane as fit_ego_lane
from explorer.perception.lane_geometry import fit_mask as fit_mask
from explorer.perception.lane_geometry import marking_mask as marking_mask

_LAZY = {
    "load_pipeline": "explorer.perception.infer",
    "perceive_dataset": "explorer.perception.infer",
    "error_stats": "explorer.perception.infer",
    "LanePipeline": "explorer.perception.infer",
    "CropPipeline": "explorer.perception.infer",
    "load_config": "explorer.perception.train",
    "load_model": "explorer.perception.models",
    "check_model": "explorer.perception.check",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'explorer.perception' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(module), name)


__all__ = [
    "CropPipeline",
    "GeometryConfig",
    "GroundProjector",
    "LaneFit",
    "LanePipeline",
    "MarkingLine",
    "check_model",
    "error_stats",
    "fit_ego_lane",
    "fit_mask",
    "load_config",
    "load_model",
    "load_pipeline",
    "marking_mask",
    "passive_openmp",
    "perceive_dataset",
]
