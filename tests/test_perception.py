"""Perception pipelines: the shipped weights, inference shapes and determinism, input checks,
error bounds on freshly rendered images, `explorer train` (tiny) and `explorer perceive`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from explorer.cli import main as cli_main
from explorer.errors import ExplorerError
from explorer.perception import infer, load_pipeline
from explorer.perception import train as T
from explorer.samples import read_samples
from explorer.scene import load_scene
from explorer.systems import get_system

REPO = Path(__file__).resolve().parents[1]
SYSTEMS = ("gem", "agbot")

# Error bounds of the shipped weights on a small fresh test set (the training report has
# the full held-out table). About 3-4x what the shipped weights reach here (gem: d 0.03 m,
# psi 0.15 deg mean absolute error; agbot: 0.014 m, 0.9 deg), far below what an untrained
# or broken network gives (see test_bounds_catch_a_broken_network).
BOUNDS = {
    "gem": {"d_mae": 0.12, "psi_mae": math.radians(1.0), "flagged": 0.15},
    "agbot": {"d_mae": 0.04, "psi_mae": math.radians(4.0), "flagged": 0.0},
}


def _states(system: str, n: int, seed: int) -> tuple[np.ndarray, list[str]]:
    sysm = get_system(system)
    rng = np.random.default_rng(seed)
    (ylo, yhi), (tlo, thi) = sysm.domain["y"], sysm.domain["theta"]
    states = np.column_stack(
        [rng.uniform(*sysm.x_range, n), rng.uniform(ylo, yhi, n), rng.uniform(tlo, thi, n)]
    )
    labels = load_scene(system).space.labels()
    return states, [labels[k % len(labels)] for k in range(n)]


@pytest.fixture(scope="module")
def rendered():
    """A small fresh test set per system (seeds unlike the training data's)."""
    out = {}
    for system, n in (("gem", 24), ("agbot", 20)):
        scene = load_scene(system)
        states, envs = _states(system, n, seed=12345)
        images = np.stack(
            [scene.render(s, e, 900 + k) for k, (s, e) in enumerate(zip(states, envs))]
        )
        out[system] = (states, envs, images)
    return out


@pytest.fixture(scope="module")
def pipelines():
    return {s: load_pipeline(s) for s in SYSTEMS}


@pytest.mark.parametrize("system", SYSTEMS)
def test_shipped_weights_load_weights_only(system):
    pt, js = infer.weights_paths(system)
    state = torch.load(pt, map_location="cpu", weights_only=True)
    assert isinstance(state, dict) and all(isinstance(v, torch.Tensor) for v in state.values())
    meta = json.loads(js.read_text())
    assert meta["schema"] == infer.WEIGHTS_SCHEMA and meta["system"] == system
    assert meta["sha256"] == infer.file_sha256(pt)
    assert meta["command"].startswith(f"explorer train {system}")
    assert pt.stat().st_size < 4_000_000  # a few MB at most
    for key in ("config", "seed", "evaluation", "timings", "versions", "data"):
        assert key in meta
    model = infer.build_model(meta["model"])
    model.load_state_dict(state)


@pytest.mark.parametrize("system", SYSTEMS)
def test_shapes_and_determinism(system, pipelines, rendered):
    pipe = pipelines[system]
    _, _, images = rendered[system]
    z1, f1 = pipe.perceive(images[:5], batch_size=2)
    z2, f2 = pipe.perceive(images[:5], batch_size=2)
    assert z1.shape == (5, 2) and z1.dtype == np.float64
    assert f1.shape == (5,) and f1.dtype == np.int32
    np.testing.assert_array_equal(z1, z2)
    np.testing.assert_array_equal(f1, f2)
    # a single image is a batch of one
    z, f = pipe.perceive(images[0])
    assert z.shape == (1, 2) and f.shape == (1,)
    # another batch size may round a few marking probabilities differently: near, not equal
    np.testing.assert_allclose(z[0], z1[0], rtol=0, atol=1e-3, equal_nan=True)
    # flagged rows are NaN, others finite
    assert np.isnan(z1[f1 != 0]).all() and np.isfinite(z1[f1 == 0]).all()
    # empty batch
    z, f = pipe.perceive(np.zeros((0,) + pipe.image_shape, np.uint8))
    assert z.shape == (0, 2) and f.shape == (0,)


@pytest.mark.parametrize("system", SYSTEMS)
def test_bad_images_are_clear_errors(system, pipelines):
    pipe = pipelines[system]
    h, w, _ = pipe.image_shape
    with pytest.raises(ExplorerError, match="uint8"):
        pipe.perceive(np.zeros((1, h, w, 3), np.float32))
    with pytest.raises(ExplorerError, match="expects the scene camera"):
        pipe.perceive(np.zeros((1, h // 2, w, 3), np.uint8))
    with pytest.raises(ExplorerError, match="RGB"):
        pipe.perceive(np.zeros((1, h, w, 4), np.uint8))
    with pytest.raises(ExplorerError, match="numpy"):
        pipe.perceive("not an image")


@pytest.mark.parametrize("system", SYSTEMS)
def test_shipped_weights_reach_error_bound(system, pipelines, rendered):
    states, _, images = rendered[system]
    z, flags = pipelines[system].perceive(images)
    truth = get_system(system).ground_truth(states)
    ok = flags == 0
    bound = BOUNDS[system]
    assert (~ok).mean() <= bound["flagged"]
    err = np.abs(z[ok] - truth[ok])
    assert err[:, 0].mean() < bound["d_mae"], err[:, 0].mean()
    assert err[:, 1].mean() < bound["psi_mae"], err[:, 1].mean()
    # the percept follows the truth (not a constant): strong correlation in both
    for col in (0, 1):
        assert np.corrcoef(z[ok, col], truth[ok, col])[0, 1] > 0.8


def test_bounds_catch_a_broken_network(pipelines, rendered):
    """An untrained network of the shipped shape misses the bounds (the test has teeth)."""
    for system in SYSTEMS:
        pipe = pipelines[system]
        torch.manual_seed(0)
        broken = type(pipe)(infer.build_model(pipe.meta["model"]), pipe.meta)
        states, _, images = rendered[system]
        z, flags = broken.perceive(images)
        ok = flags == 0
        truth = get_system(system).ground_truth(states)
        bound = BOUNDS[system]
        missed = (
            ((~ok).mean() > bound["flagged"])
            or not ok.any()
            or (
                np.abs(z[ok] - truth[ok])[:, 0].mean() >= bound["d_mae"]
                or np.abs(z[ok] - truth[ok])[:, 1].mean() >= bound["psi_mae"]
            )
        )
        assert missed, system


def test_load_pipeline_errors(tmp_path):
    with pytest.raises(ExplorerError, match="known"):
        load_pipeline("tractor")
    with pytest.raises(ExplorerError, match="explorer train"):
        load_pipeline("gem", tmp_path)
    pt, js = infer.weights_paths("agbot")
    (tmp_path / "agbot.pt").write_bytes(pt.read_bytes()[:-10])
    (tmp_path / "agbot.json").write_text(js.read_text())
    with pytest.raises(ExplorerError, match="sha256"):
        load_pipeline("agbot", tmp_path)
    # weights trained on images with the far rows supersampled do not read this scene's
    (tmp_path / "agbot.pt").write_bytes(pt.read_bytes())
    meta = json.loads(js.read_text())
    meta["camera"]["supersample"] = {"rows": [0, 56], "factor": 2}
    (tmp_path / "agbot.json").write_text(json.dumps(meta))
    with pytest.raises(ExplorerError, match="render.supersample"):
        load_pipeline("agbot", tmp_path)
    meta["camera"]["supersample"] = None  # recorded as the scene has it: loads
    (tmp_path / "agbot.json").write_text(json.dumps(meta))
    assert load_pipeline("agbot", tmp_path).image_shape == (224, 224, 3)


@pytest.mark.parametrize("system", SYSTEMS)
def test_config_files_match_defaults(system):
    """configs/perception/SYSTEM.json is what `explorer train SYSTEM` uses by default, and
    the shipped weights were trained with it."""
    config = T.load_config(system)
    assert config["source"].endswith(f"configs/perception/{system}.json")
    defaults = {k: v for k, v in T.DEFAULTS[system].items()}
    file_config = {k: v for k, v in config.items() if k not in ("source", "notes")}
    assert file_config == defaults
    shipped = json.loads(infer.weights_paths(system)[1].read_text())["config"]
    assert {k: v for k, v in shipped.items() if k not in ("source", "notes")} == defaults


def test_config_errors(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"system": "gem", "train": {"epocs": 3}}))
    with pytest.raises(ExplorerError, match="epocs"):
        T.load_config("gem", bad)
    bad.write_text(json.dumps({"system": "agbot"}))
    with pytest.raises(ExplorerError, match="agbot"):
        T.load_config("gem", bad)


TRAINING_GROUP = pytest.mark.xdist_group("tiny-training")
"""The tests of the module-scoped training go to one worker, which trains once."""


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    """`explorer train SYSTEM --config tiny` for both systems (seconds each)."""
    base = tmp_path_factory.mktemp("train")
    work = base / "data"  # datasets shared between the runs
    out = {}
    for system in SYSTEMS:
        folder = base / system
        rc = cli_main(
            [
                "train",
                system,
                "--config",
                str(REPO / "configs" / "perception" / f"{system}_tiny.json"),
                "--out",
                str(folder),
                "--work",
                str(work),
                "--quiet",
            ]
        )
        assert rc == 0
        out[system] = folder
    return base, work, out


@TRAINING_GROUP
def test_tiny_training_writes_weights_and_report(tiny_runs):
    _, _, runs = tiny_runs
    for system, folder in runs.items():
        meta = json.loads((folder / f"{system}.json").read_text())
        assert meta["sha256"] == infer.file_sha256(folder / f"{system}.pt")
        for kind in ("loss", "examples", "scatter"):
            assert (folder / f"perception_{system}_{kind}.png").stat().st_size > 1000
        report = json.loads((folder / f"{system}_report.json").read_text())
        assert "all" in report["per_env"]
        for stats in report["per_env"].values():
            assert set(stats) >= {"n", "flagged_rate", "d_mean", "d_std", "psi_mean", "psi_std"}
        pipe = load_pipeline(system, folder)
        assert pipe.meta["seed"] == 0


@TRAINING_GROUP
def test_training_is_seeded(tiny_runs, tmp_path):
    """The same configuration and data give the same weights, bit for bit."""
    _, work, runs = tiny_runs
    rc = cli_main(
        [
            "train",
            "gem",
            "--config",
            str(REPO / "configs/perception/gem_tiny.json"),
            "--out",
            str(tmp_path),
            "--work",
            str(work),
            "--quiet",
        ]
    )
    assert rc == 0
    first = json.loads((runs["gem"] / "gem.json").read_text())["sha256"]
    second = json.loads((tmp_path / "gem.json").read_text())["sha256"]
    assert first == second


@TRAINING_GROUP
def test_perceive_command_fills_the_table(tiny_runs, tmp_path):
    """`explorer perceive` on a test set without images: re-rendered, z and flags filled."""
    _, work, _ = tiny_runs
    tests = sorted(work.glob("agbot-test-*"))
    assert tests, "the tiny run renders a test set"
    out = tmp_path / "perceived"
    rc = cli_main(
        ["perceive", "agbot", "--data", str(tests[0]), "--out", str(out), "--quiet", "--chunk", "2"]
    )
    assert rc == 0
    table, manifest = read_samples(out)
    source, _ = read_samples(tests[0])
    assert len(table) == len(source) and table.has_percepts
    np.testing.assert_array_equal(table.seed, source.seed)
    assert manifest["perception"]["model"]["sha256"] == load_pipeline("agbot").meta["sha256"]
    # the same as perceiving the re-rendered images directly
    from explorer.perception._data import render_images

    z, flags = load_pipeline("agbot").perceive(render_images("agbot", source, progress=False))
    np.testing.assert_allclose(table.percepts(), z, atol=1e-3)
    np.testing.assert_array_equal(table.flag, flags)


@TRAINING_GROUP
def test_perceive_command_reads_stored_images(tiny_runs, tmp_path):
    """`explorer perceive` on a training set: the stored images, cell by cell."""
    _, work, _ = tiny_runs
    train = min(work.glob("gem-train-*"))
    out = tmp_path / "perceived"
    assert cli_main(["perceive", "gem", "--data", str(train), "--out", str(out), "--quiet"]) == 0
    table, manifest = read_samples(out)
    assert manifest["images"] is None and manifest["images_from"] == str(train)
    from explorer.perception._data import load

    _, _, images = load("gem", train, progress=False)
    z, flags = load_pipeline("gem").perceive(images)
    np.testing.assert_array_equal(table.flag, flags)
    np.testing.assert_allclose(table.percepts(), z, atol=1e-3)
    assert ((table.flag != 0) == np.isnan(table.d)).all()
