"""Content-addressed pipeline steps: cache hits, resume after a kill, new keys on change."""

from __future__ import annotations

import pytest

from explorer.pipeline.cache import run_step


def test_second_run_is_a_cache_hit(tmp_path):
    calls = []

    def build(folder):
        calls.append(folder)
        (folder / "out.txt").write_text("hello")

    first = run_step(tmp_path, "data", {"n": 3}, [], build)
    second = run_step(tmp_path, "data", {"n": 3}, [], build)
    assert not first.cached and second.cached
    assert len(calls) == 1
    assert second.folder == first.folder
    assert (second.folder / "out.txt").read_text() == "hello"


def test_changed_config_or_upstream_gets_a_new_folder(tmp_path):
    build = lambda folder: (folder / "x").write_text("x")
    a = run_step(tmp_path, "data", {"n": 3}, [], build)
    b = run_step(tmp_path, "data", {"n": 4}, [], build)
    c = run_step(tmp_path, "abstract", {"p": "8x5"}, [a], build)
    d = run_step(tmp_path, "abstract", {"p": "8x5"}, [b], build)
    assert len({a.folder, b.folder}) == 2
    assert c.key != d.key and a.folder.exists()


def test_interrupted_step_resumes_in_its_partial_folder(tmp_path):
    def killed(folder):
        (folder / "cell_0.npz").write_text("done")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_step(tmp_path, "data", {"n": 2}, [], killed)
    assert not list(tmp_path.glob("data-*/step.json"))  # nothing claims to be complete

    seen = []

    def resumed(folder):
        seen.extend(sorted(p.name for p in folder.iterdir()))
        (folder / "cell_1.npz").write_text("done")

    result = run_step(tmp_path, "data", {"n": 2}, [], resumed)
    assert seen == ["cell_0.npz"]  # the earlier work is handed back, not redone
    assert sorted(p.name for p in result.folder.iterdir()) == ["cell_0.npz", "cell_1.npz", "step.json"]


def test_test_set_data_steps_render_no_thumbnails(tmp_path):
    """A test set's images are rendered where they are perceived: its data step renders
    nothing (no thumbnails) and keeps the key it had when it made thumbnails."""
    from explorer.pipeline.cache import step_key
    from explorer.pipeline.run import CachedSteps
    from explorer.pipeline.scales import get_scale
    from explorer.samples import read_manifest
    from explorer.systems import definition_hash, get_system

    scale = get_scale("agbot", "ci", {"data_partition": "1x1", "test_per_cell": 2})
    steps = CachedSteps("agbot", scale, tmp_path)
    test = steps.test_data(scale.test_sets[0])
    data = test.path("data")
    assert not (data / "thumbs").exists()
    manifest = read_manifest(data)
    assert manifest["config"]["thumbnails"] == 0 and manifest["counts"]["samples"] == 2
    # the key: the step's configuration, which never named thumbnails
    config = {"system": "agbot", "definition": definition_hash(get_system("agbot")),
              "partition": "1x1", "split": "test", "per_cell": 2,
              "seed": scale.seed, "env": [], "image_size": None, "images": False}
    assert test.key == step_key("data", config, [])
