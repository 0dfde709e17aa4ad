"""The ``explorer`` command line: a thin layer over the package's stages.

Each sub-command lives in its own module, which provides ``add_arguments(parser)`` and
``main(args) -> int``. Modules are imported only when their command runs, so ``explorer
doctor`` works even when heavy optional parts (torch, pybullet) are broken. Command
modules therefore import heavy libraries inside ``main``, never at module level.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from explorer.errors import ExplorerError

# command name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "doctor": ("explorer.cli.doctor", "check what is installed and working"),
    "simulate": ("explorer.cli.simulate", "closed loop with perfect perception; writes a PNG"),
    "data": ("explorer.cli.data", "render and label a dataset"),
    "train": ("explorer.cli.train", "train a perception CNN"),
    "perceive": ("explorer.cli.perceive", "run a CNN over a dataset"),
    "import": ("explorer.cli.import_csv", "import samples from a CSV file"),
    "certificate": ("explorer.cli.certificate",
                    "synthesize an invariant set proven inductive (cert.json)"),
    "abstract": ("explorer.cli.abstract", "compute an abstraction"),
    "precision": ("explorer.cli.precision", "precision per cell and heatmap"),
    "verify": ("explorer.cli.verify", "check an abstraction's cells with CBMC"),
    "envelope": ("explorer.cli.envelope", "anytime-valid precise / imprecise map per cell"),
    "corners": ("explorer.cli.corners", "CMA-ES search for percepts furthest outside a ball"),
    "loop": ("explorer.cli.loop", "closed-loop Monte Carlo: real CNN and abstraction"),
    "run": ("explorer.cli.run", "the whole pipeline"),
    "view": ("explorer.cli.view", "start the 3D viewer on 127.0.0.1"),
}


def _available_commands() -> dict[str, tuple[str, str]]:
    found = {}
    for name, (module, help_text) in COMMANDS.items():
        if importlib.util.find_spec(module.rsplit(".", 1)[0]) is None:
            continue
        try:
            if importlib.util.find_spec(module) is None:
                continue
        except ModuleNotFoundError:
            continue
        found[name] = (module, help_text)
    return found


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="explorer", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in _available_commands().items():
        command_parser = sub.add_parser(name, help=help_text, description=help_text)
        command_parser.set_defaults(_module=module)
        importlib.import_module(module).add_arguments(command_parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(importlib.import_module(args._module).main(args) or 0)
    except ExplorerError as error:
        print(f"explorer {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"explorer {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
