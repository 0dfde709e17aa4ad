"""The README's "Step by step" block: every line reads only what an earlier one made, and the
whole block runs, in order, at a tiny size.

The block is the one source of the commands: ``readme_steps`` parses it, and the run changes
only what ``TINY`` lists (each change must match the README as often as it says, so an edit
of the block that a change no longer fits fails here, loudly). The commands run in this
process through ``explorer.cli.main`` (a process start costs seconds), in a temporary folder
that holds what the block writes (``runs/``, ``out/``, ``a.json``) and the user's own files
it reads (``my_samples.csv``, ``my/lanes.onnx``), which the test makes first.
"""

from __future__ import annotations

import csv
import json
import shlex
from pathlib import Path

import numpy as np
import pytest

from explorer.perception.infer import weights_dir

README = Path(__file__).resolve().parents[1] / "README.md"

TINY: list[tuple[str, str, int]] = [
    # (the README's words, the tiny run's, on how many lines of the block)
    # data and abstract on one coarse grid, whose corner cells 0,0 and 1,2 get a ball
    ("--partition 8x10", "--partition 2x3", 4),
    ("--per-cell 300", "--per-cell 10", 1),  # the fewest a cell's fit takes (--min-samples)
    ("--per-cell 30", "--per-cell 1", 1),
    ("--out runs/gem-weights", "--out runs/gem-weights --epochs 1 --threads 1", 1),
    # A CNN trained for seconds sees no lane on any image, and perceive refuses a model that
    # gives no percept (explorer.perception.check): perceive and loop take the shipped
    # weights' folder, through the same --weights.
    ("--weights runs/gem-weights", f"--weights {shlex.quote(str(weights_dir()))}", 3),
    # a cell with a ball (CBMC on a cell this big takes minutes: TIMEOUT, then its 2x2
    # sub-boxes, TIMEOUT too) and one without (SKIPPED)
    ("--cells 3,4 5,6 --timeout 120", "--cells 0,0 1,1 --timeout 1", 1),
    ("--samples 20 --steps 30", "--samples 1 --steps 2", 1),
    ("--real-cells 12 --jobs 2", "--real-cells 1 --jobs 1", 1),
    # in this process: a pool's spawned workers take longer to start than these runs
    ("data gem", "data gem --jobs 1", 2),
    ("perceive gem", "perceive gem --jobs 1", 3),
    ("abstract", "abstract --jobs 1", 2),
    # the viewer is built and served, then stops instead of serving until Ctrl-C
    ("view a.json", "view a.json --seconds 0", 1),
]
"""What the tiny run changes in the block, each change with the number of lines it fits."""

EXIT = {"verify": 1}  # a cell that timed out is not VERIFIED
"""Exit codes other than 0 that the tiny run gives, by command."""


def readme_steps(path: Path = README) -> list[list[str]]:
    """The commands of the "Step by step" block of ``path`` (the README's by default): the
    first indented paragraph after that heading, as argument lists."""
    text = path.read_text(encoding="utf-8")
    paragraphs = text.split("## Step by step", 1)[1].split("\n## ", 1)[0].split("\n\n")
    block = next(p for p in paragraphs if p.strip() and p.startswith("    "))
    commands, current = [], ""
    for line in block.splitlines():
        current += " " + line.strip()
        if current.endswith("\\"):
            current = current[:-1]
            continue
        commands.append(shlex.split(current, comments=True))
        current = ""
    return commands


def _replace(argv: list[str], old: list[str], new: list[str]) -> tuple[list[str], int]:
    """``argv`` with each run of the words ``old`` replaced by ``new``; and how many."""
    out, count, k = [], 0, 0
    while k < len(argv):
        if argv[k:k + len(old)] == old:
            out += new
            count += 1
            k += len(old)
        else:
            out.append(argv[k])
            k += 1
    return out, count


def tiny_steps() -> list[list[str]]:
    """The block's commands with ``TINY``'s changes; each change matched as often as listed."""
    steps = readme_steps()
    for old, new, lines in TINY:
        matched = 0
        for k, argv in enumerate(steps):
            steps[k], count = _replace(argv, shlex.split(old), shlex.split(new))
            matched += count > 0
        assert matched == lines, f"{old!r} is on {matched} lines of the README's step by " \
                                 f"step, not {lines}: update TINY"
    return steps


def test_the_readme_step_by_step_reads_only_what_it_made():
    """Every command of the README's step-by-step parses, and every folder or file it reads
    (--data, --samples, --weights, --test, the abstraction) is one an earlier line wrote
    (--out), or the user's own (my...): the walk-through runs as written."""
    from explorer.cli import build_parser

    parser = build_parser()
    made: set[str] = set()
    commands = readme_steps()
    assert [c[0] for c in commands] == ["explorer"] * len(commands)
    for argv in commands:
        args = vars(parser.parse_args(argv[1:]))
        reads = [args.get(k) for k in ("data", "samples", "weights", "abstraction")]
        if args["command"] == "train":
            reads.append(args.get("test"))
        for path in (str(p) for p in reads if isinstance(p, (str, Path))):  # not counts
            assert path in made or path.startswith("my"), (" ".join(argv), path)
        if args.get("out") is not None:
            made.add(str(args["out"]))
    perceived_with = {str(vars(parser.parse_args(a[1:])).get("weights"))
                      for a in commands if a[1] == "perceive" and "--model" not in a}
    assert perceived_with == {"runs/gem-weights"}  # the weights explorer train wrote


