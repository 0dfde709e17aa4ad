"""The data generator: labels, cells, determinism, re-rendering, resuming."""

from __future__ import annotations

import numpy as np
import pytest

import explorer.data._generate as gen
from explorer.data import DataConfig, generate, iter_images, load_cell_images, rerender
from explorer.partition import uniform_grid
from explorer.samples import SamplesError, read_manifest, read_samples
from explorer.scene import load_scene
from explorer.systems import get_system

GEM = DataConfig(
    "gem", "2x2", per_cell=3, split="train", seed=5, image_size=(128, 64), thumbnails=2
)


def folder_bytes(folder) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


@pytest.fixture(scope="module")
def gem_train(tmp_path_factory):
    out = tmp_path_factory.mktemp("gem") / "train"
    generate(GEM, out, jobs=1, progress=False)
    return out


def test_samples_land_in_their_cells_with_labels(gem_train):
    table, manifest = read_samples(gem_train)
    system = get_system("gem")
    partition = uniform_grid(system.domain, "2x2")
    assert len(table) == 12 and manifest["status"] == "complete"
    assert manifest["counts"]["samples"] == 12 and manifest["per_cell"] == 3
    keys = np.array([c.key for c in partition.cells])
    np.testing.assert_array_equal(keys[partition.locate(table.y, table.theta)], table.cell)
    for key in keys:
        assert (table.cell == key).sum() == 3
    np.testing.assert_allclose(table.ground_truth(), system.ground_truth(table.states()))
    lo, hi = system.x_range
    assert ((table.x >= lo) & (table.x <= hi)).all()
    space = load_scene("gem").space
    for label in table.env:
        space.parse(label)
    assert (table.split == "train").all() and np.isnan(table.d).all()
    assert len(set(table.seed.tolist())) == 12 and (table.seed >= 0).all()
    assert manifest["image_size"] == [128, 64]
    for key in keys:  # thumbnails for every cell: two half-size images side by side
        import cv2

        thumb = cv2.imread(str(gem_train / "thumbs" / f"{key}.png"))
        assert thumb.shape == (32, 128, 3)


def test_stored_images_rerender_exactly(gem_train):
    table, _ = read_samples(gem_train)
    images = load_cell_images(gem_train, "1_0")
    assert images.shape == (3, 64, 128, 3) and images.dtype == np.uint8
    rows = np.nonzero(table.cell == "1_0")[0]
    for k, row in enumerate(rows):
        assert np.array_equal(rerender(gem_train, int(row)), images[k])
    # by record, too (what the UI does on a click)
    assert np.array_equal(rerender(gem_train, table.row(int(rows[1]))), images[1])
    seen = 0
    for part, imgs in iter_images(gem_train, table.select(cell=["0_1", "1_1"])):
        assert len(part) == len(imgs) == 3
        seen += 1
    assert seen == 2


def test_same_bytes_with_two_workers(gem_train, tmp_path):
    generate(GEM, tmp_path / "two", jobs=2, progress=False)
    assert folder_bytes(tmp_path / "two") == folder_bytes(gem_train)


def test_test_split_stores_no_images_and_env_filter(tmp_path):
    config = DataConfig(
        "agbot",
        "2x2",
        per_cell=2,
        split="test",
        seed=1,
        env="field=baby|late",
        image_size=(64, 64),
        thumbnails=1,
    )
    ds = generate(config, tmp_path / "t", jobs=1, progress=False)
    table = ds.samples()
    assert set(table.env.tolist()) <= {"field=baby", "field=late"}
    assert (table.split == "test").all()
    assert not (tmp_path / "t" / "images").exists()
    assert len(list((tmp_path / "t" / "thumbs").glob("*.png"))) == 4
    assert ds.manifest["env_filter"] == "field=baby|late"
    with pytest.raises(Exception, match="no stored images"):
        load_cell_images(tmp_path / "t", "0_0")
    image = rerender(tmp_path / "t", 0)
    assert image.shape == (64, 64, 3)


