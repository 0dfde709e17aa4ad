"""JupyterLab in headless Chromium: serve a notebook, Run All, find the explorer.

What ``tests/test_browser.py`` checks and ``benchmarks/bench_click.py --browser`` times.
The browser is Debian's Chromium (``/usr/bin/chromium``, or ``EXPLORER_CHROMIUM``) through
Playwright (no ``playwright install``); the server binds 127.0.0.1 with a token.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = Path(os.environ.get("EXPLORER_CHROMIUM", "/usr/bin/chromium"))
# Software WebGL (the viewer's canvas) in a sandbox-less container, nothing fetched.
CHROMIUM_ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_notebook(path: Path, cells: Sequence[str]) -> Path:
    """A notebook of these code cells (with a kernelspec: without one JupyterLab asks for a
    kernel in a dialog)."""
    import nbformat

    notebook = nbformat.v4.new_notebook(
        cells=[nbformat.v4.new_code_cell(c) for c in cells],
        metadata={"kernelspec": {"display_name": "Python 3 (ipykernel)", "language": "python",
                                 "name": "python3"}})
    nbformat.write(notebook, path)
    return path


def serve_lab(tmp_path: Path, work: Path, notebook: str,
              env: dict[str, str] | None = None) -> Iterator[dict[str, Any]]:
    """Run JupyterLab on ``work`` until the generator is closed; yields its URLs: ``url``
    (``notebook``'s) and ``open(name)`` (any notebook of ``work``, in its own workspace)."""
    settings = tmp_path / "settings"
    shutil.copytree(ROOT / "nbconfig" / "lab" / "user-settings", settings)
    port, token = free_port(), "explorer-test-token"
    env = {
        **os.environ,
        "EXPLORER_NOTEBOOK_SCALE": "ci",
        "EXPLORER_STUDY_DIR": str(tmp_path / "studies"),
        "JUPYTERLAB_SETTINGS_DIR": str(settings),
        "JUPYTERLAB_WORKSPACES_DIR": str(tmp_path / "workspaces"),
        "JUPYTER_RUNTIME_DIR": str(tmp_path / "runtime"),
        **(env or {}),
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
        def open_url(name: str) -> str:
            """The URL of notebook ``name`` in a workspace of its own (no other page's
            tabs are restored in it)."""
            return (f"http://127.0.0.1:{port}/lab/workspaces/{Path(name).stem}/tree/{name}"
                    f"?token={token}")

        yield {
            "url": f"http://127.0.0.1:{port}/lab/tree/{notebook}?token={token}",
            "open": open_url,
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


def run_all(browser: Any, url: str, init_script: str | None = None) -> tuple[Any, Any]:
    """Open the notebook at ``url``, Run All Cells; (page, the explorer app's element).
    ``init_script`` runs in the page before its own scripts (e.g. to record traffic)."""
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    if init_script:
        page.add_init_script(init_script)
    page.set_default_timeout(60_000)
    page.goto(url)
    page.locator(".jp-Notebook").first.wait_for(timeout=120_000)
    # The kernel must be up before "Run All Cells" (the status bar says so).
    page.get_by_text("| Idle").first.wait_for(timeout=120_000)
    page.get_by_role("menuitem", name="Run").first.click()
    page.locator(".lm-Menu-item", has_text="Run All Cells").first.click()
    app = page.locator(".explorer-app").first
    app.wait_for(timeout=300_000, state="attached")
    return page, app


def sized_canvas(app: Any, timeout: float = 60.0) -> dict[str, float]:
    """The bounding box of the app's heatmap canvas once the page has drawn its picture
    (``heatmap_widget.js`` marks the widget ``data-drawn`` then)."""
    figure = app.locator(".explorer-heatmap[data-drawn] canvas").first
    figure.wait_for(timeout=timeout * 1000)
    figure.scroll_into_view_if_needed()
    box = figure.bounding_box()
    if not box or box["width"] < 10:
        raise RuntimeError(f"the heatmap canvas has no size: {box}")
    return box
