"""The envelope and the corner witnesses in front of users: the worst environment per
cell, the cell panel's rows (witnesses first, labelled as a targeted search, kept out of
precision), the envelope map's hover text, the abstraction hash check and the report."""

from __future__ import annotations

import csv
import html
import json

import numpy as np
import pytest
from test_corners import CornerPerception
from test_envelope import abstraction_document, pool_samples

from explorer.abstraction.model import write_abstraction
from explorer.cli import main as cli_main
from explorer.envelope import EnvelopeConfig, run_envelope
from explorer.envelope.corners import CornersConfig, run_corners
from explorer.envelope.worst import worst_by_cell
from explorer.errors import ExplorerError
from explorer.samples import write_samples
from explorer.systems import get_system, system_record
from explorer.ui.panel import CellExplorer


class ImagedPerception(CornerPerception):
    """CornerPerception with a grey picture per render (so the witness has a stored image)."""

    def sense(self, states, env, seeds, jitter):
        z, flags, _ = super().sense(states, env, seeds, jitter)
        return z, flags, np.full((len(states), 24, 32, 3), 90, np.uint8)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A 2x3 AgBot abstraction of known precision per cell, its pool, the envelope of the
    pool (``--pool``: nothing rendered) and a corner search of cell (1, 2)."""
    folder = tmp_path_factory.mktemp("evidence")
    write_abstraction(folder / "abstraction.json", abstraction_document())
    write_samples(folder / "pool", pool_samples(per_pair=200),
                  {"system": "agbot", "system_record": system_record(get_system("agbot"))})
    run_envelope(folder / "abstraction.json", folder / "pool", folder / "envelope",
                 EnvelopeConfig(batch=40, budget=200), progress=False)
    run_corners(folder / "abstraction.json", folder / "corners",
                CornersConfig(budget=12, patience=0), envs=["field=baby"], cells=["1,2"],
                sensor=ImagedPerception(0.6))
    return folder


def explorer(study, **kwargs):
    return CellExplorer(study / "abstraction.json", {"pool": study / "pool"}, images=False,
                        trajectory_mode="off", **kwargs)


def test_the_worst_environment_is_the_imprecise_one_then_the_lowest_share():
    def pair(cell, env, decision, images, inside):
        return {"cell": cell, "environment": env, "decision": decision, "images": images,
                "inside": inside, "lower": 0.0, "upper": 1.0}

    rows = [pair("0,0", "a", "precise", 10, 10), pair("0,0", "b", "imprecise", 10, 8),
            pair("0,0", "c", "imprecise", 10, 5), pair("0,1", "a", "precise", 40, 39),
            pair("0,1", "b", "undecided", 40, 39), pair("0,1", "c", "undecided", 0, 0),
            pair("0,2", "a", "no ball", 0, 0), pair("0,3", "a", "undecided", 0, 0)]
    cells = {c["cell"]: c for c in worst_by_cell(rows)}
    assert (cells["0,0"]["environment"], cells["0,0"]["share"]) == ("c", 0.5)
    assert cells["0,0"]["imprecise"] == ["b", "c"]
    # undecided before precise at the same share; a pair without images measured nothing
    assert cells["0,1"]["environment"] == "b"
    assert cells["0,2"]["environment"] is None and cells["0,2"]["decision"] == "no ball"
    assert cells["0,3"]["environment"] is None and cells["0,3"]["decision"] == "undecided"


def test_envelope_files_name_each_cells_worst_environment(study):
    document = json.loads((study / "envelope" / "envelope.json").read_text())
    cells = {c["cell"]: c for c in document["cells"]}
    assert len(cells) == 6 and cells["0,1"]["decision"] == "imprecise"  # 60 % everywhere
    assert cells["0,2"]["environment"] is None
    with open(study / "envelope" / "envelope.csv", newline="") as handle:
        table = list(csv.DictReader(handle))
    marked = {(r["cell"], r["environment"]) for r in table if r["worst"] == "True"}
    assert marked == {(c["cell"], c["environment"]) for c in cells.values()
                      if c["environment"] is not None}


def test_the_panel_shows_witnesses_first_then_the_envelope_rows(study):
    cells = explorer(study, envelope=study / "envelope", corners=study / "corners")
    view = cells.on_cell(1, 2)  # 75 %: imprecise in both environments; searched
    evidence = view.evidence
    assert [row["environment"] for row in evidence.envelope] == ["field=a", "field=b"]
    assert all(row["decision"] == "imprecise" for row in evidence.envelope)
    assert evidence.worst["decision"] == "imprecise"
    (witness,) = evidence.witnesses
    assert witness.environment == "field=baby" and witness.outside and witness.objective > 1
    assert evidence.images[0].shape == (24, 32, 3)  # the stored image, the percept drawn
    page = view.html_table()
    assert page.index("Corner witnesses") < page.index("Operating envelope") \
        < page.index("<details")
    assert "targeted search" in page and "not a uniform sample" in page
    assert "field=baby" in page and f"seed {witness.record['seed']}" not in page  # jitter
    assert "imprecise: " in page and "images inside, interval [" in page
    assert html.escape(evidence.guarantee) in page
    # the witness is counted in no precision number: the pool's share is unchanged
    plain = explorer(study).on_cell(1, 2)
    assert view.precision["pool"].n == plain.precision["pool"].n
    assert view.precision["pool"].value == plain.precision["pool"].value
    # a cell without witnesses shows its envelope rows only
    other = cells.on_cell(0, 0)
    assert other.evidence.witnesses == [] and "Corner witnesses" not in other.html_table()
    assert "precise: " in other.html_table()


def test_an_envelope_of_another_abstraction_is_a_one_line_error(study, tmp_path, capsys):
    document = abstraction_document()
    document["cells"][0]["radius"] = 0.2
    write_abstraction(tmp_path / "abstraction.json", document)
    for option in ({"envelope": study / "envelope"}, {"corners": study / "corners"}):
        with pytest.raises(ExplorerError, match="of another abstraction") as error:
            CellExplorer(tmp_path / "abstraction.json", images=False, **option)
        assert "\n" not in str(error.value)
    with pytest.raises(ExplorerError, match="from its file"):
        CellExplorer(abstraction_document(), images=False, envelope=study / "envelope")
    with pytest.raises(ExplorerError, match="no envelope.json"):
        CellExplorer(study / "abstraction.json", images=False, envelope=tmp_path)
    # the same from explorer view, before any viewer starts
    assert cli_main(["view", str(tmp_path / "abstraction.json"), "--images", "none",
                     "--envelope", str(study / "envelope"), "--seconds", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "is of another abstraction" in err and len(err.splitlines()) == 1, err


def test_the_app_shows_witnesses_first_and_the_envelope_map_hovers_and_clicks(study):
    from explorer.ui import ExplorerApp
    from explorer.ui.envelope_widget import WORST

    cells = explorer(study, envelope=study / "envelope", corners=study / "corners")
    app = ExplorerApp(cells, start=(1, 2))
    try:
        assert app.witness_box.layout.display == "flex"
        (item,) = app.witness_images.children
        assert item.children[0].value[:2] == b"\xff\xd8"  # the witness image, as JPEG
        assert "distance / radius" in item.children[1].value
        board = app.envelope_map
        assert app.envelope_choice.options == (WORST, "field=a", "field=b")
        tips = {tuple(c["index"]): c["tip"] for c in board.widget.cells}
        assert tips[(1, 2)].startswith("cell (1, 2): worst field=")
        assert "field=a: imprecise: " in tips[(1, 2)]
        assert "no certified ball" in tips[(0, 2)]
        app.envelope_choice.value = "field=b"  # the map of one environment: its e-values
        tips = {tuple(c["index"]): c["tip"] for c in board.widget.cells}
        row = next(r for r in cells.evidence.envelope_rows((1, 2))
                   if r["environment"] == "field=b")
        assert f"{row['inside']} of {row['images']} images inside" in tips[(1, 2)]
        assert "e-value precise" in tips[(1, 2)] and "interval [" in tips[(1, 2)]
        assert cells.evidence.guarantee in html.unescape(app.envelope_text.value)
        board.press(*board.pixel_of(0, 0))  # a click on the envelope map inspects the cell
        assert cells.current.index == (0, 0)
        assert app.witness_box.layout.display == "none" and "Operating envelope" \
            in app.numbers.value
    finally:
        app.close()


def test_the_report_holds_the_envelope_maps_the_sentence_and_the_witnesses(study, tmp_path):
    from explorer.ui import write_report

    cells = explorer(study, envelope=study / "envelope", corners=study / "corners")
    page = write_report(cells, tmp_path / "report.html", include_3d=False).read_text()
    # (the cells in detail by default: the witnessed cell first, then by precision)
    assert "<h2>Operating envelope</h2>" in page
    assert html.escape(cells.evidence.guarantee) in page
    assert "alt='envelope: the worst environment per cell'" in page
    assert "alt='envelope field=a'" in page and "alt='envelope field=b'" in page
    # the witnessed cell is shown in detail, its witness image first
    detail = page[page.index("<h2>Cell (1, 2)</h2>"):]
    assert detail.index("Corner witnesses") < detail.index("corner witness 1, field=baby")
    plain = write_report(explorer(study), tmp_path / "plain.html", cells=[(0, 0)],
                         include_3d=False)
    assert "Operating envelope" not in plain.read_text()


def test_the_viewer_panel_shows_the_witness_and_the_envelope_rows(study):
    from test_ui import _free_port

    from explorer.ui.viewer3d import Viewer3D

    cells = explorer(study, envelope=study / "envelope", corners=study / "corners")
    with Viewer3D("agbot", explorer=cells, port=_free_port()) as viewer:
        cells.on_cell(1, 2)
        text = viewer._evidence_md.content
        assert text.index("**Corner witnesses**") < text.index("**Operating envelope**")
        assert "targeted search" in text and "| field=a | imprecise: " in text
        assert viewer._witness_image.visible
        cells.on_cell(0, 0)
        assert not viewer._witness_image.visible
        assert "Corner witnesses" not in viewer._evidence_md.content
