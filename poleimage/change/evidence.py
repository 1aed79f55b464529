"""Visibility-aware change evidence around a pole: what a pass saw occupied or free, against the reference.

A pole's 3 m cylinder is a voxel grid in world coordinates, its base at the pole's foot. Every scan votes in
it: the static returns it holds are *hits*; every ray from the sensor to a return (any return: a ray that
ends on a parked car has still crossed free space on its way) marks the cells it crosses before its end as
*free*; foliage returns are counted apart, because leaves move with the wind and the season. A cell is
occupied, free or unknown (never seen, or seen only behind something) by the rule of ``cell_states``.

Two sets of votes (the reference, accumulated over the accepted passes, and one pass) are compared only
where both saw, as Khronos's rays vote present, absent, occluded or no overlap, and as LT-mapper keeps
positive and negative changes as two maps: *added* = occupied now where the reference saw free space,
*removed* = occupied in the reference where the pass now sees free space; a cell next to an occupied one of
the other side is no evidence (a surface a little off, a voxel boundary); neither is a cell next to foliage.
Connected added or removed cells make a region with its volume, height range and bearing from the pole.

    grid = CylinderGrid.around(pole_xyz)                       # (nx, ny, nz) cells, world frame
    ref = Votes.empty(grid); ref += grid.votes(points, labels, origin)   # one scan's votes
    evidence = compare(grid, ref, current)                     # regions, score, what was unknown
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy import ndimage

from poleimage.errors import PoleImageError
from poleimage.segmentation.classes import FOLIAGE, STATIC

U16 = npt.NDArray[np.uint16]
BoolGrid = npt.NDArray[np.bool_]
RegionKind = Literal["added", "removed"]


class EvidenceConfig(BaseModel):
    """The grid around a pole and the rule that turns votes into occupied, free and unknown cells."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    radius_m: float = Field(3.0, gt=0.0, description="the cylinder around the pole's axis, metres")
    voxel_m: float = Field(0.2, gt=0.01, description="cell edge, metres")
    z_from_m: float = Field(0.25, description="the grid's bottom above the pole's base (the ground left out)")
    z_to_m: float = Field(3.85, description="the grid's top above the pole's base, metres")
    max_range_m: float = Field(25.0, gt=0.0, description="returns farther from the sensor do not vote")
    min_hits: int = Field(1, ge=1, description="hits an occupied cell needs ...")
    occupied_share: float = Field(0.2, gt=0.0, le=1.0, description="... and their share of its votes")
    min_free: int = Field(2, ge=1, description="rays a free cell needs, none of them ending in it")
    clearance_cells: int = Field(1, ge=0, description="cells next to the other side's returns: no evidence")
    min_region_cells: int = Field(2, ge=1, description="smaller regions are dropped")

    @model_validator(mode="after")
    def _check(self) -> EvidenceConfig:
        if self.z_to_m <= self.z_from_m:
            raise ValueError(f"z_to_m ({self.z_to_m}) must lie above z_from_m ({self.z_from_m})")
        return self

    @property
    def shape(self) -> tuple[int, int, int]:
        n = int(np.ceil(2 * self.radius_m / self.voxel_m))
        return n, n, int(np.ceil((self.z_to_m - self.z_from_m) / self.voxel_m))


@dataclass
class Votes:
    """Per cell of a grid, (nx, ny, nz) uint16 each: static returns in it (``hits``), foliage returns in it,
    and rays that crossed it to a return beyond (``free``); ``scans`` that voted."""

    hits: U16
    foliage: U16
    free: U16
    scans: int = 0

    @classmethod
    def empty(cls, shape: tuple[int, int, int]) -> Votes:
        z = np.zeros(shape, np.uint16)
        return cls(hits=z, foliage=z.copy(), free=z.copy(), scans=0)

    def __iadd__(self, other: Votes) -> Votes:
        if other.hits.shape != self.hits.shape:
            raise PoleImageError(f"votes of grids {other.hits.shape} and {self.hits.shape} do not add")
        for name in ("hits", "foliage", "free"):
            a = getattr(self, name).astype(np.int32) + getattr(other, name)
            setattr(self, name, np.minimum(a, np.iinfo(np.uint16).max).astype(np.uint16))
        self.scans += other.scans
        return self


@dataclass(frozen=True)
class CellStates:
    """(nx, ny, nz) bool each, inside the cylinder only: occupied, free, foliage; the rest is unknown."""

    occupied: BoolGrid
    free: BoolGrid
    foliage: BoolGrid

    @property
    def seen(self) -> BoolGrid:
        out: BoolGrid = self.occupied | self.free | self.foliage
        return out


