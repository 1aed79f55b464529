"""Local ground estimation: streets are not flat planes, so the ground height is estimated per grid cell.

The lowest return of each cell, cleaned of the below-ground outliers real sensors produce (multipath), then
a grey-scale erosion over a small window: a cell whose lowest return sits on a car roof or a wall top takes
the ground height of its neighbours. Where a whole window sees no ground (under a tree's crown, behind a
hedge or a row of parked cars) its lowest return is no ground either: the ground rises no steeper than
``max_slope`` from the ground seen around it. A point is ground when it lies within ``tolerance_m`` of that
height.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field
from scipy import ndimage


class GroundConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    cell_m: float = Field(1.0, gt=0.05, description="grid cell size")
    window_cells: int = Field(5, ge=1, description="erosion window, cells (odd)")
    tolerance_m: float = Field(0.25, gt=0.0, description="a point this close above the ground is ground")
    outlier_m: float = Field(0.6, gt=0.0, description="cell minima this far below their neighbours are noise")
    max_slope: float = Field(
        0.2, gt=0.0, description="the ground rises at most this many metres a metre from the ground around it"
    )
    max_range_m: float = Field(100.0, gt=1.0)


@dataclass(frozen=True)
class GroundModel:
    """Ground height on a grid in the sensor frame; ``height_at`` looks it up for any (x, y)."""

    origin: tuple[float, float]
    cell_m: float
    heights: npt.NDArray[np.float64]  # (W, H), NaN where nothing was seen

    def height_at(self, x: npt.ArrayLike, y: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Ground height (metres, sensor frame) below each (x, y): its cell's; NaN outside the observed grid.

        Not interpolated between cells (tried 2026-12-24: it took a wall's thin columns at a step between two
        cells' heights away, but moved the real samples' poles and their Pole-Images: kitti07 lost a pole
        and kitti00's Recall@1 fell from 0.538 to 0.417; README, "Detection on every sensor").
        """
        xa = np.asarray(x, dtype=np.float64)
        ya = np.asarray(y, dtype=np.float64)
        i = np.floor((xa - self.origin[0]) / self.cell_m).astype(np.int64)
        j = np.floor((ya - self.origin[1]) / self.cell_m).astype(np.int64)
        ok = (i >= 0) & (j >= 0) & (i < self.heights.shape[0]) & (j < self.heights.shape[1])
        out = np.full(xa.shape, np.nan)
        out[ok] = self.heights[i[ok], j[ok]]
        return out


def estimate_ground(
    points: npt.NDArray[np.float32], config: GroundConfig | None = None
) -> tuple[GroundModel, npt.NDArray[np.bool_]]:
    """Estimate the local ground of one scan.

    points: (N, >=3) float32, sensor frame, metres.
    Returns the ground model and an (N,) mask of ground points.
    """
    cfg = config or GroundConfig()
    z = np.asarray(points[:, 2], dtype=np.float64)
    r = cfg.max_range_m
    n_cells = int(np.ceil(2 * r / cfg.cell_m))
    i = np.floor((points[:, 0] + r) / cfg.cell_m).astype(np.int64)
    j = np.floor((points[:, 1] + r) / cfg.cell_m).astype(np.int64)
    inside = (i >= 0) & (j >= 0) & (i < n_cells) & (j < n_cells)
    flat = np.where(inside, i * n_cells + j, 0)
    lowest_flat = np.full(n_cells * n_cells, np.inf)
    np.minimum.at(lowest_flat, flat[inside], z[inside])
    lowest = lowest_flat.reshape(n_cells, n_cells)
    seen = np.isfinite(lowest)
    # Below-ground outliers: a cell minimum far below the median of its seen neighbours.
    med = _neighbour_median(lowest)
    cleaned = np.where(seen & (lowest < med - cfg.outlier_m), med, lowest)
    ground = np.where(seen, ndimage.grey_erosion(cleaned, size=cfg.window_cells, mode="nearest"), np.nan)
    ground = _bounded_by_slope(ground, cfg.max_slope * cfg.cell_m)
    h = np.where(inside, ground.ravel()[flat], np.nan)
    mask = np.isfinite(h) & (z - h < cfg.tolerance_m)
    # The erosion sits low on slopes (by the slope times half the window); the mean height of each cell's
    # ground returns does not. Below-ground noise does not pull the mean.
    on = mask & (z - h > -cfg.outlier_m)
    counts = np.bincount(flat[on], minlength=n_cells * n_cells)
    sums = np.bincount(flat[on], weights=z[on], minlength=n_cells * n_cells)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (sums / counts).reshape(n_cells, n_cells)
    refined = np.where(counts.reshape(n_cells, n_cells) > 0, mean, ground)
    return GroundModel(origin=(-r, -r), cell_m=cfg.cell_m, heights=refined), mask


def _bounded_by_slope(heights: npt.NDArray[np.float64], rise: float) -> npt.NDArray[np.float64]:
    """``heights`` lowered where they rise more than ``rise`` a cell above another cell's up to 12 cells
    away: the least over those cells c of height(c) + rise * distance (in cells), unseen cells kept NaN.

    Under a tree's crown no ray reaches the ground, and a window's lowest return is the crown's underside,
    2-4 m up: the crown's lower leaves then stood in the pole search's band as a pole's shaft does.
    """
    work = np.where(np.isfinite(heights), heights, np.inf)
    k = np.arange(-3, 4)
    cone = -rise * np.hypot(k[:, None], k[None, :])  # grey_erosion takes min(input - structure)
    # each pass reaches three cells farther: four reach 12 cells, beyond which the ground allowed would be
    # more than 2.4 m above (at 0.2 a metre) and no longer keep a crown out of the pole search's band
    for _ in range(4):
        lowered = ndimage.grey_erosion(work, structure=cone, mode="constant", cval=np.inf)
        if not (lowered < work).any():
            break
        work = lowered
    return np.where(np.isfinite(heights), work, np.nan)


def _neighbour_median(lowest: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Per cell: the median of the lowest returns in its 3x3 neighbourhood (unseen cells ignored)."""
    padded = np.pad(lowest, 1, constant_values=np.inf)
    w, h = lowest.shape
    stack = np.stack([padded[di : di + w, dj : dj + h] for di in range(3) for dj in range(3)])
    stack = np.sort(stack, axis=0)  # unseen cells (inf) sort last
    count = np.isfinite(stack).sum(axis=0)
    pick = np.clip((count - 1) // 2, 0, 8)
    med = np.take_along_axis(stack, pick[None], axis=0)[0]
    return np.where(count > 0, med, lowest)
