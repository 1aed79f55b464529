"""The Pole-Image: a pole's surroundings in pole-centric polar coordinates, as a binary occupancy image.

Every return within ``radius_m`` of the pole's axis goes to the cell of its bearing around the axis (one
column per degree) and its height above the ground at the pole's base (one row per ``row_m``); a cell is 1
where any return falls. The pole's own returns (within its radius plus a margin) are left out: every pole
looks alike, its surroundings do not. Row 0 is the lowest band; column 0 is the bearing of the frame's +x
axis, counter-clockwise.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from poleimage.errors import PoleImageError

Image = npt.NDArray[np.uint8]


class Anchor(Protocol):
    """Where a Pole-Image is drawn: a pole's axis (x, y), its base height z and its radius, metres."""

    @property
    def x(self) -> float: ...
    @property
    def y(self) -> float: ...
    @property
    def z(self) -> float: ...
    @property
    def radius(self) -> float: ...


class PoleImageConfig(BaseModel):
    """The image's geometry. Defaults: the paper's 80 x 360 image within 3 m of the axis."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    radius_m: float = Field(3.0, gt=0.0, description="returns within this distance of the axis count")
    rows: int = Field(80, ge=1, description="height bands")
    cols: int = Field(360, ge=8, description="bearing columns (360: one per degree)")
    min_height_m: float = Field(0.2, description="lowest band's bottom above the pole's base (ground below)")
    max_height_m: float = Field(4.2, description="highest band's top above the pole's base")
    own_margin_m: float = Field(
        0.15, ge=0.0, description="returns this close beyond the pole's radius are its own"
    )

    @property
    def row_m(self) -> float:
        return (self.max_height_m - self.min_height_m) / self.rows


def local_points(
    points: npt.ArrayLike, anchor: Anchor, config: PoleImageConfig | None = None
) -> npt.NDArray[np.float64]:
    """The returns that make ``anchor``'s Pole-Image: (M, 3) float64 (dx, dy, dz) relative to the axis at the
    base, within the radius and the height band, the pole's own returns left out.

    points: (N, >=3) x, y, z in metres, in the same frame as the anchor.
    """
    return _local_with_index(np.asarray(points), anchor, config or PoleImageConfig())[0]


def _local_with_index(
    pts: npt.NDArray[Any], anchor: Anchor, cfg: PoleImageConfig
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """``local_points``, the rows of ``pts`` they come from, and the rows of the pole's own returns (within
    its radius and margin, in the height band)."""
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise PoleImageError(f"points must be (N, >=3), got {pts.shape}")
    # a box test on the raw columns first: one scan has 10^5 returns, a pole's surroundings 10^3
    near = np.flatnonzero(
        (np.abs(pts[:, 0] - anchor.x) < cfg.radius_m) & (np.abs(pts[:, 1] - anchor.y) < cfg.radius_m)
    )
    rel = np.asarray(pts[near, :3], dtype=np.float64) - np.array([anchor.x, anchor.y, anchor.z])
    r = np.hypot(rel[:, 0], rel[:, 1])
    band = (rel[:, 2] >= cfg.min_height_m) & (rel[:, 2] < cfg.max_height_m)
    own = r < anchor.radius + cfg.own_margin_m
    keep = band & (r < cfg.radius_m) & ~own
    return np.asarray(rel[keep], dtype=np.float64), near[keep], near[band & own]


def pole_image(points: npt.ArrayLike, anchor: Anchor, config: PoleImageConfig | None = None) -> Image:
    """The Pole-Image of ``anchor``: (rows, cols) uint8 of 0 and 1, by default (80, 360).

    points: (N, >=3) x, y, z in metres, in the anchor's frame: one scan in the sensor frame, or the scans of
    a pass registered into the world frame (the denser view after approaching a pole).
    """
    cfg = config or PoleImageConfig()
    return image_from_local(local_points(points, anchor, cfg), cfg)


def image_from_local(rel: npt.NDArray[np.float64], config: PoleImageConfig | None = None) -> Image:
    """Rasterise (M, 3) axis-relative returns (from ``local_points``) into a Pole-Image."""
    cfg = config or PoleImageConfig()
    img = np.zeros((cfg.rows, cfg.cols), np.uint8)
    if len(rel) == 0:
        return img
    bearing = np.mod(np.arctan2(rel[:, 1], rel[:, 0]), 2 * np.pi)
    col = np.minimum((bearing * (cfg.cols / (2 * np.pi))).astype(np.int64), cfg.cols - 1)
    row = np.clip(((rel[:, 2] - cfg.min_height_m) / cfg.row_m).astype(np.int64), 0, cfg.rows - 1)
    img[row, col] = 1
    return img


def pole_images(
    points: npt.ArrayLike,
    anchors: Sequence[Anchor],
    config: PoleImageConfig | None = None,
    rotation: npt.NDArray[np.float64] | None = None,
) -> npt.NDArray[np.uint8]:
    """The Pole-Images of every anchor of one scan: (P, rows, cols) uint8, each as ``pole_image`` draws it.

    rotation: optional (3, 3); the returns around each anchor are turned by it before they are drawn
    (bearings in the world frame: the rotation of the scan's pose).
    """
    cfg = config or PoleImageConfig()
    out = np.zeros((len(anchors), cfg.rows, cfg.cols), np.uint8)
    for k, rel in enumerate(local_point_sets(points, anchors, cfg)):
        out[k] = image_from_local(rel if rotation is None else rel @ rotation.T, cfg)
    return out


def local_point_sets(
    points: npt.ArrayLike, anchors: Sequence[Anchor], config: PoleImageConfig | None = None
) -> list[npt.NDArray[np.float64]]:
    """``local_points`` of every anchor of one scan: one (M_k, 3) float64 array per anchor."""
    return [rel for rel, _, _ in local_point_index_sets(points, anchors, config)]


def local_point_index_sets(
    points: npt.ArrayLike, anchors: Sequence[Anchor], config: PoleImageConfig | None = None
) -> list[tuple[npt.NDArray[np.float64], npt.NDArray[np.int64], npt.NDArray[np.int64]]]:
    """``local_points`` of every anchor of one scan, each with the rows of ``points`` it holds and the rows
    of the anchor's own returns: one ((M_k, 3) float64, (M_k,) int64, (O_k,) int64) triple per anchor (the
    rows pick the returns' labels, say).

    The points are binned once into cells as wide as the image's radius, so that each anchor looks at the
    3 x 3 cells around it instead of the whole scan.
    """
    cfg = config or PoleImageConfig()
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise PoleImageError(f"points must be (N, >=3), got {pts.shape}")
    none = (np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64))
    if not anchors or len(pts) == 0:
        return [none for _ in anchors]
    size = cfg.radius_m
    # only the returns within the radius of the anchors' bounding box can count
    ax = np.array([a.x for a in anchors], np.float64)
    ay = np.array([a.y for a in anchors], np.float64)
    lo = np.array([ax.min() - size, ay.min() - size])
    x, y = pts[:, 0], pts[:, 1]
    inside = np.flatnonzero((x >= lo[0]) & (x < ax.max() + size) & (y >= lo[1]) & (y < ay.max() + size))
    if len(inside) == 0:
        return [none for _ in anchors]
    # column by column: gathering whole rows of the scan costs more than all the rest
    ci_ = ((x[inside].astype(np.float64) - lo[0]) / size).astype(np.int64)
    cj_ = ((y[inside].astype(np.float64) - lo[1]) / size).astype(np.int64)
    n_i, n_j = int(ci_.max()) + 1, int(cj_.max()) + 1
    key = ci_ * n_j + cj_
    # small integer keys sort by radix (linear time); a scan spans a few thousand cells
    order = np.argsort(key.astype(np.int16) if n_i * n_j < 2**15 else key, kind="stable")
    starts = np.searchsorted(key[order], np.arange(n_i * n_j + 1))
    out: list[tuple[npt.NDArray[np.float64], npt.NDArray[np.int64], npt.NDArray[np.int64]]] = []
    for a in anchors:
        ci, cj = int(np.floor((a.x - lo[0]) / size)), int(np.floor((a.y - lo[1]) / size))
        parts = [
            order[starts[i * n_j + j] : starts[i * n_j + j + 1]]
            for i in range(max(ci - 1, 0), min(ci + 2, n_i))
            for j in range(max(cj - 1, 0), min(cj + 2, n_j))
        ]
        if not parts:
            out.append(none)
            continue
        rows = inside[np.concatenate(parts)]
        rel, idx, own = _local_with_index(pts[rows], a, cfg)
        out.append((rel, rows[idx], rows[own]))
    return out
