"""Pieces that several commands share: the one ``--system`` option and its resolver, and
the perception model options."""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from explorer.systems import System

SYSTEM_HELP = ("a registered name (gem, agbot, or an entry point of explorer.systems), "
               "package.module:function or path/to/file.py:function returning a System")


def add_system_argument(parser: argparse.ArgumentParser, *, positional: bool = False,
                        default_from: str | None = None) -> None:
    """The system, as every command takes it; ``default_from`` says where it defaults from."""
    if positional:
        parser.add_argument("system", help=SYSTEM_HELP)
        return
    extra = f" (default: the system {default_from} records)" if default_from else ""
    parser.add_argument("--system", default=None, required=default_from is None,
                        metavar="SYSTEM", help=SYSTEM_HELP + extra)


def resolve_system(spec: str | None, document: Mapping[str, Any],
                   what: str = "the samples") -> System:
    """The system of a samples manifest or an abstraction; ``spec`` (``--system``) overrides
    where it is loaded from, and must define the same system."""
    from explorer.systems import system_for_document

    return system_for_document(document, spec, what)


def perception_system(spec: str, command: str, model: str | None = None) -> str:
    """The spec (its source, so that workers load it too) of a system whose camera images
    ``command`` renders and perceives, with ``model`` (``--model``) or its own shipped CNN
    (``System.perception``)."""
    from explorer.errors import ExplorerError
    from explorer.perception.models import shipped_weights
    from explorer.systems import get_system, require_scene

    system = get_system(spec)
    require_scene(system, command)
    source = system.source or system.name
    if model is None and shipped_weights(source) is None:
        raise ExplorerError(f"system {system.name!r} has no shipped perception model "
                            f"(System.perception), and {command} runs one: give --model")
    return source



def add_form_arguments(parser: argparse.ArgumentParser) -> None:
    """``--form`` and ``--level``: the invariant form (``explorer.abstraction.invariant_form``)."""
    parser.add_argument("--form", default="decrease",
                        help="invariant form: decrease (the paper's one-step non-increase of V, "
                             "default) or sublevel (the set Inv_c = {x in D : V(m*(x)) <= c} "
                             "inside the safe set)")
    parser.add_argument("--level", default=None,
                        help="c of the sublevel form: a number in (0, max of V over D], or "
                             "auto (default; the rule in explorer.abstraction.invariant_form)")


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
