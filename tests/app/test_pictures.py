"""The pictures a reviewer reads: the side view's shaft leans as fitted, Pole-Image pictures carry axes."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image
from scipy import ndimage

from app.core.render import SCALE, side_view_png, with_image_axes

BLUE = np.array([0x1F, 0x6F, 0xD1])


def _shaft_columns(png: bytes) -> list[tuple[float, float, int]]:
    """Per panel (left, right): the mean column of the shaft's blue in its lowest and in its highest rows,
    and how many rows it spans."""
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    blue = np.abs(rgb - BLUE).sum(axis=2) < 60  # the shaft's colour, blended a little by its alpha
    half = rgb.shape[1] // 2
    out = []
    for side in (blue[:, :half], blue[:, half:]):
        regions, _ = ndimage.label(side)
        sizes = np.bincount(regions.ravel())[1:]
        part = regions == 1 + int(np.argmax(sizes))  # the shaft, not the legend's swatch
        rows = np.flatnonzero(part.any(axis=1))
        top, bottom = rows[:5], rows[-5:]
        low, high = np.nonzero(part[bottom])[1].mean(), np.nonzero(part[top])[1].mean()
        out.append((float(low), float(high), int(rows[-1] - rows[0] + 1)))
    return out


def test_the_side_view_draws_the_shaft_along_its_fitted_lean() -> None:
    pts = np.zeros((0, 3), np.float32)
    upright = _shaft_columns(side_view_png(pts, None, (0.1, 3.0, (0.0, 0.0)), "upright"))
    leaning = _shaft_columns(side_view_png(pts, None, (0.1, 3.0, (0.2, 0.0)), "leaning in x"))
    for bottom, top, _ in upright:
        assert abs(top - bottom) < 1.0
    (bx, tx, rows), (by, ty, _) = leaning
    # 0.2 m across per metre up (the views keep metres square): the top a fifth of the shaft's height across
    # in the x view, not at all in the y view
    assert abs((tx - bx) - 0.2 * rows) < 3.0 and abs(ty - by) < 1.0


def test_a_pole_image_picture_carries_its_axes_around_the_cells() -> None:
    cells = np.zeros((80, 360, 3), np.uint8)
    cells[0, :] = (30, 160, 60)  # the highest band green
    img = Image.open(io.BytesIO(with_image_axes(cells)))
    assert img.size == (360 * SCALE + 34 + 8, 80 * SCALE + 30 + 4)
    rgb = np.asarray(img.convert("RGB"))
    assert rgb[4, 34 + 10].tolist() == [30, 160, 60]  # the top band, right of the height axis
    assert rgb[4 + 80 * SCALE - 1, 34 + 10].tolist() == [0, 0, 0]  # the lowest band as given
