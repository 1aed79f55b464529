"""The scan as a range image (beams x azimuth columns): which pixel each return falls in.

A spinning LiDAR fires its lasers at fixed elevations while it turns, so its returns fall on a grid of
elevation rows and azimuth columns: the range image of RangeNet++ and SalsaNext. A row is one laser: a
return goes to the laser whose nominal elevation is nearest (the band edges lie halfway between lasers).
Equal bands over the field of view, as RangeNet++ cuts KITTI's, leave some bands empty and give others two
lasers where the lasers are not evenly spaced (the HDL-64E's two blocks), and the network would learn that
stripe pattern of one sensor. Real lasers sit a little off their nominal angles, and KITTI's points are
corrected for the car's motion, so a few real returns land one row off. Columns are equal steps of
azimuth, column 0 behind the sensor and the forward direction in the middle.

Several returns can fall into one pixel; the pixel shows the nearest (what the sensor sees first), and every
return keeps its own offset behind it, so that the network's per-point head can tell a wall seen past a car's
edge from the car.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator

from poleimage.errors import PoleImageError

# per-pixel input channels: range, x, y, z (metres, scaled), and 1 where the pixel holds a return
IMAGE_CHANNELS = 5
# a return this far (metres) behind its pixel's nearest is on something else: a wall past a car's edge
BEHIND_M = 0.5
# returns nearer than this (metres) are no returns: the zero rows of an organised cloud, the sensor's cover
MIN_RANGE_M = 0.1
_SCALE = np.array([1 / 20.0, 1 / 20.0, 1 / 20.0, 1 / 2.0], np.float32)  # r, x, y, z
_LASER_BINS = 1 << 16  # elevation bins of the laser look-up table over [-90, 90] degrees


class ProjectionConfig(BaseModel):
    """The range image's grid: a row per elevation of ``elevations_deg`` (a laser's nominal one, or the mean
    of lasers that share a row: ``segmentation.segmenter.range_grid``), ``cols`` azimuth steps, and ``rows``
    in all (more than the elevations: empty rows below the lowest, for a network's strides)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    elevations_deg: tuple[float, ...] = Field(min_length=2, description="the lasers' elevations, degrees")
    cols: int = Field(1024, ge=8, description="azimuth columns per revolution")
    rows: int | None = Field(None, description="image rows; None: one per laser")
    repeat: int = Field(
        1,
        ge=1,
        description="each of the cols / repeat columns the returns are projected on is shown this many "
        "times side by side: a sensor of fewer firings a turn seen at the width of one of more",
    )

    @model_validator(mode="after")
    def _check(self) -> ProjectionConfig:
        if self.rows is not None and self.rows < len(self.elevations_deg):
            raise ValueError(f"rows must be at least the {len(self.elevations_deg)} lasers, not {self.rows}")
        if self.cols % self.repeat:
            raise ValueError(f"cols ({self.cols}) must be a multiple of repeat ({self.repeat})")
        return self

    @property
    def height(self) -> int:
        return len(self.elevations_deg) if self.rows is None else self.rows

    def padded(self, multiple: int) -> ProjectionConfig:
        """The same grid with empty rows below, up to a multiple of ``multiple``."""
        return self.model_copy(update={"rows": -(-len(self.elevations_deg) // multiple) * multiple})

    def band_edges(self) -> npt.NDArray[np.float32]:
        """Radians between consecutive lasers, ascending (``len(elevations) - 1`` of them)."""
        e = np.sort(np.deg2rad(np.asarray(self.elevations_deg, np.float64)))
        out: npt.NDArray[np.float32] = ((e[1:] + e[:-1]) / 2).astype(np.float32)
        return out


@dataclass(frozen=True)
class Projection:
    """One scan on the range image. image: (C, rows, cols) float32, C = IMAGE_CHANNELS; row, col: (N,)
    int32 the pixel of each return; behind: (N,) bool, the return lies more than BEHIND_M
    behind its pixel's nearest; rows, cols: the grid; azimuth: (N,) float32 radians, each return's
    (``azimuths_of``), for what else reads the scan by azimuth (an arctangent is most of a projection's
    cost)."""

    image: npt.NDArray[np.float32]
    row: npt.NDArray[np.int32]
    col: npt.NDArray[np.int32]
    behind: npt.NDArray[np.bool_]
    rows: int
    cols: int
    azimuth: npt.NDArray[np.float32] | None = field(default=None, repr=False)  # (N,) ``azimuths_of``

    def nearest_range(self) -> npt.NDArray[np.float32]:
        """(rows, cols) metres: the nearest return of each pixel, inf where it holds none."""
        out: npt.NDArray[np.float32] = np.where(self.image[4] > 0, self.image[0] / _SCALE[0], np.inf).astype(
            np.float32
        )
        return out


def ranges_of(xyz: npt.NDArray[np.floating]) -> npt.NDArray[np.float32]:
    """(N,) float32 distances of (N, >=3) points from the sensor, from the columns as they lie (a scan's
    rows hold intensity too: no copy of them)."""
    p = np.asarray(xyz, dtype=np.float32)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    out: npt.NDArray[np.float32] = np.sqrt(x * x + y * y + z * z)
    return out


def azimuths_of(xyz: npt.NDArray[np.floating]) -> npt.NDArray[np.float32]:
    """(N,) float32 azimuths (radians, ``arctan2(y, x)``, in [-pi, pi]) of (N, >=3) points, from the
    columns as they lie. ``pixel_of`` bins them; the detector's and the change evidence's views of the
    scan sort by them: a scan's are computed once and handed on (``Projection.azimuth``)."""
    p = np.asarray(xyz, dtype=np.float32)
    out: npt.NDArray[np.float32] = np.arctan2(p[:, 1], p[:, 0])
    return out


def pixel_of(
    xyz: npt.NDArray[np.floating],
    config: ProjectionConfig,
    ranges: npt.NDArray[np.float32] | None = None,
    azimuths: npt.NDArray[np.float32] | None = None,
) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32], npt.NDArray[np.bool_]]:
    """The pixel (row, col) of each direction (N, 3), sensor frame, and whether it lies within the field
    of view (N,) bool: within half the spacing of the lasers next to the top and bottom laser. Beyond the
    field of view a direction takes the nearest edge laser's row. ranges, azimuths: (N,) the directions'
    lengths (``ranges_of``) and azimuths (``azimuths_of``), when the caller has them."""
    p = np.asarray(xyz, np.float32)[:, :3]
    r = ranges_of(p) if ranges is None else ranges
    # the sine of the elevation: the bands are cut where the sines of their edges lie, no arcsin needed
    sine = np.clip(p[:, 2] / np.maximum(r, np.float32(1e-3)), -1.0, 1.0).astype(np.float32, copy=False)
    low, high = _field_of_view(config.elevations_deg)
    n_lasers = len(config.elevations_deg)
    # row 0 is the highest laser
    row = (n_lasers - 1 - laser_band(sine, config.elevations_deg)).astype(np.int32)
    az = azimuths_of(p) if azimuths is None else _checked_rows(azimuths, len(p))
    w = config.cols
    col = np.clip(((np.pi - az) * (w / (2 * np.pi))).astype(np.int32), 0, w - 1)
    return row, col, (sine >= low) & (sine <= high)


@functools.lru_cache(maxsize=16)
def _field_of_view(elevations_deg: tuple[float, ...]) -> tuple[float, float]:
    """The sines of the lowest and highest elevation a return of the field of view may have: half the
    spacing of the lasers next to the bottom and the top laser beyond them."""
    edges = ProjectionConfig(elevations_deg=elevations_deg).band_edges().astype(np.float64)
    e = np.sort(np.deg2rad(np.asarray(elevations_deg, np.float64)))
    return float(np.sin(e[0] - (edges[0] - e[0]))), float(np.sin(e[-1] + (e[-1] - edges[-1])))


@functools.lru_cache(maxsize=16)
def _laser_table(elevations_deg: tuple[float, ...]) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int16]]:
    """The sines of the band edges of ``elevations_deg`` (float32, ascending) and, per bin of sine over
    [-1, 1], the band every sine in it falls in, -1 where the bin or a neighbour holds an edge (those are
    looked up exactly)."""
    edges = np.sin(ProjectionConfig(elevations_deg=elevations_deg).band_edges().astype(np.float64))
    edges = edges.astype(np.float32)
    bounds = (np.arange(_LASER_BINS + 1) * (2.0 / _LASER_BINS) - 1.0).astype(np.float32)
    band = np.searchsorted(edges, bounds)
    table = band[:-1].astype(np.int16)
    edge = band[:-1] != band[1:]
    # a neighbour too: the bin of a sine is computed in float32 and may come out one off
    table[edge | np.roll(edge, 1) | np.roll(edge, -1)] = -1
    return edges, table


