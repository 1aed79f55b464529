"""The plan view: the static returns of many scans seen from above, counted on square tiles of the map frame,
so that a reader of the map sees the streets, the walls and the trees the poles stand among.

A scan gives its returns once per small cell and kind (``scan_plan``, sensor frame, cheap to send between
processes); the caller puts them in the world and counts them into the tiles of each level (``accumulate``);
``render`` draws a tile. Level 0 has ``CELL_M`` metre pixels, each further level ``LEVEL_FACTOR`` times
coarser, so a few tiles show a whole city.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from poleimage.errors import PoleImageError
from poleimage.segmentation import FOLIAGE, STATIC

CELL_M = 0.5  # level 0's pixel
TILE_PX = 256  # pixels on a side of every tile
LEVEL_FACTOR = 8  # each level's pixel is this many of the level below
LEVELS = 3  # 0.5 m, 4 m and 32 m pixels: tiles of 128 m, 1 km and 8 km
SCAN_CELL_M = 0.25  # a scan's returns are kept once per cell of this size and kind
MAX_COUNT = np.iinfo(np.uint8).max  # a pixel counts its scans up to this (drawn full from 7)

# the kinds of return the plan counts, its channels
GROUND, STRUCTURE, TREE = 0, 1, 2
KINDS = 3


class PlanError(PoleImageError):
    """A plan tile that cannot be read (a blob of the wrong size) or a level that does not exist."""


@dataclass(frozen=True)
class PlanPoints:
    """One scan's returns for the plan view. xy: (K, 2) float32, the centres of the ``SCAN_CELL_M`` cells its
    static returns fell in, sensor frame, metres; kind: (K,) uint8, GROUND, STRUCTURE or TREE (one row per
    cell and kind)."""

    xy: npt.NDArray[np.float32]
    kind: npt.NDArray[np.uint8]

    def to_world(self, pose: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """The cells in the world: pose (4, 4) sensor to world. Returns (K, 2) float64, metres."""
        t = np.asarray(pose, np.float64).reshape(4, 4)
        xy = self.xy.astype(np.float64)
        return xy @ t[:2, :2].T + t[:2, 3]


def scan_plan(
    points: npt.NDArray[np.float32],
    ground: npt.NDArray[np.bool_],
    labels: npt.NDArray[np.uint8],
    max_range_m: float,
) -> PlanPoints:
    """What one scan adds to the plan view. points: (N, >=3) float32 sensor frame, metres; ground: (N,) bool,
    the returns on the ground; labels: (N,) uint8, the segmenter's classes. Vehicles and people are left out
    (they move), so are returns beyond ``max_range_m`` (the ground is told only that far)."""
    if not (len(points) == len(ground) == len(labels)):
        raise PlanError(f"{len(points)} points, {len(ground)} ground flags and {len(labels)} labels")
    # a dense grid over the range and one bincount: ten times faster than a unique of the points
    half = int(np.ceil(max_range_m / SCAN_CELL_M))
    side = 2 * half + 1
    x, y = points[:, 0], points[:, 1]
    near = x * x + y * y <= max_range_m**2
    # the far ones' cells are never counted; clipped so that none overflows
    ix = np.clip(np.floor(x * (1.0 / SCAN_CELL_M)), -half, half).astype(np.int32)
    iy = np.clip(np.floor(y * (1.0 / SCAN_CELL_M)), -half, half).astype(np.int32)
    kind = np.where(ground, GROUND, np.where(labels == FOLIAGE, TREE, STRUCTURE)).astype(np.int32)
    keep = near & (ground | (labels == STATIC) | (labels == FOLIAGE))
    key = (kind * side + (ix + half)) * side + (iy + half)
    key[~keep] = KINDS * side * side  # one bin more for what is left out
    hits = np.bincount(key, minlength=KINDS * side * side + 1)[:-1]
    k, cx, cy = np.unravel_index(np.flatnonzero(hits), (KINDS, side, side))
    xy_out = (np.column_stack([cx, cy]) - half + 0.5) * SCAN_CELL_M
    return PlanPoints(xy_out.astype(np.float32), k.astype(np.uint8))


_BITS = 29  # per axis: +-2^28 pixels is +-134,000 km at 0.5 m, a linear key fits an int64


def _unique_cells(
    cells: npt.NDArray[np.int64], kind: npt.NDArray[np.uint8]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """The distinct (cell x, cell y, kind) of cells (K, 2) int64 and kind (K,), as three arrays (a 1-D unique
    of one int64 key: ten times faster than a unique of rows)."""
    off = 1 << (_BITS - 1)
    key = (((cells[:, 0] + off) << _BITS) | (cells[:, 1] + off)) << 2 | kind.astype(np.int64)
    u = np.unique(key)
    return (u >> (_BITS + 2)) - off, ((u >> 2) & ((1 << _BITS) - 1)) - off, u & 3


def cell_m(level: int) -> float:
    """The pixel of ``level``, metres."""
    if not 0 <= level < LEVELS:
        raise PlanError(f"plan level {level} does not exist (levels 0-{LEVELS - 1})")
    return float(CELL_M * LEVEL_FACTOR**level)


def tile_m(level: int) -> float:
    """The side of a tile of ``level``, metres."""
    return cell_m(level) * TILE_PX


def tile_bounds(level: int, tx: int, ty: int) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) of tile (tx, ty) of ``level``, map frame, metres."""
    s = tile_m(level)
    return tx * s, ty * s, (tx + 1) * s, (ty + 1) * s


