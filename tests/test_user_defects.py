"""What a user changes reaches the results: cache keys by content, the trained CNN in the loop.

The cached pipeline (``explorer.pipeline.run.CachedSteps``) is driven here with its steps'
builds left out (``_KeysOnly``): each step's key and its wiring are checked, and nothing is
rendered, perceived or fitted, so the tests take well under a second each.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from explorer.pipeline import run as pipeline_run
from explorer.pipeline.cache import COMPLETE, StepResult, step_key
from explorer.pipeline.run import CachedSteps
from explorer.pipeline.scales import get_scale

TESTS = Path(__file__).resolve().parent
UNICYCLE = TESTS / "user_systems" / "unicycle.py"
ADAPTER = TESTS / "models" / "biased_lanenet.py"


class _KeysOnly:
    """A stand-in for ``run_step`` that records each step's key and runs only the builds
    named in ``build``; the others leave an empty, complete folder."""

    def __init__(self, build: tuple[str, ...] = ()) -> None:
        self.build = build
        self.keys: dict[str, list[str]] = {}
        self.configs: dict[str, list[dict]] = {}

    def __call__(self, root, name, config, upstream, build):
        key = step_key(name, config, upstream)
        folder = Path(root) / f"{name}-{key}"
        folder.mkdir(parents=True, exist_ok=True)
        if name in self.build:
            build(folder)
        if name == "report":
            (folder / "report.html").write_text("<html></html>")
        (folder / COMPLETE).write_text(json.dumps({"seconds": 0.0}))
        self.keys.setdefault(name, []).append(key)
        self.configs.setdefault(name, []).append(dict(config))
        return StepResult(name, key, folder, cached=False, seconds=0.0)


@pytest.fixture
def keys_only(monkeypatch):
    def install(build: tuple[str, ...] = ()) -> _KeysOnly:
        fake = _KeysOnly(build)
        monkeypatch.setattr(pipeline_run, "run_step", fake)
        return fake

    return install


def _abstract_key(spec: str, root: Path, **kwargs) -> str:
    """The key of the first abstraction of ``spec``'s study (data -> perceive -> abstract)."""
    steps = CachedSteps(spec, get_scale("agbot", "ci"), root, **kwargs)
    samples = steps.perceive(steps.train_data(), "train")
    return steps.abstract(samples, steps.abstract_settings("4x8", "V1")).key


def test_an_edited_system_gets_new_abstractions(keys_only, tmp_path):
    """An edit of a system's dynamics changes the abstract step's key (through the data
    step, whose key holds the definition's hash): no stale radii of the old definition."""
    keys_only()
    system = tmp_path / "unicycle.py"
    system.write_text(UNICYCLE.read_text())
    before = _abstract_key(f"{system}:build", tmp_path / "steps")
    again = _abstract_key(f"{system}:build", tmp_path / "steps")
    system.write_text(UNICYCLE.read_text().replace('"v": 1.0,', '"v": 1.1,'))
    edited = _abstract_key(f"{system}:build", tmp_path / "steps")
    assert before == again
    assert edited != before


def test_the_same_system_at_another_path_shares_its_steps(keys_only, tmp_path):
    keys_only()
    moved = tmp_path / "elsewhere" / "unicycle.py"
    moved.parent.mkdir()
    shutil.copyfile(UNICYCLE, moved)
    assert _abstract_key(f"{moved}:build", tmp_path / "a") == \
        _abstract_key(f"{UNICYCLE}:build", tmp_path / "b")


def test_the_same_model_at_another_path_shares_its_perception(keys_only, tmp_path):
    """The perceive step's key holds the model's content, never its path: the same adapter
    file copied elsewhere hits the cache; an edited one does not."""
    keys_only()
    copies = []
    for where in ("one", "two"):
        copy = tmp_path / where / "biased.py"
        copy.parent.mkdir()
        shutil.copyfile(ADAPTER, copy)
        copies.append(copy)

    def perceive_key(adapter: Path) -> str:
        steps = CachedSteps("gem", get_scale("gem", "ci"), tmp_path / "steps",
                            model=f"{adapter}:make")
        return steps.perceive(steps.train_data(), "train").key

    first, second = (perceive_key(c) for c in copies)
    assert first == second
    copies[1].write_text(ADAPTER.read_text().replace("[1.2, 0.8]", "[1.3, 0.8]"))
    assert perceive_key(copies[1]) != first