def laser_band(sine: npt.NDArray[np.float32], elevations_deg: tuple[float, ...]) -> npt.NDArray[np.intp]:
    """The band of each (N,) float32 sine of an elevation: ``np.searchsorted(sin(band_edges), sine)``
    (float32 sines of the edges), by a look-up table: a third of the time, the same answer to the last
    bit."""
    edges, table = _laser_table(elevations_deg)
    b = np.clip((sine + np.float32(1.0)) * np.float32(_LASER_BINS / 2.0), 0, _LASER_BINS - 1)
    out: npt.NDArray[np.intp] = table[np.nan_to_num(b).astype(np.intp)].astype(np.intp)
    exact = (out < 0) | ~np.isfinite(sine)
    out[exact] = np.searchsorted(edges, sine[exact])
    return out


def band_sines(elevations_deg: tuple[float, ...]) -> npt.NDArray[np.float32]:
    """(lasers - 1,) float32: the sines of the band edges, ascending, as ``laser_band`` cuts them."""
    return _laser_table(elevations_deg)[0].copy()


def nearest_per_pixel(
    pixel: npt.NDArray[np.int64], ranges: npt.NDArray[np.float32], size: int
) -> npt.NDArray[np.float32]:
    """(size,) the least of ``ranges`` (N,) float32 in each flat pixel of ``pixel`` (N,), inf in a pixel of
    none: a scatter, no sort of 10^5 ranges."""
    out = torch.full((size,), float("inf")).scatter_reduce_(
        0, torch.from_numpy(pixel), torch.from_numpy(ranges), reduce="amin"
    )
    result: npt.NDArray[np.float32] = out.numpy()
    return result


