"""The samples table and its files (explorer.samples), and the environment label helpers."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from explorer.errors import ExplorerError
from explorer.samples import (
    COLUMNS,
    Samples,
    SamplesError,
    concat,
    read_manifest,
    read_samples,
    write_npz,
    write_samples,
)
from explorer.scene import env_matches, format_env, parse_env, parse_selection


def table(n: int = 6, split: str = "train") -> Samples:
    rng = np.random.default_rng(0)
    envs = ["road=2lane,light=day", "road=4lane,light=dawn", "road=2lane,light=dawn"]
    y = rng.uniform(-1, 1, n)
    theta = rng.uniform(-0.2, 0.2, n)
    return Samples.from_columns(
        split=split,
        cell=[f"{k % 2}_0" for k in range(n)],
        x=rng.uniform(0, 40, n),
        y=y,
        theta=theta,
        env=[envs[k % 3] for k in range(n)],
        d_true=-y,
        psi_true=-theta,
        seed=np.arange(n),
    )


def test_defaults_and_dtypes():
    t = table()
    assert len(t) == 6
    assert np.isnan(t.d).all() and np.isnan(t.psi).all()
    assert (t.flag == 0).all() and t.flag.dtype == np.int32
    assert t.seed.dtype == np.int64 and t.x.dtype == np.float64
    assert t.split.dtype.kind == "U" and t.env.dtype.kind == "U"
    assert t.states().shape == (6, 3) and t.ground_truth().shape == (6, 2)
    assert not t.has_percepts
    row = t.row(0)
    assert set(row) == set(COLUMNS) and isinstance(row["env"], str)
    empty = Samples.empty()
    assert len(empty) == 0


@pytest.mark.parametrize(
    "change, message",
    [
        ({"split": "validation"}, "unknown splits"),
        ({"x": [1.0, 2.0]}, "rows"),
        ({"y": [np.nan] * 6}, "NaN"),
        ({"cell": [""] * 6}, "empty cell"),
        ({"x": ["a"] * 6}, "numeric"),
        ({"colour": [1] * 6}, "unknown sample columns"),
    ],
)
def test_validation(change, message):
    cols = table().columns()
    cols.update(change)
    with pytest.raises(SamplesError, match=message):
        Samples.from_columns(**cols)
    assert issubclass(SamplesError, ExplorerError)


def test_missing_column():
    cols = table().columns()
    del cols["env"]
    with pytest.raises(SamplesError, match="missing"):
        Samples.from_columns(**cols)


def test_select_and_concat():
    t = concat([table(6, "train"), table(4, "test")])
    assert len(t) == 10
    assert len(t.select(split="test")) == 4
    assert set(t.select(env="road=2lane").env.tolist()) == {
        "road=2lane,light=day",
        "road=2lane,light=dawn",
    }
    assert len(t.select(env={"road": "4lane", "light": "dawn"})) == 3
    assert len(t.select(env={"road": ["2lane", "4lane"]})) == 10
    assert len(t.select(env="road=6lane")) == 0
    assert set(t.select(cell="1_0").cell.tolist()) == {"1_0"}
    assert len(t.select(split="train", cell=["0_0", "1_0"], env="light=day")) == 2
    with pytest.raises(SamplesError):
        t.select(split="val")
    assert len(concat([])) == 0


def test_with_percepts():
    t = table()
    p = t.with_percepts(t.d_true + 0.1, t.psi_true, flag=np.ones(6))
    assert p.has_percepts and (p.flag == 1).all()
    assert np.isnan(t.d).all()  # the original is unchanged


def test_write_read_roundtrip_and_bytes(tmp_path):
    t = table()
    m = write_samples(tmp_path / "a", t, {"system": "gem", "seed": 3})
    write_samples(tmp_path / "b", t, {"system": "gem", "seed": 3})
    assert (tmp_path / "a/samples.npz").read_bytes() == (tmp_path / "b/samples.npz").read_bytes()
    assert (tmp_path / "a/manifest.json").read_bytes() == (
        tmp_path / "b/manifest.json"
    ).read_bytes()
    back, manifest = read_samples(tmp_path / "a")
    assert manifest == m and manifest["system"] == "gem" and manifest["status"] == "complete"
    assert manifest["counts"]["samples"] == 6
    for name in COLUMNS:
        np.testing.assert_array_equal(getattr(back, name), getattr(t, name))
    # a plain np.load with pickles refused reads it too
    with np.load(tmp_path / "a/samples.npz", allow_pickle=False) as data:
        assert set(data.files) == set(COLUMNS)


def test_read_errors(tmp_path):
    with pytest.raises(SamplesError, match="no dataset folder"):
        read_samples(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SamplesError, match="no manifest.json"):
        read_samples(tmp_path / "empty")
    folder = tmp_path / "ds"
    write_samples(folder, table(), {})
    # corrupt table: fails the content hash
    data = bytearray((folder / "samples.npz").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (folder / "samples.npz").write_bytes(bytes(data))
    with pytest.raises(SamplesError, match="content hash"):
        read_samples(folder)
    # truncated table without a hash check: still a clear error
    (folder / "samples.npz").write_bytes(bytes(data[:100]))
    with pytest.raises(SamplesError, match="corrupt"):
        read_samples(folder, verify=False)
    # corrupt or incomplete manifest
    (folder / "manifest.json").write_text("{not json")
    with pytest.raises(SamplesError, match="corrupt"):
        read_manifest(folder)
    (folder / "manifest.json").write_text(json.dumps({"status": "incomplete"}))
    with pytest.raises(SamplesError, match="incomplete"):
        read_samples(folder)


def test_npz_writer_refuses_objects_and_is_deterministic(tmp_path):
    with pytest.raises(SamplesError, match="pickle"):
        write_npz(tmp_path / "x.npz", {"a": np.array([{}, 1], dtype=object)})
    h1 = write_npz(tmp_path / "a.npz", {"a": np.arange(5)}, compress=True)
    h2 = write_npz(tmp_path / "b.npz", {"a": np.arange(5)}, compress=True)
    assert h1 == h2
    with zipfile.ZipFile(tmp_path / "a.npz") as z:
        assert z.infolist()[0].date_time == (1980, 1, 1, 0, 0, 0)
    assert not list(tmp_path.glob(".*.tmp"))


def test_env_label_helpers():
    assert parse_env("road=2lane,light=day") == {"road": "2lane", "light": "day"}
    assert format_env({"road": "2lane", "light": "day"}) == "road=2lane,light=day"
    assert format_env({"light": "day", "road": "2lane"}, ["road", "light"]) == (
        "road=2lane,light=day"
    )
    for bad in ["", "road", "road=", "road=2lane,road=4lane", "ro ad=x", "a=b;c"]:
        with pytest.raises(ExplorerError):
            parse_env(bad)
    with pytest.raises(ExplorerError):
        format_env({"road": "2lane"}, ["road", "light"])
    assert parse_selection("road=2lane|4lane,light=day") == {
        "road": ("2lane", "4lane"),
        "light": ("day",),
    }
    assert parse_selection(["road=2lane", "light=dawn"]) == {"road": ("2lane",), "light": ("dawn",)}
    assert parse_selection(None) == {}
    with pytest.raises(ExplorerError):
        parse_selection("road")
    assert env_matches("road=2lane,light=day", {"road": "2lane"})
    assert not env_matches("road=2lane,light=day", {"road": ["4lane", "6lane"]})