def test_cached_model_loads_a_rewritten_file_again(tmp_path):
    """``cached_model`` keys by the file's content: a model file rewritten at the same path
    is loaded again instead of served from the process's cache."""
    from explorer.perception.models import cached_model
    from explorer.scene import load_spec

    adapter = tmp_path / "adapter.py"
    source = ("import numpy as np\n"
              "def make():\n"
              "    return lambda images: np.full((len(images), 2), {value})\n")
    camera = load_spec("gem").camera
    image = np.zeros((1, camera.height, camera.width, 3), np.uint8)
    adapter.write_text(source.format(value=0.25))
    first = cached_model("gem", f"{adapter}:make")
    assert cached_model("gem", f"{adapter}:make") is first  # unchanged: the same object
    adapter.write_text(source.format(value=0.5))
    again = cached_model("gem", f"{adapter}:make")
    assert first.perceive(image)[0][0, 0] == 0.25
    assert again.perceive(image)[0][0, 0] == 0.5


def test_cached_model_of_one_adapter_is_built_per_system():
    """One adapter file for two systems (``make(system)`` builds each system's CNN): the
    process's cache serves each system its own model, never the other's (an AgBot study
    once perceived with the GEM CNN that an earlier test had loaded)."""
    from explorer.perception.models import cached_model

    adapter = f"{TESTS / 'models' / 'biased_lanenet.py'}:make"
    gem, agbot = cached_model("gem", adapter), cached_model("agbot", adapter)
    assert gem is not agbot
    assert cached_model("gem", adapter) is gem  # still cached per system
    assert gem.image_shape != agbot.image_shape


def test_an_edited_scene_file_is_read_again(tmp_path, monkeypatch):
    """``load_spec`` keys its cache by the scene file's content: an edit is seen in the same
    process (a notebook kernel), and ``load_scene`` builds the edited scene."""
    from explorer.scene import load_scene, load_spec

    shipped = json.loads(load_spec("agbot").path.read_text())
    monkeypatch.setenv("EXPLORER_SCENES", str(tmp_path))
    (tmp_path / "agbot.json").write_text(json.dumps(shipped))
    before = load_spec("agbot")
    assert load_spec("agbot") is before
    shipped["title"] = "an edited field"
    (tmp_path / "agbot.json").write_text(json.dumps(shipped))
    after = load_spec("agbot")
    assert after.title == "an edited field" and after.hash != before.hash
    assert load_scene("agbot").spec.hash == after.hash


def test_train_runs_the_closed_loop_with_the_trained_weights(keys_only, tmp_path, monkeypatch):
    """``explorer run --train``: the real loop perceives with the weights the train step
    made, the CNN the abstraction was fitted to."""
    from explorer.closedloop import runner

    seen = []
    monkeypatch.setattr(runner, "run_loops",
                        lambda abstraction, config, out, **kw: seen.append(config))
    fake = keys_only(build=("closed-loop",))
    pipeline_run.run_pipeline("agbot", "ci", root=tmp_path, jobs=1, train=True,
                              overrides={"cbmc_cells": 0})
    train_folder = tmp_path / "agbot-ci" / "steps" / f"train-{fake.keys['train'][0]}"
    assert [config.weights for config in seen] == [str(train_folder / "weights")]
    assert seen[0].model is None


def test_the_loop_note_names_what_chose_the_model(capsys):
    """When the real loop runs another CNN than the abstraction's, the note names what chose
    it: --weights, --model or the default, not always --model."""
    from explorer.closedloop.runner import LoopConfig, _note_other_model

    fitted = {"perception": {"kind": "shipped", "source": "runs/train/weights",
                             "sha256": "0" * 64}}
    _note_other_model(fitted, "agbot", LoopConfig())
    note = capsys.readouterr().err
    assert "note:" in note and "--model)" not in note and "default" in note


def test_abstract_help_gives_the_systems_default_invariant(monkeypatch):
    """``explorer abstract --invariant``'s help states each system's default, not V1."""
    from explorer.cli import build_parser
    from explorer.systems import get_system

    monkeypatch.setattr(get_system("gem"), "default_invariant", "V2")
    abstract = build_parser()._subparsers._group_actions[0].choices["abstract"]
    (invariant,) = [a for a in abstract._actions if "--invariant" in a.option_strings]
    assert "(default V1)" not in invariant.help
    assert "gem: V1, V2, V3, default V2" in invariant.help


def _mirrored_unicycle(tmp_path: Path, name: str) -> str:
    """The unicycle with another name and a ground truth other than the built-ins'
    (-y, -theta): d* = 2 y + 0.1, psi* = theta."""
    text = UNICYCLE.read_text().replace(
        '_unicycle("unicycle", scene=None)', f'_unicycle("{name}", scene=None)').replace(
        'ground_truth_exprs={"d": -y, "psi": -theta}',
        'ground_truth_exprs={"d": 2.0 * y + 0.1, "psi": theta}')
    assert "2.0 * y + 0.1" in text and f'"{name}"' in text
    path = tmp_path / f"{name}.py"
    path.write_text(text)
    return f"{path}:build"


