"""Your own perception model: ONNX, TorchScript and Python adapters give the shipped CNN's
percepts, the records that identify them, and one-line errors for broken models."""

from __future__ import annotations

import json
import pickle
import textwrap

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

from explorer.cli import main as cli_main
from explorer.errors import ExplorerError
from explorer.perception.check import check_model
from explorer.perception.export import add_output_bias, export_onnx, export_torchscript
from explorer.perception.models import load_model, resolve
from explorer.scene import load_scene
from explorer.systems import get_system

N_IMAGES = 50  # enough to compare exports image by image; the renders are the test's cost


@pytest.fixture(scope="module")
def gem_images():
    """50 freshly rendered GEM camera images over the domain, in two environments."""
    system, scene = get_system("gem"), load_scene("gem")
    rng = np.random.default_rng(2024)
    states = np.column_stack([rng.uniform(*system.x_range, N_IMAGES),
                              rng.uniform(*system.domain["y"], N_IMAGES),
                              rng.uniform(*system.domain["theta"], N_IMAGES)])
    labels = scene.space.labels()[:2]
    return np.stack([scene.render(tuple(s), labels[k % 2], 300 + k)
                     for k, s in enumerate(states)])


@pytest.fixture(scope="module")
def shipped(gem_images):
    model = load_model("gem")
    return model.perceive(gem_images)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("models")
    return {"onnx": export_onnx("gem", folder / "gem.onnx"),
            "torchscript": export_torchscript("gem", folder / "gem.pt")}


@pytest.mark.parametrize("kind", ["onnx", "torchscript"])
def test_exported_model_gives_the_torch_percepts(kind, exported, gem_images, shipped):
    model = load_model("gem", str(exported[kind]))
    z, flags = model.perceive(gem_images)
    z0, flags0 = shipped
    assert (flags == flags0).all() and (flags0 == 0).mean() > 0.8
    ok = flags0 == 0
    assert np.abs(z[ok] - z0[ok]).max() <= 1e-5
    record = model.record
    assert record["kind"] == kind and record["output"] == "lane_logits"
    assert record["input"]["width"] == 256 and record["input"]["height"] == 96
    assert record["sha256"] == resolve("gem", str(exported[kind])).record()["sha256"]


def test_python_adapters_file_and_module(tmp_path, monkeypatch, gem_images, shipped):
    code = textwrap.dedent("""
        from explorer.perception import load_pipeline

        def make(system):
            pipe = load_pipeline(system)
            return lambda images: pipe.perceive(images)[0]   # NaN rows: no percept
    """)
    (tmp_path / "my_adapter.py").write_text(code)
    monkeypatch.syspath_prepend(str(tmp_path))
    images = gem_images[:10]
    z0 = shipped[0][:10]
    for spec in (f"{tmp_path / 'my_adapter.py'}:make", "my_adapter:make"):
        model = load_model("gem", spec)
        z, flags = model.perceive(images, batch_size=4)  # several batches, joined
        np.testing.assert_array_equal(z, z0)
        assert ((flags != 0) == np.isnan(z0).any(axis=1)).all()
        assert model.record["kind"] == "python"
        assert model.record["sha256"] == resolve("gem", spec).record()["sha256"]


def test_shipped_models_are_registry_entries():
    assert resolve("gem").record() == resolve("gem", "lanenet").record()
    assert resolve("agbot").record()["source"] == "resnet"
    with pytest.raises(ExplorerError, match="agbot's shipped CNN"):
        resolve("gem", "resnet")
    with pytest.raises(ExplorerError, match="expected a shipped model"):
        resolve("gem", "nonsense")
    with pytest.raises(ExplorerError, match="--weights"):
        resolve("gem", "x.py:make", weights="somewhere")


def _adapter(tmp_path, body: str, name: str = "bad") -> str:
    path = tmp_path / f"{name}.py"
    path.write_text("import numpy as np\n\n\ndef make():\n" + textwrap.indent(body, "    "))
    return f"{path}:make"


BAD_ADAPTERS = {
    "shape": ("return lambda images: np.zeros((len(images), 3))", "shape"),
    "dtype": ("return lambda images: np.zeros((len(images), 2), dtype=np.int64)", "int64"),
    "raises": ("def f(images):\n    raise ValueError('weights missing')\nreturn f",
               "raised ValueError: weights missing"),
    "size": (("def f(images):\n    if images.shape[1:3] != (224, 224):\n"
              "        raise ValueError(f'expects 224x224 images, got {images.shape}')\n"
              "    return np.zeros((len(images), 2))\nreturn f"), "expects 224x224"),
    "nan": ("return lambda images: np.full((len(images), 2), np.nan)", "every percept is NaN"),
    "degrees": ("return lambda images: np.tile([0.0, 20.0], (len(images), 1))", "radians"),
    "centimetres": ("return lambda images: np.tile([150.0, 0.0], (len(images), 1))", "metres"),
}


@pytest.mark.parametrize("case", sorted(BAD_ADAPTERS))
def test_bad_python_models_are_one_line_errors(case, tmp_path):
    body, message = BAD_ADAPTERS[case]
    model = load_model("gem", _adapter(tmp_path, body))
    with pytest.raises(ExplorerError, match=message) as caught:
        check_model(model, "gem", count=3)
    assert "\n" not in str(caught.value)


