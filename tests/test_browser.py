"""Real-browser checks: headless Debian Chromium through Playwright (no browser download).

1. The live viser viewer: a WebGL canvas with non-blank pixels; clicking "Next cell" in its
   panel shows the next cell's numbers.
2. JupyterLab: a notebook run in the browser shows the explorer; clicking a heatmap cell
   outlines it at once (drawn by the page) and fills the panel with that cell's numbers,
   hovering shows the cell's tip while the kernel is busy, and the embedded 3D view draws.

Screenshots go to the test's temporary folder (``EXPLORER_UI_SCREENSHOTS=DIR`` copies them
there as well). Skipped, with the reason, where Chromium or Playwright is missing; the
project's set-up installs both (apt ``chromium``, pip ``playwright``; never
``playwright install``).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from explorer.report.cell_states import ZERO_BAND
from explorer.ui.lab import CHROMIUM, ROOT, run_all, serve_lab, sized_canvas, write_notebook
from explorer.ui.lab import CHROMIUM_ARGS as ARGS
from explorer.ui.lab import free_port as _free_port

playwright_api = pytest.importorskip(
    "playwright.sync_api",
    reason="playwright is not installed (pip install playwright; the "
    "browser is Debian's chromium, no `playwright install`)",
)
if not CHROMIUM.exists():
    pytest.skip(f"{CHROMIUM} not found (apt-get install chromium)", allow_module_level=True)

# one worker runs the module (its tests share one JupyterLab)
pytestmark = [pytest.mark.timeout(420), pytest.mark.xdist_group("browser")]


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


def _debug_screenshot(page, path: Path) -> None:
    """A screenshot kept for people (not a check): on a loaded machine Chromium may take
    longer than a minute to paint a frame with WebGL running, which fails nothing here."""
    try:
        page.screenshot(path=str(path), timeout=30_000)
    except playwright_api.TimeoutError:
        print(f"no screenshot {path.name}: Chromium painted no frame within 30 s")
        return
    _keep(path)


def _keep(path: Path) -> None:
    target = os.environ.get("EXPLORER_UI_SCREENSHOTS")
    if target:
        Path(target).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, Path(target) / path.name)


def _drawn_fraction(png: bytes) -> float:
    """Share of pixels that differ from the image's most common colour."""
    import cv2

    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    flat = image.reshape(-1, 3).astype(np.int32)
    keys = (flat[:, 0] << 16) | (flat[:, 1] << 8) | flat[:, 2]
    values, counts = np.unique(keys, return_counts=True)
    background = values[np.argmax(counts)]
    bg = np.array([(background >> 16) & 255, (background >> 8) & 255, background & 255])
    return float((np.abs(flat - bg).sum(axis=1) > 30).mean())


def _wait_drawn(page, element, path: Path, minimum: float = 0.05, timeout: float = 90.0) -> float:
    """Screenshot the element's box until enough of it is drawn (a clip of the page: an
    element screenshot waits for the element to be 'stable', which a WebGL canvas that
    renders slowly in software may never be)."""
    deadline = time.monotonic() + timeout
    fraction = 0.0
    while time.monotonic() < deadline:
        box = element.bounding_box()
        if not box or box["width"] < 10 or box["height"] < 10:
            time.sleep(1.0)
            continue
        png = page.screenshot(path=str(path), clip=box, timeout=60_000)
        fraction = _drawn_fraction(png)
        if fraction >= minimum:
            break
        time.sleep(1.0)
    _keep(path)
    return fraction


