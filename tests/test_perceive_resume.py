"""`explorer perceive` resumes inside its step: a run interrupted midway, started again,
computes only the chunks that were not finished and writes the same table, byte for byte."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("torch")

import explorer.data
from explorer.data import DataConfig, generate
from explorer.perception import infer
from explorer.perception._chunks import CHUNKS_FOLDER
from explorer.samples import SAMPLES_FILE, read_samples


class Interrupted(Exception):
    """Stands for the kill: raised by a chunk's work after some chunks finished."""


def _counting(monkeypatch, module, name, fail_after=None):
    """Wrap ``module.name``: count its calls, raise ``Interrupted`` on call ``fail_after + 1``."""
    calls = []
    real = getattr(module, name)

    def wrapped(*args, **kwargs):
        if fail_after is not None and len(calls) == fail_after:
            raise Interrupted
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapped)
    return calls


# (system, stored images, the function that computes one chunk, chunks in the set)
CASES = {
    "rendered": ("agbot", False, (infer, "render_and_perceive"), 6),
    "stored": ("gem", True, (explorer.data, "load_cell_images"), 4),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_interrupted_perceive_resumes_to_the_same_bytes(case, tmp_path, monkeypatch):
    system, stored, (module, name), n_chunks = CASES[case]
    config = DataConfig(system, "2x2", per_cell=3 if not stored else 2,
                        split="train" if stored else "test", seed=3, images=stored,
                        thumbnails=0)
    data = generate(config, tmp_path / "data", progress=False).folder
    kw = {"chunk": 2, "jobs": 1, "progress": False}

    whole = tmp_path / "whole"
    calls = _counting(monkeypatch, module, name)
    infer.perceive_dataset(system, data, whole, **kw)
    assert len(calls) == n_chunks
    monkeypatch.undo()

    resumed = tmp_path / "resumed"
    _counting(monkeypatch, module, name, fail_after=2)
    with pytest.raises(Interrupted):
        infer.perceive_dataset(system, data, resumed, **kw)
    assert len(list((resumed / CHUNKS_FOLDER).glob("*.npz"))) == 2  # the finished chunks
    assert not (resumed / SAMPLES_FILE).exists()
    monkeypatch.undo()

    calls = _counting(monkeypatch, module, name)
    infer.perceive_dataset(system, data, resumed, **kw)
    assert len(calls) == n_chunks - 2  # the two finished chunks were not computed again
    assert (resumed / SAMPLES_FILE).read_bytes() == (whole / SAMPLES_FILE).read_bytes()
    assert not (resumed / CHUNKS_FOLDER).exists()


def test_chunks_of_other_inputs_are_not_reused(tmp_path, monkeypatch):
    """A chunk file is keyed by what decides its percepts: another batch size recomputes."""
    config = DataConfig("agbot", "2x2", per_cell=1, split="test", seed=4, thumbnails=0)
    data = generate(config, tmp_path / "data", progress=False).folder
    out = tmp_path / "out"
    _counting(monkeypatch, infer, "render_and_perceive", fail_after=1)
    with pytest.raises(Interrupted):
        infer.perceive_dataset("agbot", data, out, chunk=2, jobs=1, progress=False)
    monkeypatch.undo()
    calls = _counting(monkeypatch, infer, "render_and_perceive")
    infer.perceive_dataset("agbot", data, out, chunk=2, batch_size=7, jobs=1, progress=False)
    assert len(calls) == 2
    table, _ = read_samples(out)
    assert len(table) == 4 and table.has_percepts


@pytest.mark.slow
def test_a_killed_perceive_process_resumes(tmp_path):
    """SIGKILL an `explorer perceive` process once chunks are written; the re-run keeps
    them and its table is the same bytes as an uninterrupted run's."""
    import os
    import signal
    import subprocess
    import sys
    import time

    # one field: each of the three processes builds one world, not five (0.9 s each)
    config = DataConfig("agbot", "2x2", per_cell=4, split="test", seed=6, thumbnails=0,
                        env="field=baby")
    data = generate(config, tmp_path / "data", progress=False).folder
    killed, whole = tmp_path / "killed", tmp_path / "whole"

    def command(out):
        return [sys.executable, "-m", "explorer.cli", "perceive", "agbot", "--data",
                str(data), "--out", str(out), "--chunk", "2", "--jobs", "1", "--quiet"]

    repo = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(repo)}
    process = subprocess.Popen(command(killed), env=env)
    chunks = killed / CHUNKS_FOLDER
    deadline = time.monotonic() + 600
    while not len(list(chunks.glob("*.npz"))) >= 2 and process.poll() is None:
        assert time.monotonic() < deadline, "no chunk written in 10 minutes"
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    if (killed / SAMPLES_FILE).exists():
        pytest.skip("the run finished before it was killed (a very fast machine)")
    assert 2 <= len(list(chunks.glob("*.npz"))) < 8
    subprocess.run(command(killed), env=env, check=True)
    subprocess.run(command(whole), env=env, check=True)
    assert (killed / SAMPLES_FILE).read_bytes() == (whole / SAMPLES_FILE).read_bytes()
