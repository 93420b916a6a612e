"""Shared helper of the plot tests: a written figure decodes as a PNG of the expected size and shows
something (not a blank canvas)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def read_png(path: str | Path) -> np.ndarray:
    """``(H, W, C)`` float pixels of the PNG at ``path`` (ValueError / OSError if it does not decode)."""
    import matplotlib.image

    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n", f"{path}: not a PNG"
    return matplotlib.image.imread(str(path))


def assert_plot(path: str | Path, size: tuple[int, int], min_colours: int = 8) -> np.ndarray:
    """``path`` decodes to ``size`` = ``(height, width)`` pixels holding at least ``min_colours`` colours."""
    img = read_png(path)
    assert img.shape[:2] == size, f"{path}: {img.shape[:2]} pixels, expected {size}"
    colours = len(np.unique(img.reshape(-1, img.shape[-1]).round(3), axis=0))
    assert colours >= min_colours, f"{path}: only {colours} colours (a blank figure?)"
    return img