# ----------------------------------------------------------------------------- viser
@pytest.mark.slow  # Chromium and a live viser server
def test_live_viewer_draws_and_follows_clicks(browser, tmp_path):
    from explorer.ui.images import SchematicImages
    from explorer.ui.panel import CellExplorer
    from explorer.ui.synthetic import synthetic_study
    from explorer.ui.viewer3d import Viewer3D

    doc, train, tests = synthetic_study("gem", (8, 5), per_cell_train=30, per_cell_test=20)
    checked = next(c for c in doc["cells"] if c["index"] == [2, 1])
    checked["cbmc"] = {"result": "VERIFIED", "seconds": 2.0, "counterexample": None}
    explorer = CellExplorer(
        doc, tests, train=train, images=SchematicImages("gem", (256, 128)), horizon_s=6.0
    )
    viewer = Viewer3D("gem", explorer=explorer, port=_free_port())
    try:
        explorer.on_cell(2, 1)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(viewer.url)
        canvas = page.locator("canvas").first
        canvas.wait_for(timeout=60_000, state="attached")
        fraction = _wait_drawn(page, canvas, tmp_path / "ui_viewer.png")
        assert fraction > 0.05, f"the WebGL canvas looks blank ({fraction:.3f} drawn)"
        page.get_by_text("Cell (2, 1)").first.wait_for(timeout=30_000)
        # the verdict first: the status line names the checked cell's CBMC verdict
        page.get_by_text("CBMC VERIFIED").first.wait_for(timeout=30_000)
        # at 1280x800 the navigation, the test set and the heatmap are above the fold
        for control in (page.get_by_role("button", name="Next cell"),
                        page.get_by_text("precision heatmap").first):
            box = control.bounding_box()
            assert box is not None and box["y"] + box["height"] <= 800, box
        page.get_by_role("button", name="Next cell").click()
        page.get_by_text("Cell (2, 2)").first.wait_for(timeout=30_000)
        # (2, 2) holds V = 0: its state and the reason, no precision of "0 %"
        assert not explorer.abstraction.cell(2, 2).has_ball
        page.get_by_text(ZERO_BAND).first.wait_for(timeout=30_000)
        status = page.get_by_text("no certified ball").first.inner_text()
        assert "0 %" not in status and "0.0 %" not in status, status
        # the viewer sends a cell's text first, while the explorer's click may still run
        # on the server's thread (on a loaded machine seconds later)
        deadline = time.monotonic() + 30.0
        while explorer.current.index != (2, 2) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert explorer.current.index == (2, 2)
        page.screenshot(path=str(tmp_path / "ui_viewer_next.png"))
        _keep(tmp_path / "ui_viewer_next.png")
        page.close()
    finally:
        viewer.close()


# ----------------------------------------------------------------------------- JupyterLab
@pytest.fixture(scope="module")
def lab_server(tmp_path_factory):
    """One JupyterLab on 127.0.0.1 for the module's notebook tests, serving a copy of
    notebook 03 (outputs never saved back) and the two synthetic notebooks below; each test
    opens its notebook in a workspace of its own."""
    root = tmp_path_factory.mktemp("lab")
    work = root / "lab"
    work.mkdir()
    shutil.copy(ROOT / "notebooks" / "03_bring_your_own.ipynb", work / "byo.ipynb")
    write_notebook(work / "synthetic.ipynb", SYNTHETIC_CELLS)
    assert "perceive=" in CNN_CELLS[0]  # the replacement below found its text
    write_notebook(work / "cnn.ipynb", CNN_CELLS)
    yield from serve_lab(root, work, "byo.ipynb")


@pytest.fixture()
def lab(lab_server):
    return {**lab_server, "url": lab_server["open"]("byo.ipynb")}


def _register_notebook_system(notebook: Path) -> None:
    """Notebook 03 registers its own system in its kernel only; run its defining cell here
    too, so that this process can draw the notebook's heatmap."""
    cells = json.loads(notebook.read_text())["cells"]
    source = next("".join(c["source"]) for c in cells
                  if c["cell_type"] == "code" and "register(" in "".join(c["source"]))
    exec(compile(source, str(notebook), "exec"), {})  # noqa: S102 - the repo's own notebook cell


def _heatmap_fraction(abstraction: Path, cell: tuple[int, int]) -> tuple[float, float]:
    """Where cell's centre lies in the heatmap figure, as fractions of its width and height
    from the top left (the notebook's figure has the same size, dpi and layout)."""
    import matplotlib

    matplotlib.use("Agg")
    from explorer.abstraction.model import Abstraction
    from explorer.ui.heatmap_widget import HeatmapView
    from explorer.ui.model import recorded_samples
    from explorer.ui.panel import CellExplorer

    a = Abstraction.load(abstraction)
    _, tests = recorded_samples(a)
    heat = HeatmapView(CellExplorer(a, tests, images=False))
    x, y = heat.pixel_of(*cell)
    width, height = heat.size
    heat.close()
    return x / width, y / height