def test_the_perceived_pose_comes_from_the_systems_ground_truth(tmp_path):
    """The UI draws the scene from the pose whose m* is the percept: for the built-ins
    (x, -d, -psi), for a system with another m* its own inverse."""
    from explorer.scene import load_spec
    from explorer.systems import get_system
    from explorer.ui.images import draw_percept

    gem = get_system("gem")
    np.testing.assert_allclose(gem.pose_of_percept(5.0, [0.3, -0.1]), [5.0, -0.3, 0.1],
                               atol=1e-9)
    mirrored = get_system(_mirrored_unicycle(tmp_path, "mirrored_unicycle"))
    pose = mirrored.pose_of_percept(5.0, [0.3, 0.05], near=[5.0, 0.0, 0.0])
    np.testing.assert_allclose(pose, [5.0, 0.1, 0.05], atol=1e-9)

    spec = load_spec("gem").camera
    record = {"x": 5.0, "y": 0.1, "theta": 0.05, "d": 0.3, "psi": 0.05,
              "env": load_spec("gem").space.labels()[0]}
    blank = np.zeros((spec.height, spec.width, 3), np.uint8)
    drawn = draw_percept(blank, "gem", spec, record, show_truth=False, label=False,
                         definition=mirrored)
    at_pose = draw_percept(blank, "gem", spec, {**record, "d": -0.1, "psi": -0.05},
                           show_truth=False, label=False)  # (x, -d, -psi) = the pose
    assert drawn.any() and np.array_equal(drawn, at_pose)


def test_a_users_system_is_found_from_the_abstraction_in_a_fresh_process(tmp_path,
                                                                         monkeypatch):
    """The ball test and the loop's failure table load the system the abstraction records
    (``system_record``), not a name only this process knows."""
    from explorer.abstraction.model import Abstraction
    from explorer.partition import uniform_grid
    from explorer.systems import _registry, get_system, system_record
    from explorer.verify._synthetic import synthetic_abstraction

    spec = _mirrored_unicycle(tmp_path, "lonely_unicycle")
    system = get_system(spec)
    grid = uniform_grid(system.domain, "4x8")
    document = synthetic_abstraction(spec, "4x8", radii={c.index: 0.1 for c in grid.cells})
    document.update(system="lonely_unicycle", system_record=system_record(system))
    monkeypatch.setattr(_registry, "_LOADED_BY_NAME", {})  # as a fresh process finds it
    monkeypatch.setattr(_registry, "_CACHE", {})
    states = np.array([[1.0, 0.05, 0.02], [1.0, -0.2, 0.1]])
    truths = system.ground_truth(states)
    inside = Abstraction.load(document).contains(states, truths + [0.05, 0.0])
    assert inside.tolist() == [True, True]
    assert Abstraction.load(document).contains(states, truths + [0.2, 0.0]).tolist() == \
        [False, False]


def test_a_users_system_gets_its_scales_from_its_definition(tmp_path):
    """The scale table reads the System: its partitions, tracking errors and test sets,
    and the sizes it sets for itself (``System.study_scales``)."""
    from explorer.pipeline.scales import GENERIC, TestSet

    scale = get_scale(f"{UNICYCLE}:build", "small")
    assert (scale.data_partition, scale.partitions) == ("4x8", ("4x8",))
    assert scale.invariants == ("V1", "V2")
    assert scale.test_sets == (TestSet("all", ()),)
    assert scale.train_per_cell == GENERIC["small"]["train_per_cell"]
    assert get_scale(f"{UNICYCLE}:build", "tiny").invariants == ("V1",)  # the default only
    sized = tmp_path / "sized.py"
    sized.write_text(UNICYCLE.read_text().replace(
        "        perception=None,\n",
        '        perception=None,\n        study_scales={"small": {"train_per_cell": 3}},\n'))
    assert get_scale(f"{sized}:build", "small").train_per_cell == 3
    agbot = get_scale("agbot", "ci")
    assert agbot.partitions == ("2x2", "3x3") and agbot.test_sets == (TestSet("all_fields"),)


