"""Records name files relative to the run folder or the repository (explorer.recorded_paths),
and ``explorer train`` and the pipeline's train step hand the training such paths, so the
weights' description (``command``, ``config.source``, ``data.folder``, ``test_folder``)
names no folder of one machine."""

from __future__ import annotations

import sys
from pathlib import Path

from explorer.recorded_paths import recorded_command, recorded_path, run_relative
from explorer.tools import PROJECT_ROOT


def test_paths_inside_the_run_folder_become_relative(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    inside = tmp_path / "runs" / "data"
    assert run_relative(inside) == Path("runs/data")
    assert recorded_path(inside) == "runs/data"
    assert recorded_path(tmp_path) == "."
    assert run_relative("already/relative") == Path("already/relative")


def test_a_repository_file_is_recorded_relative_to_the_repository(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a run folder outside the checkout
    config = PROJECT_ROOT / "configs" / "perception" / "gem.json"
    assert recorded_path(config) == "configs/perception/gem.json"
    # to pass on, it stays a path that opens the file from here
    assert run_relative(config) == config


def test_a_folder_outside_both_stays_as_given(tmp_path, monkeypatch):
    run = tmp_path / "run"
    run.mkdir()
    monkeypatch.chdir(run)
    elsewhere = tmp_path / "elsewhere"
    assert run_relative(elsewhere) == elsewhere
    assert recorded_path(elsewhere) == str(elsewhere)


def test_the_command_records_relative_paths_and_quotes_words(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    words = ["gem", "--data", str(tmp_path / "d a"), f"--work={tmp_path / 'w'}", "--quiet"]
    assert recorded_command(words) == "gem --data 'd a' --work=w --quiet"


def test_explorer_train_passes_relative_folders_and_a_repository_source(tmp_path, monkeypatch):
    """The command line's absolute folders inside the run folder reach the training (and so
    the weights' JSON) relative; the default configuration's source is the repository's."""
    from explorer.cli import main as cli_main
    from explorer.perception import train as T

    seen = {}

    def fake_train(config, out_dir, **kwargs):
        seen.update(config=config, out_dir=out_dir, **kwargs)
        return {"parameters": 1, "timings": {"total_s": 0.0}}

    monkeypatch.setattr(T, "train", fake_train)
    monkeypatch.chdir(tmp_path)
    argv = ["train", "gem", "--data", str(tmp_path / "data" / "train"), "--out",
            str(tmp_path / "weights"), "--work", str(tmp_path / "data"), "--quiet"]
    monkeypatch.setattr(sys, "argv", ["explorer", *argv])
    assert cli_main(argv) == 0
    assert seen["config"]["source"] == "configs/perception/gem.json"
    assert seen["command"] == ("explorer train gem --data data/train --out weights "
                               "--work data --quiet")
    assert seen["data_dir"] == Path("data/train") and seen["work_dir"] == Path("data")
    assert seen["out_dir"] == Path("weights") and seen["test_dir"] is None


def test_the_pipelines_train_step_passes_relative_folders(tmp_path, monkeypatch):
    from explorer.perception import train as T
    from explorer.pipeline.cache import StepResult
    from explorer.pipeline.run import CachedSteps
    from explorer.pipeline.scales import get_scale

    seen = {}
    monkeypatch.setattr(T, "train", lambda config, out_dir, **kw: seen.update(
        source=config["source"], out_dir=out_dir, data_dir=kw["data_dir"]))
    monkeypatch.chdir(tmp_path)
    data = StepResult("data", "0" * 16, tmp_path / "steps" / "data-x", False, 0.0)
    step = CachedSteps("gem", get_scale("gem", "ci"), Path("steps")).train(data)
    assert seen["source"] == "configs/perception/gem.json"
    assert seen["data_dir"] == Path("steps/data-x/data")
    assert seen["out_dir"] == Path("steps") / step.folder.name / "weights"
