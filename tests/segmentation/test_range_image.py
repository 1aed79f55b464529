"""The range image: which pixel a return falls in, which return a pixel shows, and which lie behind."""

from __future__ import annotations

import numpy as np
import pytest

from poleimage.errors import PoleImageError
from poleimage.segmentation.range_image import (
    BEHIND_M,
    ProjectionConfig,
    azimuths_of,
    band_sines,
    laser_band,
    nearest_ranges,
    pixel_of,
    project,
)
from poleimage.sensors import profile


def _at(r: float, az_deg: float, el_deg: float) -> list[float]:
    a, e = np.deg2rad(az_deg), np.deg2rad(el_deg)
    return [r * np.cos(e) * np.cos(a), r * np.cos(e) * np.sin(a), r * np.sin(e)]


# lasers at +1, -1, -3 and -5 degrees (band edges halfway: 0, -2, -4), 45-degree columns
CFG = ProjectionConfig(elevations_deg=(1.0, -1.0, -3.0, -5.0), cols=8)


def test_project_rows_and_columns_by_hand() -> None:
    pts = np.array(
        [
            _at(10.0, 0.0, 1.0),  # ahead, top band: column (180 - 0) / 45 = 4
            _at(10.0, 90.0, -1.0),  # left, second band: column (180 - 90) / 45 = 2
            _at(10.0, -135.0, -5.0),  # behind right, lowest band: column (180 + 135) / 45 = 7
            _at(10.0, 179.0, -3.0),  # almost behind, third band: column 0
            _at(10.0, 0.0, 9.0),  # above the field of view: top band
            _at(10.0, 0.0, -20.0),  # below it: lowest band
        ],
        np.float32,
    )
    p = project(pts, CFG)
    assert p.row.tolist() == [0, 1, 3, 2, 0, 3]
    assert p.col.tolist() == [4, 2, 7, 0, 4, 4]
    assert p.image.shape == (5, 4, 8)


def test_project_pixel_shows_the_nearest_return_and_flags_those_behind() -> None:
    pts = np.array(
        [_at(12.0, -1.0, 1.0), _at(10.0, -2.0, 1.0), _at(10.0 + BEHIND_M / 2, -3.0, 1.0)], np.float32
    )
    p = project(pts, CFG)
    assert p.row.tolist() == [0, 0, 0] and p.col.tolist() == [4, 4, 4]
    # the pixel holds the 10 m return: range, x, y, z scaled, and the mask
    assert p.image[0, 0, 4] == pytest.approx(10.0 / 20.0)
    assert p.image[1, 0, 4] == pytest.approx(pts[1, 0] / 20.0)
    assert p.image[3, 0, 4] == pytest.approx(pts[1, 2] / 2.0)
    assert p.image[4].sum() == 1.0
    # 2 m behind is behind; a quarter metre is the same surface
    assert p.behind.tolist() == [True, False, False]


def test_project_empty_pixels_are_zero() -> None:
    p = project(np.array([_at(5.0, 0.0, 1.0)], np.float32), CFG)
    assert p.image[:, 1:].sum() == 0.0
    assert p.image[4].sum() == 1.0


def test_project_rejects_a_flat_array() -> None:
    with pytest.raises(PoleImageError, match=r"\(N, >=3\)"):
        project(np.zeros(6, np.float32), CFG)


def test_projection_rows_follow_uneven_lasers() -> None:
    # two blocks: 0.3 degrees apart above, 1 degree below; a row per laser, however they are spaced
    cfg = ProjectionConfig(elevations_deg=(0.3, 0.0, -0.3, -1.3, -2.3), cols=8)
    pts = np.array([_at(10.0, 0.0, e) for e in (0.29, 0.14, -0.16, -0.79, -0.81, -2.0, -9.0)], np.float32)
    # band edges at 0.15, -0.15, -0.8 and -1.8 degrees
    assert project(pts, cfg).row.tolist() == [0, 1, 2, 2, 3, 4, 4]


def test_projection_padded_adds_empty_rows_below() -> None:
    cfg = CFG.padded(8)
    assert (cfg.height, len(cfg.elevations_deg)) == (8, 4)
    p = project(np.array([_at(10.0, 0.0, -30.0)], np.float32), cfg)
    assert p.row.tolist() == [3] and p.image.shape == (5, 8, 8)
    with pytest.raises(ValueError, match="at least the 4 lasers"):
        ProjectionConfig(elevations_deg=(1.0, -1.0, -3.0, -5.0), rows=3)