@pytest.mark.slow  # Chromium and JupyterLab with a kernel
def test_jupyterlab_notebook_click_fills_the_panel(browser, lab, tmp_path):
    page, app = run_all(browser, lab["url"])
    numbers = app.locator(".explorer-numbers").first
    # The notebook's own programmatic click (cell (2, 3)) ran last; wait for the panel.
    page.locator(".explorer-numbers", has_text="Cell (2, 3)").first.wait_for(timeout=240_000)
    app.scroll_into_view_if_needed()
    _debug_screenshot(page, tmp_path / "ui_lab_ran.png")

    # the notebook keeps its steps in hashed folders; the explorer shows the verified copy
    abstraction = next((lab["studies"] / "byo-ci" / "steps").glob("verify-*/abstraction.json"))
    _register_notebook_system(ROOT / "notebooks" / "03_bring_your_own.ipynb")
    target = (0, 0)
    fx, fy = _heatmap_fraction(abstraction, target)
    box = sized_canvas(app)
    page.mouse.click(box["x"] + fx * box["width"], box["y"] + fy * box["height"])
    page.locator(".explorer-numbers", has_text="Cell (0, 0)").first.wait_for(timeout=60_000)
    assert 'data-cell="0_0"' in numbers.inner_html() or "data-cell='0_0'" in numbers.inner_html()
    _debug_screenshot(page, tmp_path / "ui_lab_clicked.png")
    # Nothing of the panel runs past its box: no scrollbar under the numbers or the images
    # (e.g. a 926 px table in a 360 px box, or 242 px images in 238 px boxes).
    overflow = page.evaluate("""() => [...document.querySelectorAll(
            '.explorer-app .explorer-numbers, .explorer-app .widget-image')]
        .map(e => [e.className, e.scrollWidth, e.clientWidth, e.parentElement.scrollWidth,
                   e.parentElement.clientWidth])""")
    assert overflow
    for name, scroll, client, parent_scroll, parent_client in overflow:
        assert scroll <= client + 1 and parent_scroll <= parent_client + 1, (name, overflow)

    # The 3D view embedded in the notebook draws with WebGL too.
    iframe = page.locator("iframe[title='explorer 3D view']").first
    iframe.scroll_into_view_if_needed()
    frame = page.frame_locator("iframe[title='explorer 3D view']").first
    frame.locator("canvas").first.wait_for(timeout=60_000)
    fraction = _wait_drawn(page, iframe, tmp_path / "ui_lab_viewer.png")
    assert fraction > 0.05, f"the embedded 3D view looks blank ({fraction:.3f} drawn)"
    frame.get_by_text("Cell (0, 0)").first.wait_for(timeout=60_000)
    page.close()


# A synthetic study with two test sets, no images (the outline is what is checked); the
# kernel takes 3 s before it handles a click on cell (0, 0), as a first visit's images
# would (the page must outline the cell and show tips meanwhile).
SLOW_CLICK_S = 3.0
SYNTHETIC_CELLS = [
    ("from explorer.ui import CellExplorer, ExplorerApp\n"
    "from explorer.ui.synthetic import synthetic_study\n"
    "doc, train, tests = synthetic_study('gem', (8, 5), per_cell_train=30, per_cell_test=16, "
    "seed=5)\n"
    "doc['cells'][0]['cbmc'] = {'result': 'VERIFIED', 'seconds': 2.0, 'counterexample': None}\n"
    "explorer = CellExplorer(doc, tests, train=train, images=False, trajectory_mode='off')\n"
    "app = ExplorerApp(explorer, start=(3, 1))\n"
    "app"),
    ("import time\n"
     "on_cell = explorer.on_cell\n"
     "def slow_on_cell(*index, **kwargs):\n"
     f"    time.sleep({SLOW_CLICK_S} if index[:2] == (0, 0) else 0)\n"
     "    return on_cell(*index, **kwargs)\n"
     "explorer.on_cell = slow_on_cell"),
]


# The same with a slow perception in the loop (a second a run at least): its button's busy state.
CNN_CELLS = [
    SYNTHETIC_CELLS[0].replace(
        "explorer = CellExplorer(doc, tests, train=train, images=False, trajectory_mode='off')",
        "import time\n"
        "def perceive(states):\n"
        "    time.sleep(0.1)\n"
        "    return np.column_stack([-states[:, 1], -states[:, 2]])\n"
        "explorer = CellExplorer(doc, tests, train=train, images=False, trajectory_mode='off',"
        " perceive=perceive, horizon_s=1.0)",
    ).replace("from explorer.ui import", "import numpy as np\nfrom explorer.ui import"),
]