def test_the_site_walk_through_is_the_readmes():
    """The getting-started page's step by step is the README's (a part of it, in order), so
    the run below covers it too."""
    readme = readme_steps()
    site = readme_steps(README.parent / "docs" / "getting_started.md")
    assert len(site) >= 10 and [c for c in readme if c in site] == site


def test_the_tiny_changes_fit_the_readme():
    """Each of ``TINY``'s changes fits the block as often as listed, and the changed
    commands still parse (a cheap test: a README edit fails here before the long run)."""
    from explorer.cli import build_parser

    parser = build_parser()
    for argv in tiny_steps():
        parser.parse_args(argv[1:])


def _user_files(folder: Path) -> None:
    """The user's own files the block reads: ``my_samples.csv`` (the columns ``explorer
    import`` reads, percepts near m*(x)) and ``my/lanes.onnx`` (the shipped GEM CNN as ONNX,
    with its description ``my/lanes.json``)."""
    from explorer.perception.export import export_onnx
    from explorer.systems import get_system

    gem = get_system("gem")
    states = np.array([[2.0, -0.5, -0.1], [4.0, 0.3, 0.05], [6.0, 0.8, 0.2], [8.0, -1.0, 0.1]])
    with (folder / "my_samples.csv").open("w", newline="") as handle:
        rows = csv.writer(handle)
        rows.writerow(["split", "x", "y", "theta", "env", "d_true", "psi_true", "d", "psi"])
        for k, (state, (d, psi)) in enumerate(zip(states, gem.ground_truth(states),
                                                 strict=True)):
            rows.writerow(["train" if k < 2 else "test", *state, "road=2lane,light=day",
                           d, psi, d + 0.02, psi - 0.01])
    export_onnx("gem", folder / "my" / "lanes.onnx")


def _cells(abstraction: str) -> dict[tuple[int, int], dict]:
    return {tuple(c["index"]): c for c in json.loads(Path(abstraction).read_text())["cells"]}


@pytest.fixture
def torch_state():
    """``explorer train`` sets torch's threads and deterministic algorithms for its process:
    this test's process gets its own back."""
    import torch

    threads = torch.get_num_threads()
    deterministic = torch.are_deterministic_algorithms_enabled()
    warn_only = torch.is_deterministic_algorithms_warn_only_enabled()
    yield
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(deterministic, warn_only=warn_only)


@pytest.mark.slow
@pytest.mark.cbmc
@pytest.mark.ipopt
def test_the_readme_step_by_step_runs_at_a_tiny_size(tmp_path, monkeypatch, torch_state):
    """The block's commands, changed only by ``TINY``, run in order in a fresh folder: each
    exits as ``EXIT`` says and leaves its --out. verify's cell with a ball times out (CBMC
    decides a GEM cell of a coarse grid in minutes, not in a tiny run): its record, written
    into a.json, says so, beside the SKIPPED one of the cell without a ball. ``explorer
    view`` runs with ``--seconds 0``: the viewer is built and served, then stops."""
    from explorer.abstraction.radius import require_ipopt
    from explorer.cli import build_parser, main
    from explorer.errors import MissingToolError
    from explorer.perception.infer import load_pipeline
    from explorer.verify import _cbmc

    try:
        require_ipopt()
        _cbmc.cbmc_version()
    except MissingToolError as error:
        pytest.skip(str(error))
    monkeypatch.chdir(tmp_path)
    _user_files(tmp_path)
    parser = build_parser()
    for argv in tiny_steps():
        line = shlex.join(argv)
        if argv[1] == "verify":  # the cells TINY names: one with a ball, one without
            cells = _cells("a.json")
            assert cells[(0, 0)]["radius"] and cells[(1, 1)]["radius"] is None, line
        assert main(argv[1:]) == EXIT.get(argv[1], 0), line
        out = vars(parser.parse_args(argv[1:])).get("out")
        assert out is None or Path(out).exists(), line
    cells = _cells("a.json")
    assert cells[(0, 0)]["cbmc"]["result"] == "TIMEOUT" and cells[(0, 0)]["cbmc"]["harness"]
    assert cells[(1, 1)]["cbmc"]["result"] == "SKIPPED"
    assert load_pipeline("gem", "runs/gem-weights").meta["config"]["train"]["epochs"] == 1
    mine = json.loads(Path("runs/gem-test-mine/manifest.json").read_text())
    assert mine["perception"]["model"]["kind"] == "onnx"