def test_onnx_that_needs_another_input_size(tmp_path, exported):
    described = json.loads(exported["onnx"].with_suffix(".json").read_text())
    described["input"].update(width=224, height=224)
    with pytest.raises(ExplorerError, match="expects input") as caught:
        load_model("gem", str(exported["onnx"]), config=json.dumps(described))
    assert "\n" not in str(caught.value)
    missing = tmp_path / "alone.onnx"
    missing.write_bytes(exported["onnx"].read_bytes())
    with pytest.raises(ExplorerError, match="needs a description"):
        resolve("gem", str(missing))


def test_pickles_given_as_pt_are_refused(tmp_path):
    state = tmp_path / "state.pt"
    torch.save({"w": torch.zeros(2)}, state)  # a state_dict: a zip holding a pickle
    plain = tmp_path / "plain.pt"
    plain.write_bytes(pickle.dumps({"w": [0.0, 1.0]}))
    for path, message in ((state, "torch.save pickle"), (plain, "Python pickle")):
        with pytest.raises(ExplorerError, match=message) as caught:
            resolve("gem", str(path))
        assert "\n" not in str(caught.value) and "never loads pickles" in str(caught.value)


def test_perceive_command_records_the_model(tmp_path, exported, capsys):
    data, out = tmp_path / "data", tmp_path / "z"
    assert cli_main(["data", "gem", "--partition", "2x2", "--per-cell", "2", "--split", "test",
                     "--seed", "4", "--out", str(data), "--quiet", "--jobs", "1"]) == 0
    biased = add_output_bias(exported["onnx"], tmp_path / "biased.onnx", 2.0)
    assert cli_main(["perceive", "gem", "--data", str(data), "--out", str(out), "--model",
                     str(biased), "--jobs", "1", "--quiet"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    record = manifest["perception"]["model"]
    assert record["kind"] == "onnx" and record["source"] == str(biased.resolve())
    assert record["sha256"] == resolve("gem", str(biased)).record()["sha256"]
    assert record["sha256"] != resolve("gem", str(exported["onnx"])).record()["sha256"]
    bad = _adapter(tmp_path, "return lambda images: np.zeros((len(images), 3))")
    capsys.readouterr()
    assert cli_main(["perceive", "gem", "--data", str(data), "--out", str(tmp_path / "bad"),
                     "--model", bad, "--jobs", "1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("explorer perceive: error:") and "returned shape (6, 3)" in err
    assert len(err.splitlines()) == 1


def test_agbot_onnx_regression_and_an_output_bias(tmp_path):
    """The ResNet-style regression as ONNX (``percepts`` output, normalised targets): the
    shipped percepts, and an output bias that moves d by bias x the target scale."""
    exported = export_onnx("agbot", tmp_path / "agbot.onnx")
    biased = add_output_bias(exported, tmp_path / "agbot-bias.onnx", [0.5, 0.0])
    scene = load_scene("agbot")
    env = scene.space.labels()[0]
    images = np.stack([scene.render((5.0, y, t), env, k)
                       for k, (y, t) in enumerate([(0.0, 0.0), (0.1, 0.2), (-0.1, -0.3)])])
    z0, _ = load_model("agbot").perceive(images)
    z1, _ = load_model("agbot", str(exported)).perceive(images)
    z2, _ = load_model("agbot", str(biased)).perceive(images)
    assert np.abs(z1 - z0).max() <= 1e-5
    scale = json.loads(exported.with_suffix(".json").read_text())["targets"]["scale"]
    np.testing.assert_allclose(z2 - z1, np.tile([0.5 * scale[0], 0.0], (3, 1)), atol=1e-5)


def test_study_with_another_model_reuses_the_data_only(tmp_path):
    """The cached steps (``Study`` over ``explorer.pipeline.run.CachedSteps``) at a 1x1 grid:
    a biased adapter reuses the rendered data, and perception, abstraction and precision
    are its own (A, b and the record differ)."""
    from pathlib import Path

    from explorer.ui.study import Study

    adapter = Path(__file__).resolve().parent / "models" / "biased_lanenet.py"
    overrides = {"data_partition": "1x1", "partitions": ("1x1",), "train_per_cell": 12,
                 "test_per_cell": 4, "cbmc_cells": 0}
    docs, made = {}, {}
    for label, model in (("shipped", None), ("biased", f"{adapter}:make")):
        study = Study("agbot", "ci", root=tmp_path, jobs=1, progress=False,
                      overrides=overrides, model=model)
        docs[label] = study.abstraction("1x1", "V1")
        made[label] = {r.folder.name: r.cached for r in study._results.values()}
    assert made["biased"] and all(cached == name.startswith("data")
                                  for name, cached in made["biased"].items()), made
    shipped, biased = docs["shipped"]["cells"][0], docs["biased"]["cells"][0]
    assert np.abs(np.subtract(shipped["A"], biased["A"])).max() > 0.01
    assert np.abs(np.subtract(shipped["b"], biased["b"])).max() > 0.01
    assert docs["shipped"]["perception"]["kind"] == "shipped"
    assert docs["biased"]["perception"]["kind"] == "python"
