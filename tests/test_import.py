"""``explorer import``: CSV samples in, checked row by row, into the samples format."""

from __future__ import annotations

import numpy as np
import pytest

from explorer.cli import main as cli_main
from explorer.csv_import import import_csv, read_csv
from explorer.errors import ExplorerError
from explorer.samples import read_samples

HEADER = "split,x,y,theta,env,d_true,psi_true,d,psi\n"
GOOD = [
    "train,1.0,0.1,0.05,road=2lane,-0.1,-0.05,-0.11,-0.04\n",
    "test,2.0,-0.2,-0.1,road=4lane,0.2,0.1,0.21,0.12\n",
    ",3.0,0.0,0.0,any label at all,0.0,0.0,0.01,0.0\n",  # empty split: train
]


def write(tmp_path, lines, header=HEADER, name="s.csv"):
    path = tmp_path / name
    path.write_text(header + "".join(lines))
    return path


def test_good_file_round_trips(tmp_path):
    path = write(tmp_path, GOOD)
    manifest = import_csv(path, "gem", tmp_path / "out", warn=lambda _: None)
    samples, read_manifest = read_samples(tmp_path / "out")
    assert manifest["system"] == "gem" == read_manifest["system"]
    assert samples.split.tolist() == ["train", "test", "train"]
    assert samples.env.tolist()[2] == "any label at all"
    np.testing.assert_allclose(samples.d, [-0.11, 0.21, 0.01])
    assert (samples.seed == -1).all()
    assert all(key.count("_") == 1 for key in samples.cell.tolist())
    assert manifest["source"]["dropped_lines"] == []


def test_missing_split_column_means_train_and_column_order_is_free(tmp_path):
    header = "psi,d,psi_true,d_true,env,theta,y,x\n"
    path = write(tmp_path, ["0.0,0.01,0.0,0.0,e,0.0,0.0,1.0\n"], header=header)
    import_csv(path, "agbot", tmp_path / "out", warn=lambda _: None)
    samples, _ = read_samples(tmp_path / "out")
    assert samples.split.tolist() == ["train"] and samples.d.tolist() == [0.01]


def test_bad_rows_are_reported_with_line_numbers(tmp_path):
    bad = [
        "train,1.0,nan,0.0,e,0,0,0,0\n",           # line 5: NaN
        "train,1.0,0.1,zero,e,0,0,0,0\n",          # line 6: non-numeric
        "train,1.0,1.9,0.0,e,-1.9,0,0,0\n",        # line 7: outside the gem domain (|y| <= 1.2)
        "train,1.0,0.1\n",                         # line 8: missing values
        "valid,1.0,0.1,0.0,e,-0.1,0,0,0\n",        # line 9: unknown split
        "train,1.0,0.1,0.0,e,-0.1,0,0,inf\n",      # line 10: infinite
    ]
    path = write(tmp_path, GOOD + bad)
    parsed = read_csv(path, "gem")
    assert [line for line, _ in parsed.bad] == [5, 6, 7, 8, 9, 10]
    messages = dict(parsed.bad)
    assert "not finite" in messages[5] and "not a number" in messages[6]
    assert "outside the gem domain" in messages[7] and "missing values" in messages[8]
    assert "neither train nor test" in messages[9]
    with pytest.raises(ExplorerError, match="6 bad line"):
        import_csv(path, "gem", tmp_path / "out", warn=lambda _: None)
    assert not (tmp_path / "out").exists()
    warnings = []
    manifest = import_csv(path, "gem", tmp_path / "out", drop_bad=True, warn=warnings.append)
    assert manifest["counts"]["samples"] == 3
    assert manifest["source"]["dropped_lines"] == [5, 6, 7, 8, 9, 10]
    assert any("line 7" in w for w in warnings)


def test_missing_columns_and_empty_files_fail_clearly(tmp_path):
    path = write(tmp_path, ["1.0,0.1\n"], header="x,y\n")
    with pytest.raises(ExplorerError, match="lacks the column"):
        read_csv(path, "gem")
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(ExplorerError, match="empty"):
        read_csv(empty, "gem")
    only_bad = write(tmp_path, ["train,1.0,9.0,0.0,e,0,0,0,0\n"], name="bad.csv")
    with pytest.raises(ExplorerError, match="no usable rows"):
        import_csv(only_bad, "gem", tmp_path / "o", drop_bad=True, warn=lambda _: None)
    with pytest.raises(ExplorerError, match="unknown system"):
        read_csv(only_bad, "tractor")


def test_command_line(tmp_path, capsys):
    path = write(tmp_path, GOOD + ["train,1.0,abc,0.0,e,0,0,0,0\n"])
    assert cli_main(["import", str(path), "--system", "gem", "--out", str(tmp_path / "o")]) == 2
    assert "line 5" in capsys.readouterr().err
    assert cli_main(["import", str(path), "--system", "gem", "--out", str(tmp_path / "o"),
                     "--drop-bad"]) == 0
    assert "3 samples" in capsys.readouterr().out


def test_environment_filters_on_imported_labels_of_either_kind(tmp_path):
    """Imported labels are free text ("a") or name=value pairs; ``explorer precision
    --env`` filters either kind, and a filter that keeps nothing names the labels found."""
    from explorer.abstraction.precision import select_rows

    lines = ["test,1.0,0.1,0.05,a,-0.1,-0.05,-0.11,-0.04\n",
             "test,2.0,-0.2,-0.1,road=4lane,0.2,0.1,0.21,0.12\n"]
    import_csv(write(tmp_path, lines), "gem", tmp_path / "out", warn=lambda _: None)
    samples, _ = read_samples(tmp_path / "out")
    assert select_rows(samples, "test", "road=4lane").env.tolist() == ["road=4lane"]
    assert select_rows(samples, "test", "a").env.tolist() == ["a"]
    assert len(samples.select(split="test", env="road=9lane")) == 0
    with pytest.raises(ExplorerError, match="labels: 'a', 'road=4lane'"):
        select_rows(samples, "test", "road=9lane")
