"""The one HTML report builder: a self-contained page (no network), written atomically.

Figures go in as inline PNG, camera images as inline JPEG, tables as HTML; the page's
style is one stylesheet for every report (``explorer run``'s and the notebook explorer's).

    >>> page = HtmlPage("GEM e2 lane keeping")
    >>> page.heading("Precision heatmaps").figure(fig, "heatmap").note("Darker: more.")
    >>> page.write("out/report.html")
"""

from __future__ import annotations

import base64
import html
import math
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from explorer.report.figures import png_bytes, png_data_uri

STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1250px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; font-size: 0.85em; }
td, th { border: 1px solid #ddd; padding: 3px 8px; text-align: right; }
th { background: #f4f4f4; } td.l { text-align: left; }
table.cells { font-size: 0.8em; } table.cells td, table.cells th { padding: 2px 6px; }
.explorer-cell table { font-size: 0.85em; }
.images img { margin: 2px; border: 1px solid #ccc; }
.note { color: #666; font-size: 0.85em; }
iframe.scene { width: 100%; height: 560px; border: 1px solid #ccc; }
"""

escape = html.escape


def fmt(value: Any, digits: str = ".3g") -> str:
    """A number for a table cell: "–" for none or NaN, "inf" for infinity."""
    if value is None:
        return "–"
    if isinstance(value, float):
        if math.isinf(value):
            return "inf"
        if math.isnan(value):
            return "–"
        return format(value, digits)
    return escape(str(value))


def figure_tag(figure: Any, alt: str, *, dpi: float = 110, style: str = "") -> str:
    """A matplotlib figure as an inline ``<img>``."""
    extra = f" style='{style}'" if style else ""
    return f"<img src='{png_data_uri(png_bytes(figure, dpi))}' alt='{escape(alt)}'{extra}>"


def png_file_tag(path: str | os.PathLike, *, style: str = "") -> str:
    """A PNG file as an inline ``<img>``."""
    extra = f" style='{style}'" if style else ""
    return f"<img src='{png_data_uri(Path(path).read_bytes())}'{extra}>"


def jpeg_tag(image: np.ndarray, title: str = "", *, width: int = 320) -> str:
    """An RGB image (H, W, 3) uint8 as an inline JPEG ``<img>``."""
    import cv2

    _ok, data = cv2.imencode(
        ".jpg", np.ascontiguousarray(image[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, 85]
    )
    encoded = base64.b64encode(data.tobytes()).decode("ascii")
    return (f"<img src='data:image/jpeg;base64,{encoded}' title='{escape(title)}' "
            f"width='{min(image.shape[1], width)}'>")


def table(header: Sequence[str], rows: Sequence[Sequence[str]], *, css: str = "",
          left: Sequence[int] = ()) -> str:
    """An HTML table; ``header`` and ``rows`` hold HTML already (escape text first);
    ``left``: columns aligned left."""
    klass = f" class='{css}'" if css else ""
    head = "<tr>" + "".join(f"<th>{h}</th>" for h in header) + "</tr>"
    body = "".join(
        "<tr>" + "".join(f"<td class='l'>{v}</td>" if k in left else f"<td>{v}</td>"
                         for k, v in enumerate(row)) + "</tr>"
        for row in rows
    )
    return f"<table{klass}>{head}{body}</table>"


class HtmlPage:
    """A report page built part by part; every method returns the page (chainable).

    Args:
        title: the page's title (the browser's tab) and, unless ``h1`` is given, its heading.
    """

    def __init__(self, title: str, *, h1: str | None = None) -> None:
        self.title = title
        self.parts: list[str] = [f"<h1>{escape(h1 or title)}</h1>"]

    def heading(self, text: str) -> HtmlPage:
        self.parts.append(f"<h2>{escape(text)}</h2>")
        return self

    def paragraph(self, text: str) -> HtmlPage:
        self.parts.append(f"<p>{escape(text)}</p>")
        return self

    def note(self, text: str) -> HtmlPage:
        """A small grey paragraph (plain text)."""
        self.parts.append(f"<p class='note'>{escape(text)}</p>")
        return self

    def figure(self, figure: Any, alt: str, **options: Any) -> HtmlPage:
        self.parts.append(figure_tag(figure, alt, **options))
        return self

    def raw(self, markup: str) -> HtmlPage:
        """HTML the caller built (and escaped)."""
        self.parts.append(markup)
        return self

    def html(self) -> str:
        return ("<!doctype html><html lang='en'><head><meta charset='utf-8'>"
                f"<title>{escape(self.title)}</title><style>{STYLE}</style></head><body>"
                + "\n".join(self.parts) + "</body></html>")

    def write(self, path: str | os.PathLike) -> Path:
        """Write the page to ``path`` atomically (temporary file + rename)."""
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        handle, tmp = tempfile.mkstemp(dir=out.parent, suffix=".html.tmp")
        try:
            with os.fdopen(handle, "w", encoding="utf-8") as stream:
                stream.write(self.html())
            os.chmod(tmp, 0o644)
            os.replace(tmp, out)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        return out