def test_the_cbmc_key_does_not_follow_the_benchmarks_pieces():
    """The pieces of a cell (``verify._pieces``) are a measured benchmark option that
    explorer verify never uses: the harness module reads them only for a piece, and their
    file is not part of ``generator_fingerprint`` (an edit of it re-keys no CBMC step)."""
    from explorer.verify import _harness

    assert "_pieces.py" not in {path.name for path in _harness._GENERATOR_SOURCES}
    assert not hasattr(_harness, "assumption_c")  # imported where a piece is given only


def test_a_users_system_with_a_scene_runs_through_the_cached_steps(tmp_path, monkeypatch):
    """A system from a file with a scene of its own (``unicycle.py:build_kart``, scene
    ``kart``) and the user's perception model: the data and perceive steps of ``explorer
    run`` render its scene and run its model (nothing looked up by the system's name), and
    the later steps are wired to its definition."""
    from explorer.samples import read_samples

    monkeypatch.setenv("EXPLORER_SCENES", str(TESTS / "user_systems" / "scenes"))
    adapter = tmp_path / "steady.py"
    adapter.write_text("import numpy as np\n"
                       "def make():\n"
                       "    return lambda images: np.zeros((len(images), 2))\n")
    spec = f"{UNICYCLE}:build_kart"
    scale = get_scale(spec, "ci", {"data_partition": "1x1", "partitions": ("1x1",),
                                   "train_per_cell": 3, "test_per_cell": 2, "cbmc_cells": 0})
    steps = CachedSteps(spec, scale, tmp_path / "steps", jobs=1, model=f"{adapter}:make")
    samples = steps.perceive(steps.train_data(), "train")
    table, manifest = read_samples(samples.path("samples"))
    assert manifest["system"] == "kart" and len(table) == 3
    assert np.array_equal(table.percepts(), np.zeros((3, 2)))
    assert manifest["perception"]["model"]["kind"] == "python"


def test_training_and_perceive_read_the_systems_perception(tmp_path, monkeypatch):
    """``explorer train`` of a user's system trains the shipped CNN its System.perception
    names (files named by that CNN); one that names none is refused in one line, and
    ``explorer perceive`` of it takes --model instead of refusing for want of a shipped CNN."""
    from explorer.cli._common import perception_system
    from explorer.errors import ExplorerError
    from explorer.perception.train import load_config

    monkeypatch.setenv("EXPLORER_SCENES", str(TESTS / "user_systems" / "scenes"))
    kart = f"{UNICYCLE}:build_kart"
    with pytest.raises(ExplorerError, match="no perception training for 'kart'"):
        load_config(kart)
    assert perception_system(kart, "explorer perceive", "mine.py:make") == kart
    with pytest.raises(ExplorerError, match="give --model"):
        perception_system(kart, "explorer perceive")
    lanes = tmp_path / "lanes.py"
    lanes.write_text(UNICYCLE.read_text().replace(
        '_unicycle("kart", scene="kart")', '_unicycle("kart", scene="kart", perception="gem")'
    ).replace("def _unicycle(name: str, scene: str | None) -> System:",
              "def _unicycle(name: str, scene: str | None, perception=None) -> System:"
    ).replace("        perception=None,\n", "        perception=perception,\n"))
    config = load_config(f"{lanes}:build_kart")
    assert config["system"] == "gem" and config["model"]["kind"] == "lanenet"


def test_explorer_run_of_a_users_system_is_wired_to_its_definition(keys_only, tmp_path,
                                                                    monkeypatch):
    """``run_pipeline`` of the kart with the user's model (steps' builds left out but the
    closed loop's): its folder is named by the system, its real loop runs in the first
    environment of the kart's scene with the user's model, no key holds a path."""
    from explorer.closedloop import runner

    monkeypatch.setenv("EXPLORER_SCENES", str(TESTS / "user_systems" / "scenes"))
    adapter = tmp_path / "steady.py"
    adapter.write_text("import numpy as np\n"
                       "def make():\n"
                       "    return lambda images: np.zeros((len(images), 2))\n")
    seen = []
    monkeypatch.setattr(runner, "run_loops",
                        lambda abstraction, config, out, **kw: seen.append(config))
    fake = keys_only(build=("closed-loop",))
    summary = pipeline_run.run_pipeline(f"{UNICYCLE}:build_kart", "ci", root=tmp_path,
                                        jobs=1, model=f"{adapter}:make")
    assert summary["system"] == "kart" and Path(summary["report"]).parent.name == "kart-ci"
    assert [(c.env, c.model) for c in seen] == [(("road=2lane",), f"{adapter}:make")]
    for name, configs in fake.configs.items():
        if name != "report":  # the report's key lists its abstractions' files
            assert str(TESTS) not in json.dumps(configs) and str(tmp_path) not in \
                json.dumps(configs), name
