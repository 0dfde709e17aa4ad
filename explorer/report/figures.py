"""Figures as files and as inline images: a bare Agg canvas, PNG bytes, atomic writes.

Figures made here never touch pyplot, so a notebook's interactive backend is left alone.
PNGs carry no "Software" stamp, so the same figure gives the same bytes.
"""

from __future__ import annotations

import base64
import io
import os
from pathlib import Path
from typing import Any


def agg_figure(width: float, height: float) -> Any:
    """A constrained-layout Figure on its own Agg canvas (inches)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def png_bytes(figure: Any, dpi: float = 130) -> bytes:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi, metadata={"Software": None})
    return buffer.getvalue()


def write_png(figure: Any, path: str | os.PathLike, dpi: float = 130) -> Path:
    """The figure as a PNG file, written atomically."""
    from explorer.samples import atomic_write_bytes

    atomic_write_bytes(path, png_bytes(figure, dpi))
    return Path(path)


def png_data_uri(data: bytes) -> str:
    """``data:image/png;base64,...`` for PNG bytes (an inline image in HTML)."""
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")
