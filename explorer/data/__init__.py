"""Datasets: render and label camera images per cell (``explorer data``).

    >>> from explorer.data import DataConfig, generate, load_cell_images, rerender
    >>> ds = generate(DataConfig("gem", "8x10", per_cell=300, split="train"), "runs/gem-train",
    ...               jobs=2)
    >>> table = ds.samples()                         # explorer.samples.Samples
    >>> images = load_cell_images(ds.folder, "3_4")  # (300, 256, 512, 3) uint8
    >>> image = rerender(ds.folder, 17)              # row 17, rendered again, identical

The folder layout and the guarantees (deterministic bytes, resumable, atomic files) are
described in ``explorer.data._generate``.
"""

from explorer.data._generate import DataConfig as DataConfig
from explorer.data._generate import Dataset as Dataset
from explorer.data._generate import draw_sample as draw_sample
from explorer.data._generate import generate as generate
from explorer.data._generate import iter_images as iter_images
from explorer.data._generate import load_cell_images as load_cell_images
from explorer.data._generate import plan as plan
from explorer.data._generate import render_cell as render_cell
from explorer.data._generate import rerender as rerender
from explorer.data._generate import sample_seed as sample_seed