def _nearest(
    p: npt.NDArray[np.float32], config: ProjectionConfig, azimuths: npt.NDArray[np.float32] | None
) -> tuple[
    npt.NDArray[np.float32],
    npt.NDArray[np.int32],
    npt.NDArray[np.int32],
    npt.NDArray[np.int64],
    npt.NDArray[np.float32],
    npt.NDArray[np.float32],
]:
    """For returns ``p`` (N, >=3) float32 on a grid of ``repeat`` 1: their ranges (those at the sensor
    itself inf: the zero rows of an organised cloud never show in a pixel), rows, columns and flat pixels,
    the nearest range of every flat pixel (inf in a pixel of none), and their azimuths (``azimuths``, or
    ``azimuths_of`` them where None)."""
    az = azimuths_of(p) if azimuths is None else _checked_rows(azimuths, len(p))
    r = ranges_of(p)
    row, col, _ = pixel_of(p, config, r, az)
    pixel = row.astype(np.int64) * config.cols + col
    rs = np.where(r < MIN_RANGE_M, np.float32(np.inf), r)
    return rs, row, col, pixel, nearest_per_pixel(pixel, rs, config.height * config.cols), az


def _checked(xyz: npt.NDArray[np.floating]) -> npt.NDArray[np.float32]:
    if xyz.ndim != 2 or xyz.shape[1] < 3:
        raise PoleImageError(f"points must be (N, >=3), got {xyz.shape}")
    out: npt.NDArray[np.float32] = np.asarray(xyz, dtype=np.float32)
    return out


def _checked_rows(azimuths: npt.NDArray[np.floating], n: int) -> npt.NDArray[np.float32]:
    """Azimuths given for ``n`` points: (n,) float32, as ``azimuths_of`` makes them."""
    a = np.asarray(azimuths)
    if a.shape != (n,) or a.dtype != np.float32:
        raise PoleImageError(f"azimuths must be ({n},) float32 (azimuths_of), got {a.shape} {a.dtype}")
    return a


def _native(config: ProjectionConfig) -> ProjectionConfig:
    """The grid of ``config``'s firings: its columns divided by ``repeat``."""
    return config.model_copy(update={"cols": config.cols // config.repeat, "repeat": 1})


def nearest_ranges(
    xyz: npt.NDArray[np.floating],
    config: ProjectionConfig,
    azimuths: npt.NDArray[np.float32] | None = None,
) -> npt.NDArray[np.float32]:
    """``project(xyz, config).nearest_range()`` without the rest of the projection (the image's channels,
    which return lies behind which): (rows, cols) metres, the nearest return of each pixel, inf where it
    holds none; the same to the last bit, for what reads only what the sensor saw (the change evidence).
    azimuths: (N,) the points' ``azimuths_of``, when the caller has them."""
    p = _checked(xyz)
    if config.repeat > 1:
        return np.repeat(nearest_ranges(p, _native(config), azimuths), config.repeat, axis=1)
    near = _nearest(p, config, azimuths)[4]
    # as the image's range channel holds it, scaled and back (a NaN pixel shows no return there either)
    out = np.where(np.isfinite(near), near * _SCALE[0] / _SCALE[0], np.float32(np.inf)).astype(np.float32)
    return out.reshape(config.height, config.cols)


def project(
    xyz: npt.NDArray[np.floating],
    config: ProjectionConfig,
    azimuths: npt.NDArray[np.float32] | None = None,
) -> Projection:
    """Project returns onto the range image.

    xyz: (N, >=3) sensor frame, metres (columns past the third are not read). Returns beyond the field of
    view go to the nearest edge band. azimuths: (N,) their ``azimuths_of``, when the caller has them.
    """
    p = _checked(xyz)
    if config.repeat > 1:
        native = project(p, _native(config), azimuths)
        k = config.repeat
        image = np.repeat(native.image, k, axis=2)
        return Projection(
            image, native.row, native.col * k, native.behind, native.rows, config.cols, native.azimuth
        )
    h, w = config.height, config.cols
    rs, row, col, pixel, nearest, az = _nearest(p, config, azimuths)
    behind = rs - nearest[pixel]
    first = np.flatnonzero(behind <= 0.0)
    at = pixel[first]
    image = np.zeros((IMAGE_CHANNELS, h * w), np.float32)
    for c, v in enumerate((rs, p[:, 0], p[:, 1], p[:, 2])):
        image[c, at] = v[first] * _SCALE[c]
    image[4, at] = 1.0
    # NaN (a return at the sensor in a pixel of no other) is behind as well
    return Projection(image.reshape(IMAGE_CHANNELS, h, w), row, col, ~(behind <= BEHIND_M), h, w, az)