@pytest.mark.parametrize("sensor", ["HDL-64E", "HDL-32E", "VLP-16"])
def test_laser_band_is_exactly_the_binary_search(sensor: str) -> None:
    lasers = profile(sensor).elevations_deg
    edges = band_sines(lasers)
    np.testing.assert_allclose(edges, np.sin(ProjectionConfig(elevations_deg=lasers).band_edges()), atol=1e-7)
    s = np.random.default_rng(0).uniform(-1.0, 1.0, 200_000).astype(np.float32)
    # every edge, the floats either side of it, the ends and beyond, and what is no sine at all
    near = [edges, np.nextafter(edges, np.float32(9)), np.nextafter(edges, np.float32(-9))]
    odd = np.array([np.nan, np.inf, -np.inf, 1.0, -1.0, 1.5, -1.5], np.float32)
    s = np.concatenate([s, *near, odd])
    np.testing.assert_array_equal(laser_band(s, lasers), np.searchsorted(edges, s))


def test_project_with_repeated_columns_shows_each_firing_twice() -> None:
    # 8 columns shown as 16: each return's pixel of the 8-column grid, twice side by side
    wide = CFG.model_copy(update={"cols": 16, "repeat": 2})
    pts = np.array([_at(10.0, 0.0, 1.0), _at(8.0, 90.0, -3.0)], np.float32)
    narrow, p = project(pts, CFG), project(pts, wide)
    assert p.image.shape == (5, 4, 16) and p.cols == 16
    assert p.col.tolist() == [8, 4] and p.row.tolist() == narrow.row.tolist()
    np.testing.assert_array_equal(p.image[:, :, 0::2], narrow.image)
    np.testing.assert_array_equal(p.image[:, :, 1::2], narrow.image)
    with pytest.raises(ValueError, match="multiple of repeat"):
        ProjectionConfig(elevations_deg=(1.0, -1.0), cols=9, repeat=2)


@pytest.mark.parametrize("sensor", ["VLS-128", "OS1-64"])
def test_nearest_ranges_are_the_projections_to_the_bit(sensor: str) -> None:
    # returns at random ranges and directions, several to a pixel, some at the sensor itself (the zero rows
    # of an organised cloud), one NaN sharing a pixel with others and one alone
    rng = np.random.default_rng(3)
    n = 20_000
    az, el = rng.uniform(-np.pi, np.pi, n), np.deg2rad(rng.uniform(-26.0, 16.0, n))
    r = rng.uniform(0.0, 80.0, n).astype(np.float32)
    r[:300] = 0.0
    pts = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], 1)
    pts = np.vstack([pts, [pts[400] * np.float32(1.01)], [np.nan, np.nan, np.nan]]).astype(np.float32)
    pts[400, 2] = np.nan
    for repeat in (1, 2):
        grid = ProjectionConfig(elevations_deg=profile(sensor).elevations_deg, cols=1024, repeat=repeat)
        want = project(pts, grid).nearest_range()
        got = nearest_ranges(pts, grid)
        assert got.dtype == np.float32 and got.shape == want.shape
        np.testing.assert_array_equal(got, want)
        assert np.isinf(got).any() and np.isfinite(got).sum() > 1000
    with pytest.raises(PoleImageError, match=r"\(N, >=3\)"):
        nearest_ranges(np.zeros(6, np.float32), grid)


def test_azimuths_handed_on_give_the_projection_computed_without_them() -> None:
    # the pipeline projects a scan once and hands its azimuths to the sight's range image and the detector
    rng = np.random.default_rng(5)
    n = 5_000
    az, el = rng.uniform(-np.pi, np.pi, n), np.deg2rad(rng.uniform(-26.0, 4.0, n))
    r = rng.uniform(0.5, 60.0, n)
    pts = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], 1)
    pts[7] = [1e-30, -0.0, 1.0]  # straight up: arctan2 of a denormal and a negative zero
    grid = ProjectionConfig(elevations_deg=profile("HDL-64E").elevations_deg, cols=1024, repeat=2)
    mine = azimuths_of(pts)
    assert mine.dtype == np.float32 and mine.shape == (n,)
    f32 = pts.astype(np.float32)
    np.testing.assert_array_equal(mine, np.arctan2(f32[:, 1], f32[:, 0]))
    alone, given = project(pts, grid), project(pts, grid, mine)
    np.testing.assert_array_equal(alone.azimuth, mine)
    for part in ("image", "row", "col", "behind"):
        np.testing.assert_array_equal(getattr(alone, part), getattr(given, part))
    np.testing.assert_array_equal(nearest_ranges(pts, grid, mine), nearest_ranges(pts, grid))
    # azimuths of another scan, or of float64, are refused, not read as these points'
    with pytest.raises(PoleImageError, match=r"azimuths must be \(5000,\) float32"):
        pixel_of(pts, grid, azimuths=mine[:-1])
    with pytest.raises(PoleImageError, match="float32"):
        project(pts, grid, mine.astype(np.float64))
