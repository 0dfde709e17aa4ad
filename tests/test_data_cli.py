"""``explorer data``: a small run end to end, and every bad input as a clear error."""

from __future__ import annotations

import json

import pytest

from explorer.cli import main
from explorer.samples import read_samples

SMALL = ["--partition", "1x2", "--per-cell", "2", "--image-size", "64x32", "--quiet", "--jobs", "1"]


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(["data", *argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def made(tmp_path, capsys):
    out = tmp_path / "ds"
    code, stdout, _ = run(capsys, "gem", *SMALL, "--env", "road=2lane", "--out", str(out))
    assert code == 0 and "4 samples in 2 cells" in stdout
    return out


def test_cli_run_and_rerun(made, capsys):
    table, manifest = read_samples(made)
    assert set(table.env.tolist()) <= {"road=2lane,light=day", "road=2lane,light=dawn"}
    assert manifest["config"]["env"] == "road=2lane"
    code, stdout, _ = run(capsys, "gem", *SMALL, "--env", "road=2lane", "--out", str(made))
    assert code == 0 and "already complete" in stdout


def snapshot(folder):
    return {
        str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.mark.parametrize(
    "argv, message",
    [
        (["tractor", *SMALL], "unknown system"),
        (["gem", *SMALL, "--env", "road=8lane"], "unknown value road='8lane'"),
        (["gem", *SMALL, "--env", "weather=rain"], "unknown environment parameter 'weather'"),
        (["gem", *SMALL, "--env", "road"], "bad environment filter"),
        (["agbot", *SMALL, "--env", "road=2lane"], "unknown environment parameter 'road'"),
        (["gem", *SMALL, "--partition", "8by10"], "bad partition spec"),
        (["gem", *SMALL, "--partition", "0x10"], "bad partition spec"),
        (["gem", *SMALL, "--per-cell", "0"], "--per-cell must be at least 1"),
        (["gem", *SMALL, "--per-cell", "-3"], "--per-cell must be at least 1"),
        (["gem", *SMALL, "--seed", "-1"], "--seed must be"),
        (["gem", *SMALL, "--jobs", "0"], "--jobs must be at least 1"),
        (["gem", *SMALL, "--thumbnails", "-1"], "thumbnails must be"),
    ],
)
def test_bad_inputs_are_clear_errors(tmp_path, capsys, argv, message):
    out = tmp_path / "never"
    code, _, err = run(capsys, *argv, "--out", str(out))
    assert code == 2
    assert message in err and "Traceback" not in err
    assert not out.exists()


def test_folder_with_another_configuration_is_refused(made, capsys):
    before = snapshot(made)
    code, _, err = run(capsys, "gem", *SMALL, "--out", str(made))  # no env filter now
    assert code == 2 and "another dataset configuration" in err and "env" in err
    code, _, err = run(
        capsys, "gem", *SMALL[:3], "5", *SMALL[4:], "--env", "road=2lane", "--out", str(made)
    )
    assert code == 2 and "per_cell" in err
    assert snapshot(made) == before


def test_foreign_folder_is_refused(tmp_path, capsys):
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "notes.txt").write_text("keep me")
    code, _, err = run(capsys, "gem", *SMALL, "--out", str(folder))
    assert code == 2 and "not a dataset folder" in err
    assert [p.name for p in folder.iterdir()] == ["notes.txt"]
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "manifest.json").write_text("{oops")
    code, _, err = run(capsys, "gem", *SMALL, "--out", str(bad))
    assert code == 2 and "corrupt" in err
    assert (bad / "manifest.json").read_text() == "{oops"
    file = tmp_path / "file"
    file.write_text("x")
    code, _, err = run(capsys, "gem", *SMALL, "--out", str(file))
    assert code == 2 and "not a folder" in err


def test_bad_image_size_is_an_argparse_error(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["data", "gem", "--image-size", "big", "--out", str(tmp_path / "x")])
    assert "WIDTHxHEIGHT" in capsys.readouterr().err


def test_manifest_is_plain_json(made):
    manifest = json.loads((made / "manifest.json").read_text())
    assert manifest["format"] == "explorer.dataset/1"
    assert manifest["scene"]["spec"] == "scenes/gem.json"
    assert manifest["partition"]["shape"] == [1, 2]
