"""Real-browser checks: headless Debian Chromium through Playwright (no browser download).

1. The live viser viewer: a WebGL canvas with non-blank pixels; clicking "Next cell" in its
   panel shows the next cell's numbers.
2. JupyterLab: a notebook run in the browser shows the explorer; clicking a heatmap cell
   (ipympl) fills the panel with that cell's numbers, and the embedded 3D view draws.

Screenshots go to the test's temporary folder (``EXPLORER_UI_SCREENSHOTS=DIR`` copies them
there as well). Skipped, with the reason, where Chromium or Playwright is missing; the
project's set-up installs both (apt ``chromium``, pip ``playwright``; never
``playwright install``).
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path(os.environ.get("EXPLORER_CHROMIUM", "/usr/bin/chromium"))
ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]

playwright_api = pytest.importorskip(
    "playwright.sync_api",
    reason="playwright is not installed (pip install playwright; the "
    "browser is Debian's chromium, no `playwright install`)",
)
if not CHROMIUM.exists():
    pytest.skip(f"{CHROMIUM} not found (apt-get install chromium)", allow_module_level=True)

pytestmark = pytest.mark.timeout(420)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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
def test_live_viewer_draws_and_follows_clicks(browser, tmp_path):
    from explorer.ui.images import SchematicImages
    from explorer.ui.panel import CellExplorer
    from explorer.ui.synthetic import synthetic_study
    from explorer.ui.viewer3d import Viewer3D

    doc, train, tests = synthetic_study("gem", (8, 5), per_cell_train=30, per_cell_test=20)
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
        page.get_by_role("button", name="Next cell").click()
        page.get_by_text("Cell (2, 2)").first.wait_for(timeout=30_000)
        assert explorer.current.index == (2, 2)
        page.screenshot(path=str(tmp_path / "ui_viewer_next.png"))
        _keep(tmp_path / "ui_viewer_next.png")
        page.close()
    finally:
        viewer.close()


# ----------------------------------------------------------------------------- JupyterLab
@pytest.fixture()
def lab(tmp_path):
    """JupyterLab on 127.0.0.1 serving a copy of notebook 03 (outputs never saved back)."""
    work = tmp_path / "lab"
    work.mkdir()
    shutil.copy(ROOT / "notebooks" / "03_bring_your_own.ipynb", work / "byo.ipynb")
    settings = tmp_path / "settings"
    shutil.copytree(ROOT / "nbconfig" / "lab" / "user-settings", settings)
    port, token = _free_port(), "explorer-test-token"
    env = {
        **os.environ,
        "EXPLORER_NOTEBOOK_SCALE": "ci",
        "EXPLORER_STUDY_DIR": str(tmp_path / "studies"),
        "JUPYTERLAB_SETTINGS_DIR": str(settings),
        "JUPYTERLAB_WORKSPACES_DIR": str(tmp_path / "workspaces"),
        "JUPYTER_RUNTIME_DIR": str(tmp_path / "runtime"),
    }
    log = (tmp_path / "lab.log").open("w")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "jupyterlab",
            "--no-browser",
            "--allow-root",
            "--ServerApp.ip=127.0.0.1",
            f"--ServerApp.port={port}",
            "--ServerApp.port_retries=0",
            f"--ServerApp.token={token}",
            f"--ServerApp.root_dir={work}",
            "--LabApp.news_url=",
            "--ContentsManager.allow_hidden=False",
        ],
        cwd=work,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=1):
                    break
            except OSError:
                if proc.poll() is not None:
                    raise RuntimeError("jupyter lab exited: " + (tmp_path / "lab.log").read_text())
                time.sleep(0.5)
        else:
            raise RuntimeError("jupyter lab did not start in 90 s")
        yield {
            "url": f"http://127.0.0.1:{port}/lab/tree/byo.ipynb?token={token}",
            "studies": tmp_path / "studies",
            "log": tmp_path / "lab.log",
        }
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        log.close()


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
    from explorer.ui.heatmap_widget import HeatmapFigure
    from explorer.ui.model import recorded_samples
    from explorer.ui.panel import CellExplorer

    a = Abstraction.load(abstraction)
    _, tests = recorded_samples(a)
    heat = HeatmapFigure(CellExplorer(a, tests, images=False))
    x, y = heat.pixel_of(*cell)
    width, height = heat.figure.canvas.get_width_height()
    return x / width, 1.0 - y / height


def test_jupyterlab_notebook_click_fills_the_panel(browser, lab, tmp_path):
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    page.set_default_timeout(60_000)
    page.goto(lab["url"])
    page.locator(".jp-Notebook").first.wait_for(timeout=120_000)
    # The kernel must be up before "Run All Cells" (the status bar says so).
    page.get_by_text("| Idle").first.wait_for(timeout=120_000)
    page.get_by_role("menuitem", name="Run").first.click()
    page.locator(".lm-Menu-item", has_text="Run All Cells").first.click()
    app = page.locator(".explorer-app").first
    app.wait_for(timeout=300_000, state="attached")
    figure = app.locator(".jupyter-matplotlib-canvas-div").first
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
    figure.scroll_into_view_if_needed()
    deadline = time.monotonic() + 60
    while (figure.bounding_box() or {}).get("width", 0) < 100 and time.monotonic() < deadline:
        time.sleep(0.5)  # ipympl sizes its canvas once the kernel answers
    box = figure.bounding_box()
    assert box and box["width"] > 100, box
    page.mouse.click(box["x"] + fx * box["width"], box["y"] + fy * box["height"])
    page.locator(".explorer-numbers", has_text="Cell (0, 0)").first.wait_for(timeout=60_000)
    assert 'data-cell="0_0"' in numbers.inner_html() or "data-cell='0_0'" in numbers.inner_html()
    _debug_screenshot(page, tmp_path / "ui_lab_clicked.png")
    # Nothing of the panel runs past its box: no scrollbar under the numbers or the images
    # (a 926 px table in a 360 px box, 242 px images in 238 px boxes before issue 17).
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


def test_screenshot_helper_counts_pixels():
    import cv2

    blank = np.full((40, 40, 3), 255, np.uint8)
    _, png = cv2.imencode(".png", blank)
    assert _drawn_fraction(png.tobytes()) == 0.0
    blank[:20] = (0, 120, 0)
    _ok, png = cv2.imencode(".png", blank)
    assert _drawn_fraction(png.tobytes()) == pytest.approx(0.5, abs=0.01)
    assert json.dumps(ARGS)  # the flags REFERENCE.md lists