def empty_tile() -> npt.NDArray[np.uint8]:
    """(KINDS, TILE_PX, TILE_PX) uint8 counts, row 0 at the tile's top (its largest y)."""
    return np.zeros((KINDS, TILE_PX, TILE_PX), np.uint8)


def accumulate(
    tiles: dict[tuple[int, int], npt.NDArray[np.uint8]],
    world_xy: npt.NDArray[np.float64],
    kind: npt.NDArray[np.uint8],
    level: int,
) -> set[tuple[int, int]]:
    """Count returns into the tiles of ``level``: world_xy (K, 2) metres, kind (K,) uint8. ``tiles`` maps
    (tx, ty) to counts (``empty_tile``); a missing tile is made. Each pixel counts a scan's cells in it once
    per kind (a pixel seen by many scans is dark, one glimpse is faint), saturating at 255. Returns the
    tiles touched."""
    px = np.floor(np.asarray(world_xy, np.float64).reshape(-1, 2) / cell_m(level)).astype(np.int64)
    if not len(px):
        return set()
    # one count per scan, pixel and kind: a coarse pixel holds many of the scan's cells
    x, y, k = _unique_cells(px, kind)
    tx, ty = np.floor_divide(x, TILE_PX), np.floor_divide(y, TILE_PX)
    col, row = x - tx * TILE_PX, TILE_PX - 1 - (y - ty * TILE_PX)
    flat = np.ravel_multi_index((k, row, col), (KINDS, TILE_PX, TILE_PX))
    # the cells by tile: one sort of a linear key (distinct pixels and kinds: each counted once)
    tkey = ((tx + (1 << 30)) << 31) | (ty + (1 << 30))
    order = np.argsort(tkey, kind="stable")
    tkey, flat, tx, ty = tkey[order], flat[order], tx[order], ty[order]
    starts = np.flatnonzero(np.r_[True, tkey[1:] != tkey[:-1]])
    touched: set[tuple[int, int]] = set()
    for a, b in zip(starts, np.r_[starts[1:], len(tkey)], strict=True):
        key = (int(tx[a]), int(ty[a]))
        view = tiles.setdefault(key, empty_tile()).reshape(-1)
        idx = flat[a:b]
        view[idx] = np.minimum(view[idx].astype(np.int64) + 1, MAX_COUNT).astype(np.uint8)
        touched.add(key)
    return touched


def pack_tile(counts: npt.NDArray[np.uint8]) -> bytes:
    """A tile's counts as a compressed blob (most of a tile is empty: a few kB)."""
    return zlib.compress(np.ascontiguousarray(counts, "u1").tobytes(), 1)


def unpack_tile(blob: bytes) -> npt.NDArray[np.uint8]:
    """The counts ``pack_tile`` packed."""
    raw = zlib.decompress(blob)
    if len(raw) != KINDS * TILE_PX * TILE_PX:
        raise PlanError(f"a plan tile of {len(raw)} bytes, not {KINDS * TILE_PX * TILE_PX}")
    return np.frombuffer(raw, "u1").reshape(KINDS, TILE_PX, TILE_PX).astype(np.uint8)


# what each kind looks like: the ground a pale grey, walls and other structure dark, trees green
_INK = np.array([[222, 222, 218], [70, 74, 82], [96, 160, 96]], np.float64)


def render(counts: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """A tile as (TILE_PX, TILE_PX, 4) uint8 RGBA: transparent where no scan saw anything, pale where the
    ground was seen, trees green and structure dark over it, stronger the more scans saw them (log scale,
    full at 7 scans)."""
    if counts.shape != (KINDS, TILE_PX, TILE_PX):
        raise PlanError(f"plan counts of shape {counts.shape}, not {(KINDS, TILE_PX, TILE_PX)}")
    strength = np.clip(np.log2(1.0 + counts.astype(np.float64)) / 3.0, 0.0, 1.0)  # (KINDS, H, W)
    seen = counts.sum(axis=0) > 0
    rgb = np.where(seen[..., None], _INK[GROUND], 255.0)  # (H, W, 3)
    for k in (TREE, STRUCTURE):  # structure paints over trees
        a = strength[k][..., None]
        rgb = rgb * (1.0 - a) + _INK[k] * a
    alpha = np.where(counts[STRUCTURE] + counts[TREE] > 0, 255.0, np.where(seen, 200.0, 0.0))
    return np.round(np.dstack([rgb, alpha])).astype(np.uint8)