def test_resume_after_interruption(gem_train, tmp_path, monkeypatch):
    out = tmp_path / "resumed"
    real = gen.render_cell
    calls = []

    def dying(job):
        if len(calls) == 2:
            raise KeyboardInterrupt  # killed while working on the third cell
        calls.append(job["index"])
        return real(job)

    monkeypatch.setattr(gen, "render_cell", dying)
    with pytest.raises(KeyboardInterrupt):
        generate(GEM, out, jobs=1, progress=False)
    assert read_manifest(out)["status"] == "incomplete"
    with pytest.raises(SamplesError, match="incomplete"):
        read_samples(out)
    assert len(list((out / "cells").glob("*.npz"))) == 2
    # leftovers of a kill during a write: a temporary file and a truncated cell file
    (out / "cells" / ".1_1.npz.x1y2.tmp").write_bytes(b"partial")
    first = min((out / "cells").glob("*.npz"))
    kept = sorted((out / "cells").glob("*.npz"))[1]
    kept_mtime = kept.stat().st_mtime_ns
    first.write_bytes(first.read_bytes()[:50])

    counted = []

    def counting(job):
        counted.append(job["index"])
        return real(job)

    monkeypatch.setattr(gen, "render_cell", counting)
    ds = generate(GEM, out, jobs=1, progress=False)
    assert len(counted) == 3  # the two never done, and the truncated one
    assert len(ds.skipped_cells) == 1 and kept.stat().st_mtime_ns == kept_mtime
    assert not list(out.rglob(".*.tmp"))
    assert folder_bytes(out) == folder_bytes(gem_train)
    # and once complete, a re-run renders nothing
    counted.clear()
    ds = generate(GEM, out, jobs=1, progress=False)
    assert counted == [] and ds.rendered_cells == []


def test_sample_seeds_are_distinct_and_stable():
    a = gen.sample_seed(0, "train", (3, 4), 7)
    assert a == gen.sample_seed(0, "train", (3, 4), 7)
    others = {
        gen.sample_seed(0, "test", (3, 4), 7),
        gen.sample_seed(1, "train", (3, 4), 7),
        gen.sample_seed(0, "train", (4, 3), 7),
        gen.sample_seed(0, "train", (3, 4), 8),
        gen.sample_seed(0, "train", (3, 4, 7), 0),
    }
    assert a not in others and len(others) == 5 and 0 <= a < 2**63


def test_same_bytes_on_a_dask_cluster(gem_train, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.Client(
        processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None
    ) as client:
        generate(GEM, tmp_path / "dask", scheduler=client, progress=False)
    assert folder_bytes(tmp_path / "dask") == folder_bytes(gem_train)


def test_an_interrupted_folder_finishes_with_other_thumbnail_settings(tmp_path, monkeypatch):
    """Thumbnails are a view, not data: a folder begun with thumbnails (the test sets of
    earlier versions) is finished without them; another change of the data is refused."""
    config = DataConfig("agbot", "2x2", per_cell=1, split="test", seed=2, image_size=(32, 32),
                        thumbnails=1)
    out = tmp_path / "t"
    real = gen.render_cell

    def dying(job):
        if len(list((out / "cells").glob("*.npz"))) == 2:
            raise KeyboardInterrupt
        return real(job)

    monkeypatch.setattr(gen, "render_cell", dying)
    with pytest.raises(KeyboardInterrupt):
        generate(config, out, jobs=1, progress=False)
    monkeypatch.undo()
    with pytest.raises(Exception, match="another dataset configuration"):
        generate(DataConfig(**{**config.__dict__, "seed": 3}), out, jobs=1, progress=False)
    ds = generate(DataConfig(**{**config.__dict__, "thumbnails": 0}), out, jobs=1,
                  progress=False)
    assert len(ds.skipped_cells) == 2 and len(ds.rendered_cells) == 2
    assert ds.manifest["config"]["thumbnails"] == 0 and ds.manifest["thumbnails"] is None
    fresh = generate(DataConfig(**{**config.__dict__, "thumbnails": 0}), tmp_path / "fresh",
                     jobs=1, progress=False)
    assert ds.samples().columns().keys() == fresh.samples().columns().keys()
    for name, column in ds.samples().columns().items():
        np.testing.assert_array_equal(column, fresh.samples().columns()[name])