@pytest.fixture()
def synthetic_lab(lab_server):
    return {**lab_server, "url": lab_server["open"]("synthetic.ipynb")}


@pytest.fixture()
def cnn_lab(lab_server):
    return {**lab_server, "url": lab_server["open"]("cnn.ipynb")}


def _outline_pixels(image: np.ndarray, box: tuple[float, float, float, float]) -> int:
    """Pixels of the outline colour (#e6007e) on the border of ``box`` (fractions of the
    image: left, top, right, bottom) in an (H, W, 3) RGB screenshot."""
    h, w = image.shape[:2]
    c0, r0, c1, r1 = (int(box[0] * w), int(box[1] * h), int(box[2] * w), int(box[3] * h))
    patch = image[max(0, r0 - 3):r1 + 4, max(0, c0 - 3):c1 + 4].astype(int)
    return int((np.abs(patch - np.array([230, 0, 126])).sum(axis=-1) < 80).sum())


# In the page: whether the heatmap's canvas has the outline colour at the midpoints of a
# rectangle's four edges (picture pixels), whether the numbers table shows a cell, the tip
# and its box, and the canvas's picture pixels per CSS pixel.
PAGE_STATE = """([[left, top, right, bottom], colour, cell]) => {
  const canvas = document.querySelector('.explorer-app .explorer-heatmap canvas');
  const context = canvas.getContext('2d');
  const near = ([x, y]) => {
    const px = context.getImageData(Math.round(x), Math.round(y), 1, 1).data;
    return Math.abs(px[0] - colour[0]) + Math.abs(px[1] - colour[1])
      + Math.abs(px[2] - colour[2]) < 60;
  };
  const mx = (left + right) / 2, my = (top + bottom) / 2;
  const tip = document.querySelector('.explorer-app .explorer-heatmap-tip');
  return {outlined: [[left, my], [right, my], [mx, top], [mx, bottom]].every(near),
          numbers: document.querySelector('.explorer-app .explorer-numbers').textContent
            .includes(`Cell ${cell}`),
          tip: tip.style.display === 'block' ? tip.textContent : null,
          tip_box: (({left, top, right, bottom}) => ({left, top, right, bottom}))(
            tip.getBoundingClientRect()),
          ratio: canvas.width / canvas.getBoundingClientRect().width};
}"""