@dataclass(frozen=True)
class CylinderGrid:
    """The voxel grid of one pole's cylinder: ``base`` (3,) the pole's foot, world frame, metres; the cells
    of ``inside`` lie within ``config.radius_m`` of the axis."""

    base: npt.NDArray[np.float64]
    config: EvidenceConfig
    inside: BoolGrid = field(repr=False)

    @classmethod
    def around(cls, base: npt.ArrayLike, config: EvidenceConfig | None = None) -> CylinderGrid:
        cfg = config or EvidenceConfig()
        b = np.asarray(base, np.float64).reshape(3)
        nx, ny, nz = cfg.shape
        cx = (np.arange(nx) + 0.5) * cfg.voxel_m - nx * cfg.voxel_m / 2
        cy = (np.arange(ny) + 0.5) * cfg.voxel_m - ny * cfg.voxel_m / 2
        disc = np.hypot(cx[:, None], cy[None, :]) <= cfg.radius_m
        return cls(b, cfg, np.repeat(disc[:, :, None], nz, axis=2))

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.config.shape

    @property
    def lower(self) -> npt.NDArray[np.float64]:
        """The grid's lowest corner, world frame (3,)."""
        nx, ny, _ = self.shape
        v = self.config.voxel_m
        out: npt.NDArray[np.float64] = self.base + np.array([-nx * v / 2, -ny * v / 2, self.config.z_from_m])
        return out

    @property
    def upper(self) -> npt.NDArray[np.float64]:
        out: npt.NDArray[np.float64] = self.lower + np.array(self.shape, np.float64) * self.config.voxel_m
        return out

    def cell_centres(self, cells: npt.NDArray[np.intp]) -> npt.NDArray[np.float64]:
        """(K, 3) world centres of (K, 3) cell indices."""
        out: npt.NDArray[np.float64] = self.lower + (cells + 0.5) * self.config.voxel_m
        return out

    def votes(
        self,
        points: npt.NDArray[np.floating],
        labels: npt.NDArray[np.uint8],
        origin: npt.ArrayLike,
    ) -> Votes:
        """One scan's votes. points: (N, >=3) world frame, metres; labels: (N,) the segmenter's classes
        (STATIC, VEHICLE, PERSON, FOLIAGE); origin: (3,) the sensor's position, world frame."""
        pts = np.asarray(points, np.float64)[:, :3]
        if len(labels) != len(pts):
            raise PoleImageError(f"{len(labels)} labels for {len(pts)} points")
        o = np.asarray(origin, np.float64).reshape(3)
        cfg = self.config
        out = Votes.empty(self.shape)
        out.scans = 1
        d = pts - o
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        ok = (length > 1e-3) & (length <= cfg.max_range_m)
        pts, d, length, labels = pts[ok], d[ok], length[ok], labels[ok]
        lo, hi = self.lower, self.upper
        # the returns inside: static ones are hits, foliage counted apart, vehicles and people nothing
        for lab, grid in ((STATIC, out.hits), (FOLIAGE, out.foliage)):
            flat, _ = self._flat_cells(pts[labels == lab])
            np.add.at(grid.reshape(-1), flat, 1)
        # the rays: clip each segment (origin -> a little short of its return) to the grid's box (slabs)
        stop = np.clip(1.0 - 0.75 * cfg.voxel_m / np.maximum(length, 1e-9), 0.0, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t0 = (lo - o) * inv
            t1 = (hi - o) * inv
        tmin = np.where(np.isnan(t0), -np.inf, np.minimum(t0, t1)).max(axis=1)
        tmax = np.where(np.isnan(t1), np.inf, np.maximum(t0, t1)).min(axis=1)
        # a ray parallel to a slab lies inside it or never meets it
        parallel = d == 0.0
        outside = parallel & ((o < lo) | (o > hi))
        t_in = np.maximum(tmin, 0.0)
        t_out = np.minimum(tmax, stop)
        cross = (t_in < t_out) & ~outside.any(axis=1)
        if not cross.any():
            return out
        t_in, t_out, d_c, len_c = t_in[cross], t_out[cross], d[cross], length[cross]
        # samples every half cell along each clipped segment; a cell counts once per ray
        step = 0.5 * cfg.voxel_m / len_c
        n = np.ceil((t_out - t_in) / step).astype(np.int64) + 1
        ray = np.repeat(np.arange(len(n)), n)
        first = np.repeat(np.cumsum(n) - n, n)
        k = np.arange(int(n.sum())) - first
        t = np.minimum(t_in[ray] + k * step[ray], t_out[ray])
        samples = o + t[:, None] * d_c[ray]
        cells, kept = self._flat_cells(samples)
        key = np.unique(ray[kept] * out.free.size + cells)
        np.add.at(out.free.reshape(-1), key % out.free.size, 1)
        return out

    def _flat_cells(
        self, pts: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
        """The flat cell index of each point (M,) (N, 3) that lies inside the cylinder, and which those are
        (N,) bool."""
        idx = np.floor((pts - self.lower) / self.config.voxel_m).astype(np.int64)
        kept: npt.NDArray[np.bool_] = np.all((idx >= 0) & (idx < np.array(self.shape)), axis=1)
        flat = np.ravel_multi_index(tuple(idx[kept].T), self.shape).astype(np.int64)
        inside = self.inside.reshape(-1)[flat]
        kept[kept] = inside
        return flat[inside], kept


def cell_states(votes: Votes, grid: CylinderGrid) -> CellStates:
    """The one rule: a cell is occupied with at least ``min_hits`` static returns that make at least
    ``occupied_share`` of its votes; free with at least ``min_free`` rays through it and fewer hits than
    that share; foliage where foliage returns outnumber static ones; unknown otherwise."""
    cfg = grid.config
    hits = votes.hits.astype(np.float64)
    total = hits + votes.free
    foliage = (votes.foliage > 0) & (votes.foliage >= votes.hits) & grid.inside
    occupied = (hits >= cfg.min_hits) & (hits >= cfg.occupied_share * total) & grid.inside & ~foliage
    free = (votes.free >= cfg.min_free) & (hits < cfg.occupied_share * total) & grid.inside & ~foliage
    return CellStates(occupied, free, foliage)


@dataclass(frozen=True)
class ChangeRegion:
    """A connected group of added or removed cells. volume_m3: their volume; z_from_m, z_to_m: heights above
    the pole's base; bearing_deg: of the region's centre from the pole (world, counter-clockwise from east);
    distance_m: from the pole's axis; centre: (3,) world frame."""

    kind: RegionKind
    cells: int
    volume_m3: float
    z_from_m: float
    z_to_m: float
    bearing_deg: float
    distance_m: float
    centre: tuple[float, float, float]

    def describe(self) -> str:
        return (
            f"{self.kind} {self.volume_m3:.2f} m3 at bearing {self.bearing_deg:.0f} deg, "
            f"{self.distance_m:.1f} m from the pole, {self.z_from_m:.1f}-{self.z_to_m:.1f} m above its base"
        )


@dataclass(frozen=True)
class Evidence:
    """A pass against the reference. regions: added and removed, largest first; score: the volume of the
    largest (m^3), the drift that is calibrated; compared: the share of the cylinder's cells both saw;
    unknown: the share that either did not see; foliage_changed_m3: cells foliage in one and free in the
    other (listed, never proposed)."""

    regions: tuple[ChangeRegion, ...]
    score: float
    compared: float
    unknown: float
    foliage_changed_m3: float

    @property
    def text(self) -> str:
        if not self.regions:
            return "nothing added or removed where both saw"
        return "; ".join(r.describe() for r in self.regions)


def _dilate(mask: BoolGrid, cells: int) -> BoolGrid:
    if cells <= 0:
        return mask
    out: BoolGrid = ndimage.binary_dilation(mask, structure=np.ones((3, 3, 3), bool), iterations=cells)
    return out


def _regions(kind: RegionKind, mask: BoolGrid, grid: CylinderGrid) -> list[ChangeRegion]:
    cfg = grid.config
    lab, n = ndimage.label(mask, structure=np.ones((3, 3, 3), bool))
    out = []
    for k in range(1, n + 1):
        cells = np.argwhere(lab == k)
        if len(cells) < cfg.min_region_cells:
            continue
        xyz = grid.cell_centres(cells)
        c = xyz.mean(axis=0)
        dx, dy = c[0] - grid.base[0], c[1] - grid.base[1]
        half = cfg.voxel_m / 2
        out.append(
            ChangeRegion(
                kind=kind,
                cells=len(cells),
                volume_m3=float(len(cells) * cfg.voxel_m**3),
                z_from_m=float(xyz[:, 2].min() - half - grid.base[2]),
                z_to_m=float(xyz[:, 2].max() + half - grid.base[2]),
                bearing_deg=float(np.degrees(np.arctan2(dy, dx)) % 360.0),
                distance_m=float(np.hypot(dx, dy)),
                centre=(float(c[0]), float(c[1]), float(c[2])),
            )
        )
    return out


def compare(grid: CylinderGrid, reference: Votes, current: Votes) -> Evidence:
    """Added and removed regions of ``current`` (one pass) against ``reference``, where both saw."""
    cfg = grid.config
    ref, cur = cell_states(reference, grid), cell_states(current, grid)
    leaves = _dilate(ref.foliage | cur.foliage, cfg.clearance_cells)
    added = cur.occupied & ref.free & ~_dilate(ref.occupied, cfg.clearance_cells) & ~leaves
    removed = ref.occupied & cur.free & ~_dilate(cur.occupied, cfg.clearance_cells) & ~leaves
    regions = _regions("added", added, grid) + _regions("removed", removed, grid)
    regions.sort(key=lambda r: -r.volume_m3)
    inside = int(grid.inside.sum())
    both = int((ref.seen & cur.seen).sum())
    foliage_changed = int(((ref.foliage & cur.free) | (cur.foliage & ref.free)).sum())
    return Evidence(
        regions=tuple(regions),
        score=regions[0].volume_m3 if regions else 0.0,
        compared=both / inside,
        unknown=1.0 - both / inside,
        foliage_changed_m3=foliage_changed * cfg.voxel_m**3,
    )
