"""What changed around a pole, in words and as a difference image.

Reference and observed Pole-Images are compared in world bearings (column 0 = east, counter-clockwise). A
cell the observations hold and the reference (widened by one cell) does not is "added"; a reference cell the
observations could have seen, but did not hold, is "removed". One scan sees a pole from one side, so only the
half facing the sensor counts as seen (``visible_deg`` either side of the bearing toward the sensor).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from poleimage.descriptor.image import PoleImageConfig
from poleimage.errors import PoleImageError

U8 = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class Region:
    """A connected group of added or removed cells: bearings in degrees (world, counter-clockwise from east;
    ``bearing_to`` may exceed 360 when it wraps), heights in metres above the pole's base."""

    kind: str
    cells: int
    bearing_from_deg: float
    bearing_to_deg: float
    z_from_m: float
    z_to_m: float

    def describe(self) -> str:
        b0, b1 = self.bearing_from_deg % 360, self.bearing_to_deg % 360
        return (
            f"{self.kind} at bearing {b0:.0f}-{b1:.0f} deg, "
            f"{self.z_from_m:.1f}-{self.z_to_m:.1f} m above the base "
            f"({self.cells} cells)"
        )


@dataclass(frozen=True)
class Explanation:
    """added, removed: (rows, cols) uint8 masks; seen: (cols,) bool bearings the observations covered."""

    added: U8
    removed: U8
    seen: npt.NDArray[np.bool_]
    regions: tuple[Region, ...]

    @property
    def text(self) -> str:
        if not self.regions:
            return "no region of returns added or removed"
        return "; ".join(r.describe() for r in self.regions)


def visible_columns(
    sensor_bearings_deg: npt.ArrayLike, cols: int = 360, visible_deg: float = 75.0
) -> npt.NDArray[np.bool_]:
    """(cols,) bool: the bearings around a pole within ``visible_deg`` of the bearing toward any sensor."""
    centre = (np.arange(cols) + 0.5) * 360.0 / cols
    seen = np.zeros(cols, bool)
    for b in np.atleast_1d(np.asarray(sensor_bearings_deg, dtype=np.float64)):
        diff = np.abs((centre - b + 180.0) % 360.0 - 180.0)
        seen |= diff <= visible_deg
    return seen


def explain(
    reference: npt.ArrayLike,
    observed: npt.ArrayLike,
    sensor_bearings_deg: npt.ArrayLike,
    config: PoleImageConfig | None = None,
    min_cells: int = 8,
    visible_deg: float = 75.0,
) -> Explanation:
    """Compare a reference Pole-Image (rows, cols) with observed ones ((K, rows, cols), world bearings, the
    bearing from the pole toward the sensor of each given in ``sensor_bearings_deg`` (K,))."""
    cfg = config or PoleImageConfig()
    ref = np.asarray(reference).astype(bool)
    obs = np.asarray(observed).astype(bool)
    if obs.ndim == 2:
        obs = obs[None]
    if ref.shape != (cfg.rows, cfg.cols) or obs.shape[1:] != ref.shape:
        raise PoleImageError(f"images must be {(cfg.rows, cfg.cols)}, got {ref.shape} and {obs.shape[1:]}")
    seen = visible_columns(sensor_bearings_deg, cfg.cols, visible_deg)
    union = obs.any(axis=0)
    grow = np.ones((3, 3), bool)
    ref_wide = ndimage.binary_dilation(ref, grow, border_value=0) | np.roll(ref, 1, 1) | np.roll(ref, -1, 1)
    obs_wide = (
        ndimage.binary_dilation(union, grow, border_value=0) | np.roll(union, 1, 1) | np.roll(union, -1, 1)
    )
    added = union & ~ref_wide
    removed = ref & ~obs_wide & seen[None, :]
    regions: list[Region] = []
    for kind, mask in (("added", added), ("removed", removed)):
        regions += _regions(kind, mask, cfg, min_cells)
    regions.sort(key=lambda r: -r.cells)
    return Explanation(added.astype(np.uint8), removed.astype(np.uint8), seen, tuple(regions))


def _regions(kind: str, mask: npt.NDArray[np.bool_], cfg: PoleImageConfig, min_cells: int) -> list[Region]:
    # roll an empty bearing to column 0 first, so that a region across 0 deg stays one region
    empty = np.flatnonzero(~mask.any(axis=0))
    shift = int(empty[0]) if len(empty) else 0
    lab, _ = ndimage.label(np.roll(mask, -shift, axis=1), structure=np.ones((3, 3), bool))
    col_deg = 360.0 / cfg.cols
    out: list[Region] = []
    for i, sl in enumerate(ndimage.find_objects(lab), start=1):
        if sl is None:
            continue
        rows, cols = sl
        cells = int((lab[sl] == i).sum())
        if cells < min_cells:
            continue
        c0 = (cols.start + shift) % cfg.cols
        out.append(
            Region(
                kind,
                cells,
                c0 * col_deg,
                (c0 + cols.stop - cols.start) * col_deg,
                cfg.min_height_m + rows.start * cfg.row_m,
                cfg.min_height_m + rows.stop * cfg.row_m,
            )
        )
    return out


def difference_rgb(reference: npt.ArrayLike, observed: npt.ArrayLike, explanation: Explanation) -> U8:
    """(rows, cols, 3) uint8 picture, row 0 at the top being the highest band: cells in both grey, added
    green, removed red, bearings never seen darkened."""
    ref = np.asarray(reference).astype(bool)
    obs: npt.NDArray[np.bool_] = np.asarray(observed).astype(bool)
    if obs.ndim == 3:
        obs = np.asarray(obs.any(axis=0))
    img = np.full((*ref.shape, 3), 255, np.uint8)
    img[:, ~explanation.seen] = (228, 228, 228)
    img[ref & obs] = (110, 110, 110)
    img[ref & ~obs] = (190, 190, 190)
    img[obs & ~ref] = (150, 150, 150)
    img[explanation.added.astype(bool)] = (30, 160, 60)
    img[explanation.removed.astype(bool)] = (210, 40, 40)
    return img[::-1]
