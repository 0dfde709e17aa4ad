"""Precision per cell and the heatmap; the import -> abstract -> precision command line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from explorer.abstraction.model import read_abstraction, validation_errors
from explorer.abstraction.precision import add_precision, cell_precision, check_name
from explorer.abstraction.synthetic import synthetic_samples
from explorer.cli import main as cli_main
from explorer.errors import ExplorerError
from explorer.report.precision_maps import write_heatmap


@pytest.fixture(scope="module")
def ipopt():
    from explorer.abstraction.radius import require_ipopt
    from explorer.errors import MissingToolError

    try:
        require_ipopt()
    except MissingToolError as error:
        pytest.skip(str(error))


def two_cell_document(radius_left, radius_right):
    """A hand-made agbot abstraction of two cells split at y = 0 (identity centres)."""
    def cell(i, ylo, yhi, radius):
        entry = {
            "index": [i, 0], "key": f"{i}_0",
            "bounds": {"y": [ylo, yhi], "theta": [-0.5235987755982988, 0.5235987755982988]},
            "A": [[1.0, 0.0], [0.0, 1.0]], "b": [0.0, 0.0], "n_train": 100,
            "r2": [0.9, 0.9], "residual_std": [0.01, 0.01], "radius": radius,
            "radius_estimate": radius, "branches": {}, "certificate": None, "precision": {},
        }
        if radius is None:
            entry["reason"] = "test"
        return entry

    return {
        "schema": "explorer.abstraction/1", "system": "agbot", "constants": {"v": 1.0},
        "invariant": "V1", "norm": "l2",
        "partition": {"axes": ["y", "theta"],
                      "domain": {"y": [-0.228, 0.228],
                                 "theta": [-0.5235987755982988, 0.5235987755982988]},
                      "shape": [2, 1], "name": "2x1"},
        "percept_domain": {"d": [-5.0, 5.0], "psi": [-1.5707963267948966, 1.5707963267948966]},
        "cells": [cell(0, -0.228, 0.0, radius_left), cell(1, 0.0, 0.228, radius_right)],
        "precision": {},
    }


def test_precision_counts_pairs_inside_the_ball():
    doc = two_cell_document(0.1, None)
    states = np.array([[0, -0.1, 0.0], [0, -0.1, 0.0], [0, -0.1, 0.0], [0, 0.1, 0.0],
                       [0, 0.0, 0.0], [0, 0.5, 0.0]])  # y = 0 -> right cell; 0.5 -> outside
    zstar = np.column_stack([-states[:, 1], -states[:, 2]])
    z = zstar + np.array([[0.05, 0], [0, 0.099], [0.2, 0], [0, 0], [0, 0], [0, 0]])
    flags = np.array([0, 0, 0, 0, 0, 0])
    per_cell = cell_precision(doc, states, zstar, z, flags)
    assert per_cell[0] == {"value": 2 / 3, "n": 3, "inside": 2}
    assert per_cell[1] == {"value": 0.0, "n": 2, "inside": 0}  # no safe ball
    flags[0] = 1  # a failed perception counts as outside
    assert cell_precision(doc, states, zstar, z, flags)[0]["inside"] == 1
    summary = add_precision(doc, "unit", per_cell, {"split": "test"})
    assert summary["value"] == pytest.approx(2 / 5) and summary["n"] == 5
    assert doc["cells"][0]["precision"]["unit"]["n"] == 3
    assert validation_errors(doc) == []


def test_cells_without_test_pairs_and_inf_radius():
    doc = two_cell_document("inf", 0.1)
    states = np.array([[0, -0.1, 0.0], [0, -0.1, 0.0]])
    zstar = np.column_stack([-states[:, 1], -states[:, 2]])
    z = np.array([[3.0, 1.0], [6.0, 0.0]])  # the second is outside the percept domain
    per_cell = cell_precision(doc, states, zstar, z)
    assert per_cell[0]["value"] == 0.5 and per_cell[1] == {"value": None, "n": 0, "inside": 0}
    with pytest.raises(ExplorerError, match="perceive"):
        cell_precision(doc, states, zstar, np.full((2, 2), np.nan))


@pytest.mark.parametrize("name", ["", "two lanes", "../x", "-a"])
def test_bad_names_are_refused(name):
    with pytest.raises(ExplorerError):
        check_name(name)


def test_heatmap_png(tmp_path):
    doc = two_cell_document(0.1, None)
    add_precision(doc, "t", [{"value": 0.7, "n": 10, "inside": 7},
                             {"value": 0.0, "n": 4, "inside": 0}])
    path = write_heatmap(doc, "t", tmp_path / "heat.png")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


@pytest.mark.ipopt
def test_import_abstract_precision_command_line(tmp_path, capsys, ipopt):
    rows = ["split,x,y,theta,env,d_true,psi_true,d,psi"]
    for split, seed in (("train", 1), ("test", 2)):
        s = synthetic_samples("agbot", 900, A=[[0.95, 0.0], [0.0, 0.9]], b=[0.01, 0.0],
                              noise=(0.03, 0.03), envs=("field=baby", "field=late"),
                              split=split, seed=seed)
        for k in range(len(s)):
            rows.append(f"{split},{s.x[k]},{s.y[k]},{s.theta[k]},{s.env[k]},{s.d_true[k]},"
                        f"{s.psi_true[k]},{s.d[k]},{s.psi[k]}")
    csv = tmp_path / "agbot.csv"
    csv.write_text("\n".join(rows) + "\n")
    out = tmp_path / "abstraction.json"
    assert cli_main(["import", str(csv), "--system", "agbot", "--out", str(tmp_path / "s")]) == 0
    assert cli_main(["abstract", "--samples", str(tmp_path / "s"), "--partition", "3x3",
                     "--starts", "1", "--jobs", "1", "--out", str(out)]) == 0
    doc = read_abstraction(out)
    assert doc["samples"]["hash"].startswith("sha256:")
    assert doc["partition"]["name"] == "3x3" and len(doc["cells"]) == 9
    for name, env in (("all", None), ("baby", "field=baby")):
        args = ["precision", str(out), "--samples", str(tmp_path / "s"), "--name", name,
                "--out", str(tmp_path / f"{name}.png")]
        if env:
            args += ["--env", env]
        assert cli_main(args) == 0
        assert (tmp_path / f"{name}.png").stat().st_size > 5000
    doc = read_abstraction(out)  # validated on read
    assert set(doc["precision"]) == {"all", "baby"}
    assert doc["precision"]["baby"]["n"] < doc["precision"]["all"]["n"]
    for cell in doc["cells"]:
        assert set(cell["precision"]) == {"all", "baby"}
    capsys.readouterr()
    # bad inputs are user errors (exit 2), never tracebacks
    assert cli_main(["abstract", "--samples", str(tmp_path / "s"), "--partition", "3x",
                     "--out", str(tmp_path / "x.json")]) == 2
    assert cli_main(["abstract", "--samples", str(tmp_path / "s"), "--invariant", "V7",
                     "--out", str(tmp_path / "x.json")]) == 2
    assert cli_main(["abstract", "--samples", str(tmp_path / "s"), "--norm", "l9",
                     "--out", str(tmp_path / "x.json")]) == 2
    assert cli_main(["precision", str(out), "--samples", str(tmp_path / "s"), "--name", "x",
                     "--env", "field=none", "--out", str(tmp_path / "x.png")]) == 2
    assert "error" in capsys.readouterr().err
    json.loads(out.read_text())  # the failed runs left the file intact