@pytest.mark.slow  # Chromium and JupyterLab with a kernel
def test_jupyterlab_outline_and_tip_need_no_kernel_and_the_outline_follows_the_last_click(
    browser, synthetic_lab, tmp_path
):
    # click (3, 1), change the test set, click (0, 0): the page outlines (0, 0) and shows
    # hover tips while the kernel is still busy with the click; then only (0, 0) stays
    # outlined (no stale outline of the earlier click)
    import cv2

    from explorer.report.heatmap import OUTLINE_RGB
    from explorer.ui.heatmap_widget import PIXEL_RATIO, HeatmapView
    from explorer.ui.panel import CellExplorer
    from explorer.ui.synthetic import synthetic_study

    doc, train, tests = synthetic_study("gem", (8, 5), per_cell_train=30, per_cell_test=16,
                                        seed=5)
    local = CellExplorer(doc, tests, train=train, images=False, trajectory_mode="off")
    other = next(n for n in local.test_set_names if n != local.test_set)
    heat = HeatmapView(local, test_set=other)  # the notebook's picture after the change
    width, height = heat.size

    def rect(i: int, j: int) -> list[float]:
        return list(heat.rect_of(i, j))

    def fractions(i: int, j: int) -> tuple[float, float, float, float]:
        left, top, right, bottom = rect(i, j)
        return left / width, top / height, right / width, bottom / height

    def mouse(i: int, j: int) -> tuple[float, float]:
        x, y = heat.pixel_of(i, j)
        return box["x"] + x / width * box["width"], box["y"] + y / height * box["height"]

    page, app = run_all(browser, synthetic_lab["url"])
    page.locator(".explorer-numbers", has_text="Cell (3, 1)").first.wait_for(timeout=240_000)
    # (the kernel handles the page's messages after the cells' code: the last cell's
    # slow on_cell is in place before the click)
    app.locator("select").first.select_option(label=other)
    app.locator(".explorer-heatmap[data-drawn='2']").first.wait_for(timeout=90_000)
    box = sized_canvas(app)
    began = time.monotonic()
    page.mouse.click(*mouse(0, 0))
    state = page.evaluate(PAGE_STATE, [rect(0, 0), list(OUTLINE_RGB), "(0, 0)"])
    pointer = mouse(2, 2)
    page.mouse.move(*pointer)
    hovered = page.evaluate(PAGE_STATE, [rect(0, 0), list(OUTLINE_RGB), "(0, 0)"])
    busy = time.monotonic() - began < SLOW_CLICK_S  # else the kernel may have answered
    assert busy, "the page took the kernel's whole busy time to answer (a loaded machine?)"
    assert state["outlined"] and not state["numbers"], state
    assert hovered["tip"] == heat.hover_text((2, 2)) and not hovered["numbers"], hovered
    # the tip sits beside the pointer (not in a corner of the plot), the picture at 2x
    tip, (px, py) = hovered["tip_box"], pointer
    beside = min(abs(tip["left"] - px), abs(tip["right"] - px)) <= 20
    below_or_above = min(abs(tip["top"] - py), abs(tip["bottom"] - py)) <= 20
    assert beside and below_or_above, (tip, pointer)
    assert hovered["ratio"] == pytest.approx(PIXEL_RATIO, rel=0.02), hovered
    page.locator(".explorer-numbers", has_text="Cell (0, 0)").first.wait_for(timeout=90_000)
    page.mouse.move(box["x"] - 20, box["y"] - 20)  # the tip hides
    figure = app.locator(".explorer-heatmap canvas").first
    png = page.screenshot(path=str(tmp_path / "ui_lab_outline.png"),
                          clip=figure.bounding_box(), timeout=60_000)
    _keep(tmp_path / "ui_lab_outline.png")
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    assert _outline_pixels(image, fractions(0, 0)) > 20
    assert _outline_pixels(image, fractions(3, 1)) == 0
    # the status line first: (0, 0)'s CBMC verdict; then a cell without a ball: grey, its
    # reason, and no "0 %" anywhere in the panel
    page.locator(".explorer-verdict", has_text="CBMC VERIFIED").first.wait_for(timeout=30_000)
    assert not local.abstraction.cell(4, 2).has_ball
    page.mouse.click(*mouse(4, 2))
    verdict = app.locator(".explorer-verdict[data-state='no_ball']", has_text="Cell (4, 2)")
    verdict.first.wait_for(timeout=90_000)
    assert ZERO_BAND in verdict.first.inner_text()
    panel = app.locator(".explorer-numbers").first.inner_text()
    assert "0.0 %" not in panel and "outside" not in panel, panel
    heat.close()
    page.close()


@pytest.mark.slow  # Chromium and JupyterLab with a kernel
def test_jupyterlab_cnn_button_is_disabled_while_the_loop_runs(browser, cnn_lab):
    page, app = run_all(browser, cnn_lab["url"])
    page.locator(".explorer-numbers", has_text="Cell (3, 1)").first.wait_for(timeout=240_000)
    button = app.get_by_role("button", name="Run CNN in the loop")
    assert button.is_enabled()
    button.click()
    deadline = time.monotonic() + 60
    while button.is_enabled() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert button.is_disabled(), "the button stayed enabled while the loop ran"
    app.get_by_text("running CNN in the loop").first.wait_for(timeout=60_000)
    deadline = time.monotonic() + 180
    while button.is_disabled() and time.monotonic() < deadline:
        time.sleep(0.5)
    assert button.is_enabled(), "the button stayed disabled after the loop"
    page.close()


def test_screenshot_helper_counts_pixels():
    import cv2

    blank = np.full((40, 40, 3), 255, np.uint8)
    _, png = cv2.imencode(".png", blank)
    assert _drawn_fraction(png.tobytes()) == 0.0
    blank[:20] = (0, 120, 0)
    _ok, png = cv2.imencode(".png", blank)
    assert _drawn_fraction(png.tobytes()) == pytest.approx(0.5, abs=0.01)
    assert json.dumps(ARGS)  # plain strings: the flags go to Chromium as they are
