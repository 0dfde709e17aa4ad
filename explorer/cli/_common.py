"""Arguments that several commands share."""

from __future__ import annotations

from typing import Any


def add_model_arguments(parser: Any, *, weights: bool = True) -> None:
    """``--model SPEC`` and ``--model-config`` (and ``--weights``), as every command takes them."""
    parser.add_argument("--model", default=None, metavar="SPEC",
                        help="perception model: lanenet|resnet (shipped), PATH.onnx, PATH.pt "
                             "(TorchScript), FILE.py:NAME or package.module:NAME "
                             "(default: the system's shipped CNN; docs/perception_adapters.md)")
    parser.add_argument("--model-config", default=None, metavar="FILE|JSON",
                        help="input size, normalisation, layout and output of an ONNX or "
                             "TorchScript model (default: PATH.json beside it)")
    if weights:
        parser.add_argument("--weights", default=None,
                            help="state_dict folder or .pt file of the shipped CNN "
                                 "(`explorer train`; default: the shipped weights)")
