"""Visibility-aware change evidence around a pole: what a pass saw occupied or free, against the reference.

A pole's 3 m cylinder is a voxel grid in world coordinates, its base at the pole's foot. Every scan votes in
it once per cell: a cell holding one of its static returns is *hit*; a cell whose centre the sensor saw
through (its pixel of the scan's range image holds a return farther away: any return, since a ray that
ends on a parked car has still crossed free space on its way) is *free*; foliage returns are counted
apart, because leaves move with the wind and the season; a cell behind something, out of the field of
view or toward a pixel without a return gets no vote. This is Removert's and Khronos's projective test
(each map cell looked up in the scan's range image), and costs a lookup per cell, not a walk per ray.
A set of votes makes each cell occupied, free or unknown by the one rule of ``cell_states``.

Two sets of votes (the reference, accumulated over the accepted passes, and one pass) are compared only
where both saw, as Khronos's rays vote present, absent, occluded or no overlap, and as LT-mapper keeps
positive and negative changes as two maps: *added* = occupied now where the reference saw free space,
*removed* = occupied in the reference where the pass now sees free space; a cell next to an occupied one of
the other side is no evidence (a surface a little off, a voxel boundary); neither is a foliage cell.
Connected added or removed cells make a region with its volume, height range and bearing from the pole.

    grid = CylinderGrid.around(pole_xyz)                       # (nx, ny, nz) cells, world frame
    ref = Votes.empty(grid.shape)
    ref += grid.votes(ScanView.of_scan(points, labels, pose))  # one scan's votes
    evidence = compare(grid, ref, current, nearest_m=8.0)      # regions, scores, what was unknown
"""

from __future__ import annotations

import dataclasses
import functools
import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy import ndimage

from poleimage.change.scorer import RegionScorer, Scorer, region_features
from poleimage.errors import PoleImageError
from poleimage.segmentation.classes import FOLIAGE, STATIC, is_movable
from poleimage.segmentation.range_image import ProjectionConfig, nearest_ranges, pixel_of
from poleimage.sensors import profile, tell_sensor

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
    min_hits: int = Field(1, ge=1, description="hits an occupied cell needs ...")
    occupied_share: float = Field(0.2, gt=0.0, le=1.0, description="... and their share of its votes")
    min_free: int = Field(2, ge=1, description="scans that saw through a cell, for it to be free")
    free_margin_m: float = Field(
        0.25, ge=0.0, description="a return this far beyond a cell's centre sees through it, metres"
    )
    clearance_cells: int = Field(1, ge=0, description="cells next to the other side's returns: no evidence")
    foliage_clearance_cells: int = Field(
        0, ge=0, description="cells this near foliage of either side: no evidence (0: the foliage cells only)"
    )
    min_region_cells: int = Field(2, ge=1, description="smaller regions are dropped")
    movable_cell_share: float = Field(
        0.3,
        ge=0.0,
        le=1.0,
        description="a cell whose vehicle or person votes exceed this share of its hits and theirs holds "
        "something that moves: its hits are no evidence (1.0: off). 0.3 measured best on the training "
        "city; tests on a region's neighbourhood, or on the ground vehicles stood on, measured worse there: "
        "the segmenter calls a tenth of the furniture vehicle",
    )

    @model_validator(mode="after")
    def _check(self) -> EvidenceConfig:
        if self.z_to_m <= self.z_from_m:
            raise ValueError(f"z_to_m ({self.z_to_m}) must lie above z_from_m ({self.z_from_m})")
        if self.radius_m < self.voxel_m:
            raise ValueError(f"radius_m ({self.radius_m}) must be at least a cell ({self.voxel_m})")
        return self

    @property
    def shape(self) -> tuple[int, int, int]:
        n = int(np.ceil(2 * self.radius_m / self.voxel_m))
        return n, n, int(np.ceil((self.z_to_m - self.z_from_m) / self.voxel_m))


@dataclass
class Votes:
    """Per cell of a grid, (nx, ny, nz) uint16 each, the scans that voted: a static return in it (``hits``),
    a foliage return, a vehicle or person return (``movable``), a return beyond it (``free``: seen
    through), static returns the segmenter doubted (``doubted``: most of the cell's static returns were
    given a vehicle or a person ``segmenter.DOUBT_P`` or more: a bicycle or a person it took for static
    looks like that, a cabinet seldom does); ``scans`` that voted; ``origin``: the world lattice index of
    the grid's lowest cell (cells of ``voxel_m``, see ``CylinderGrid.origin``), by which votes of grids a
    few cells apart line up."""

    hits: U16
    foliage: U16
    free: U16
    movable: U16
    doubted: U16
    scans: int = 0
    origin: tuple[int, int, int] = (0, 0, 0)

    @classmethod
    def empty(cls, shape: tuple[int, int, int]) -> Votes:
        z = np.zeros(shape, np.uint16)
        return cls(hits=z, foliage=z.copy(), free=z.copy(), movable=z.copy(), doubted=z.copy(), scans=0)

    def __iadd__(self, other: Votes) -> Votes:
        if other.hits.shape != self.hits.shape:
            raise PoleImageError(f"votes of grids {other.hits.shape} and {self.hits.shape} do not add")
        if self.scans == 0 and not (self.hits.any() or self.free.any()):
            self.origin = other.origin  # empty votes take the grid of the first they are given
        if other.origin != self.origin:
            raise PoleImageError(f"votes of grids at {other.origin} and {self.origin}: align them first")
        for name in CHANNELS:
            a = getattr(self, name).astype(np.int32) + getattr(other, name)
            setattr(self, name, np.minimum(a, np.iinfo(np.uint16).max).astype(np.uint16))
        self.scans += other.scans
        return self

    def aligned(self, origin: tuple[int, int, int]) -> Votes:
        """These votes in the grid of the same shape whose lowest cell is ``origin``: cells shifted by
        the difference, those that fall outside dropped, those that come in without votes."""
        k = np.array(origin) - np.array(self.origin)
        if not k.any():
            return self
        shape = self.hits.shape
        dst = tuple(slice(max(0, -d), min(n, n - d)) for d, n in zip(k, shape, strict=True))
        src = tuple(slice(max(0, d), min(n, n + d)) for d, n in zip(k, shape, strict=True))
        out = Votes.empty(shape)
        for name in CHANNELS:
            getattr(out, name)[dst] = getattr(self, name)[src]
        out.scans, out.origin = self.scans, origin
        return out

    @classmethod
    def total(cls, many: Iterable[Votes], grid: CylinderGrid) -> Votes:
        """The sum of many votes in ``grid`` (each aligned to it first; ``empty`` for none)."""
        out = cls.empty(grid.shape)
        out.origin = grid.origin
        for v in many:
            out += v.aligned(grid.origin)
        return out

    def to_bytes(self) -> bytes:
        """The votes as stored: a header (format, shape, origin, scans) and the counts of ``CHANNELS``,
        zlib-compressed, one byte per count where they fit (a scan's votes are 1-2 kB, mostly zeros)."""
        stack = np.stack([getattr(self, name) for name in CHANNELS])
        wide = int(stack.max(initial=0)) > 255
        header = _HEADER.pack(_MAGIC, 2 if wide else 1, *stack.shape[1:], *self.origin, self.scans)
        return header + zlib.compress(stack.astype(np.uint16 if wide else np.uint8).tobytes(), 1)

    @classmethod
    def from_bytes(cls, data: bytes) -> Votes:
        if len(data) < _HEADER.size or data[:4] != _MAGIC:
            raise PoleImageError("not stored votes (no votes header)")
        _, width, nx, ny, nz, ox, oy, oz, scans = _HEADER.unpack_from(data)
        try:
            raw = zlib.decompress(data[_HEADER.size :])
        except zlib.error as e:
            raise PoleImageError(f"not stored votes: {e}") from e
        dtype = np.uint16 if width == 2 else np.uint8
        cell = nx * ny * nz * width
        # votes stored before the doubted count (four counts) read with none doubted
        if width not in (1, 2) or cell == 0 or len(raw) not in (4 * cell, len(CHANNELS) * cell):
            raise PoleImageError(f"stored votes of {len(raw)} bytes do not fill a {nx} x {ny} x {nz} grid")
        counts = np.frombuffer(raw, dtype).reshape(-1, nx, ny, nz).astype(np.uint16)
        out = cls.empty((nx, ny, nz))
        for name, c in zip(CHANNELS, counts, strict=False):
            setattr(out, name, c.copy())
        out.scans, out.origin = scans, (ox, oy, oz)
        return out


CHANNELS = ("hits", "foliage", "free", "movable", "doubted")  # the counts of Votes, in their stored order


# azimuth columns of the range image a cell's free vote is looked up in: two HDL-64E firings per column,
# so that a column holds a return wherever the laser saw one
SIGHT_COLS = 1024
_MAGIC = b"PIV1"
_HEADER = struct.Struct("<4sB3H3qq")  # magic, bytes per count, shape, origin, scans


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
class RangeView:
    """What a scan's sensor saw, without its pose: ``image`` the range image's grid; ``nearest`` (rows,
    cols) metres, the nearest return of each pixel and of those above and below it (inf where none came
    back); ``max_range_m``: cells farther from the sensor get no vote. The pipeline makes one per scan
    before the scan is posed; a cell's free vote needs only this and the pose."""

    image: ProjectionConfig
    nearest: npt.NDArray[np.float32]
    max_range_m: float

    @classmethod
    def of_points(
        cls,
        points: npt.NDArray[np.floating],
        image: ProjectionConfig | str | None = None,
        max_range_m: float = 25.0,
        azimuths: npt.NDArray[np.float32] | None = None,
    ) -> RangeView:
        """points: (N, >=3) sensor frame, metres; image: the range image's grid, or the sensor's name, or
        None to tell the sensor from the scan (a scan that fits none gets 64 equal rows over the
        elevations it holds); azimuths: (N,) the points' ``azimuths_of``, where the caller has them."""
        pts = np.asarray(points)[:, :3]  # as they come: the range image reads them in float32
        grid = image if isinstance(image, ProjectionConfig) else _image_of(pts, image)
        return cls.of_nearest(grid, nearest_ranges(pts, grid, azimuths), max_range_m)

    @classmethod
    def of_nearest(
        cls,
        grid: ProjectionConfig,
        nearest: npt.NDArray[np.floating],
        max_range_m: float = 25.0,
        cols: int | None = None,
    ) -> RangeView:
        """From a range image already made: ``nearest`` (rows, cols) metres, the nearest return of each
        pixel of ``grid`` (inf where none), as the segmenter keeps it. ``cols``: a grid with a multiple of
        that many columns is brought to them, each pixel the nearest of the ones it joins: the image
        ``of_points`` makes at ``cols`` columns, so that the evidence (and its calibrated thresholds) does
        not change with the segmenter's grid (finer columns leave pixels between firings empty)."""
        nearest = np.asarray(nearest, np.float32)
        if cols is not None and grid.cols > cols and grid.cols % cols == 0:
            # the least of each run of joined columns, as strided slices (``min`` over a trailing axis of
            # length two is ten times slower)
            k = grid.cols // cols
            nearest = np.minimum.reduce([nearest[:, j::k] for j in range(k)])
            grid = grid.model_copy(update={"cols": cols})
        # a cell's centre is looked up in the pixel of its nearest laser, but that laser passes up to half
        # their spacing above or below it (columns are finer than cells): seen through only where the
        # lasers above and below saw beyond it too (empty pixels, and rows without a laser, aside). The
        # least of each pixel and the ones above and below (the edge rows repeat themselves; fmin: a NaN
        # pixel, from a NaN return, leaves its neighbours as they are).
        near = nearest.copy()
        np.fmin(near[1:], nearest[:-1], out=near[1:])
        np.fmin(near[:-1], nearest[1:], out=near[:-1])
        return cls(grid, near, max_range_m)


@dataclass(frozen=True)
class ScanView:
    """One posed scan: ``sight`` what its sensor saw; ``pose`` (4, 4) sensor to world; ``points`` (N, 3)
    world frame, the returns within ``sight.max_range_m``, by x (so a grid finds its own by bisection);
    ``labels`` (N,) their classes."""

    sight: RangeView
    pose: npt.NDArray[np.float64]
    points: npt.NDArray[np.float64]
    labels: npt.NDArray[np.uint8]
    doubted: npt.NDArray[np.bool_] | None = None

    @classmethod
    def of_scan(
        cls,
        points: npt.NDArray[np.floating],
        labels: npt.NDArray[np.uint8],
        pose: npt.ArrayLike,
        image: ProjectionConfig | str | None = None,
        max_range_m: float = 25.0,
        doubted: npt.NDArray[np.bool_] | None = None,
    ) -> ScanView:
        """points: (N, >=3) sensor frame, metres; labels: (N,) STATIC, VEHICLE, PERSON or FOLIAGE; pose:
        (4, 4) sensor to world; image: as ``RangeView.of_points``; doubted: (N,) the static returns the
        segmenter doubted (``Segmentation.doubted``; None: none)."""
        pts = np.asarray(points, np.float64)[:, :3]
        if len(labels) != len(pts) or (doubted is not None and len(doubted) != len(pts)):
            raise PoleImageError(f"{len(labels)} labels for {len(pts)} points")
        sight = RangeView.of_points(pts, image, max_range_m)
        to_world = np.asarray(pose, np.float64).reshape(4, 4)
        near = np.einsum("ij,ij->i", pts, pts) <= max_range_m**2
        world = pts[near] @ to_world[:3, :3].T + to_world[:3, 3]
        order = np.argsort(world[:, 0])
        doubt = None if doubted is None else np.asarray(doubted, bool)[near][order]
        return cls(sight, to_world, world[order], np.asarray(labels)[near][order], doubt)


def _image_of(xyz: npt.NDArray[np.floating], sensor: str | None) -> ProjectionConfig:
    name = sensor if sensor is not None else tell_sensor(xyz)
    if name is not None:
        return ProjectionConfig(elevations_deg=profile(name).elevations_deg, cols=SIGHT_COLS)
    pts = np.asarray(xyz, np.float64)
    r = np.maximum(np.linalg.norm(pts, axis=1), 1e-3)
    elev = np.degrees(np.arcsin(np.clip(pts[:, 2] / r, -1.0, 1.0))) if len(pts) else np.array([-25.0, 3.0])
    lo, hi = float(elev.min()), float(elev.max())
    return ProjectionConfig(
        elevations_deg=tuple(np.linspace(lo, max(hi, lo + 1.0), 64).tolist()), cols=SIGHT_COLS
    )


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
        return cls(np.asarray(base, np.float64).reshape(3), cfg, _template(cfg)[0])

    @classmethod
    def on_lattice(cls, base: npt.ArrayLike, config: EvidenceConfig | None = None) -> CylinderGrid:
        """The grid around ``base`` moved (by less than half a cell) so that its cells lie on the world
        lattice of ``voxel_m``: the grids of one pole at positions a little apart (a candidate's running
        mean, a refined map position) are then whole cells apart and their votes line up (``aligned``)."""
        cfg = config or EvidenceConfig()
        b = np.asarray(base, np.float64).reshape(3)
        nx, ny, _ = cfg.shape
        v = cfg.voxel_m
        offset = np.array([-nx * v / 2, -ny * v / 2, cfg.z_from_m])
        return cls.around(np.round((b + offset) / v) * v - offset, cfg)

    @property
    def origin(self) -> tuple[int, int, int]:
        """The world lattice index of the lowest cell (meaningful for grids made ``on_lattice``)."""
        o = np.round(self.lower / self.config.voxel_m).astype(np.int64)
        return int(o[0]), int(o[1]), int(o[2])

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

    def votes(self, view: ScanView) -> Votes:
        """One scan's votes in this grid (see ``votes_of``), its returns found among the view's."""
        lo, hi = self.lower, self.upper
        a, b = np.searchsorted(view.points[:, 0], [lo[0], hi[0]])
        doubted = None if view.doubted is None else view.doubted[a:b]
        return self.votes_of(view.points[a:b], view.labels[a:b], view.sight, view.pose, doubted)

    def votes_of(
        self,
        points: npt.NDArray[np.floating],
        labels: npt.NDArray[np.uint8],
        sight: RangeView,
        pose: npt.ArrayLike,
        doubted: npt.NDArray[np.bool_] | None = None,
    ) -> Votes:
        """One scan's votes in this grid from its returns near it (points (N, 3) world frame, labels (N,);
        returns outside the grid are left out) and what its sensor saw: a cell holding one of its static
        returns is hit (once per scan), one holding foliage or a vehicle or person counts as such, and a
        cell that holds nothing is free when its centre's pixel (with those above and below, see
        ``RangeView.nearest``) holds a return more than ``free_margin_m`` beyond it; a pixel nearer
        (something in front), empty (no return) or out of the field of view says nothing. ``doubted``
        (N,): the static returns the segmenter doubted; a hit cell most of whose static returns it doubted
        is also doubted."""
        cfg = self.config
        out = Votes.empty(self.shape)
        out.scans, out.origin = 1, self.origin
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        labels = np.asarray(labels)
        if len(labels) != len(pts) or (doubted is not None and len(doubted) != len(pts)):
            raise PoleImageError(f"{len(labels)} labels for {len(pts)} points")
        box = np.all((pts >= self.lower) & (pts < self.upper), axis=1)
        pts, labels = pts[box], labels[box]
        size = out.free.size
        # every return's cell once, then per class the cells that hold any (one vote per scan)
        cells, kept = self._flat_cells(pts)
        labels = labels[kept]
        static = labels == STATIC
        for name, mask in (
            ("hits", static),
            ("foliage", labels == FOLIAGE),
            ("movable", is_movable(labels)),
        ):
            held_by = np.bincount(cells[mask], minlength=size) > 0
            setattr(out, name, held_by.astype(np.uint16).reshape(self.shape))
        if doubted is not None:
            doubt = np.asarray(doubted, bool)[box][kept] & static
            n_static = np.bincount(cells[static], minlength=size)
            n_doubt = np.bincount(cells[doubt], minlength=size)
            out.doubted = ((n_doubt > 0) & (2 * n_doubt >= n_static)).astype(np.uint16).reshape(self.shape)
        flat, centres = self.cells_inside
        to_world = np.asarray(pose, np.float64).reshape(4, 4)
        rot, t = to_world[:3, :3], to_world[:3, 3]
        local = (centres - t) @ rot  # (K, 3) sensor frame
        dist = np.sqrt(np.einsum("ij,ij->i", local, local))
        row, col, fov = pixel_of(local, sight.image)
        beyond = sight.nearest[row, col]
        seen_through = np.isfinite(beyond) & (beyond > dist + cfg.free_margin_m)
        free = fov & seen_through & (dist <= sight.max_range_m)
        held = out.hits.reshape(-1) + out.foliage.reshape(-1) + out.movable.reshape(-1)
        free &= held[flat] == 0
        out.free = _counts(flat[free], size, self.shape)
        return out

    @cached_property
    def cells_inside(self) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
        """The flat indices (K,) of the cells inside the cylinder and their centres (K, 3), world frame."""
        _, flat, offsets = _template(self.config)
        return flat, self.lower + offsets

    def _flat_cells(self, pts: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.intp]]:
        """The flat cell index (M,) of each of the points (N, 3) that lies inside the cylinder, and which
        of the points those are (M,)."""
        idx = np.floor((pts - self.lower) / self.config.voxel_m).astype(np.int64)
        kept = np.flatnonzero(np.all((idx >= 0) & (idx < np.array(self.shape)), axis=1))
        flat = np.ravel_multi_index(tuple(idx[kept].T), self.shape).astype(np.int64)
        cyl = self.inside.reshape(-1)[flat]
        out: npt.NDArray[np.int64] = flat[cyl]
        return out, kept[cyl]


@functools.lru_cache(maxsize=8)
def _template(
    cfg: EvidenceConfig,
) -> tuple[BoolGrid, npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """What every grid of ``cfg`` shares: the cells inside the cylinder (mask; flat indices) and their
    centres from the grid's lowest corner (K, 3)."""
    nx, ny, nz = cfg.shape
    cx = (np.arange(nx) + 0.5) * cfg.voxel_m - nx * cfg.voxel_m / 2
    cy = (np.arange(ny) + 0.5) * cfg.voxel_m - ny * cfg.voxel_m / 2
    disc = np.hypot(cx[:, None], cy[None, :]) <= cfg.radius_m
    inside: BoolGrid = np.repeat(disc[:, :, None], nz, axis=2)
    inside.setflags(write=False)
    flat: npt.NDArray[np.int64] = np.flatnonzero(inside.reshape(-1)).astype(np.int64)
    cells = np.stack(np.unravel_index(flat, cfg.shape), axis=1)
    offsets: npt.NDArray[np.float64] = (cells + 0.5).astype(np.float64) * cfg.voxel_m
    flat.setflags(write=False)
    offsets.setflags(write=False)
    return inside, flat, offsets


def _counts(flat: npt.NDArray[np.int64], size: int, shape: tuple[int, int, int]) -> U16:
    c = np.minimum(np.bincount(flat, minlength=size), np.iinfo(np.uint16).max)
    out: U16 = c.astype(np.uint16).reshape(shape)
    return out


def cell_states(votes: Votes, grid: CylinderGrid) -> CellStates:
    """The one rule: a cell is occupied with at least ``min_hits`` scans' static returns making at least
    ``occupied_share`` of its votes; free with at least ``min_free`` scans that saw through it and fewer
    hits than that share; foliage where foliage votes match or outnumber static ones; unknown otherwise,
    and unknown too where the segmenter called what is in it a vehicle or person in more than
    ``movable_cell_share`` of its votes (something that moves stood there: neither occupied nor free)."""
    cfg = grid.config
    hits = votes.hits.astype(np.float64)
    total = hits + votes.free
    foliage = (votes.foliage > 0) & (votes.foliage >= votes.hits) & grid.inside
    moving = votes.movable.astype(np.float64) > cfg.movable_cell_share * (hits + votes.movable)
    known = grid.inside & ~foliage & ~moving
    occupied = (hits >= cfg.min_hits) & (hits >= cfg.occupied_share * total) & known
    free = (votes.free >= cfg.min_free) & (hits < cfg.occupied_share * total) & known
    return CellStates(occupied, free, foliage)


@dataclass(frozen=True)
class ChangeRegion:
    """A connected group of added or removed cells. volume_m3: their volume; z_from_m, z_to_m: heights above
    the pole's base; bearing_deg: of the region's centre from the pole (counter-clockwise from world +x);
    distance_m: from the pole's axis; centre: (3,) world frame."""

    kind: RegionKind
    cells: int
    volume_m3: float
    z_from_m: float
    z_to_m: float
    bearing_deg: float
    distance_m: float
    centre: tuple[float, float, float]
    flat_cells: tuple[int, ...] = field(default=(), repr=False, compare=False)
    score: float = 0.0
    features: tuple[float, ...] = field(default=(), repr=False, compare=False)

    def describe(self) -> str:
        return (
            f"{self.kind} {self.volume_m3:.2f} m3 (score {self.score:.2f}) at bearing "
            f"{self.bearing_deg:.0f} deg, "
            f"{self.distance_m:.1f} m from the pole, {self.z_from_m:.1f}-{self.z_to_m:.1f} m above its base"
        )


@dataclass(frozen=True)
class Evidence:
    """A pass against the reference. regions: added and removed, the best scored first; score: the best
    region's, the drift that is calibrated; scorer: the version of the scorer that gave it; compared: the
    share of the cylinder's cells both saw; unknown: the share that either did not see; foliage_changed_m3:
    cells foliage in one and free in the other (listed, never proposed)."""

    regions: tuple[ChangeRegion, ...]
    score: float
    compared: float
    unknown: float
    foliage_changed_m3: float
    scorer: str = "volume"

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


def _regions(
    kind: RegionKind, mask: BoolGrid, grid: CylinderGrid, holding: Votes, free_side: Votes, nearest_m: float
) -> list[ChangeRegion]:
    """The connected regions of ``mask``, of at least ``min_region_cells``, with their features (the votes
    of the side that holds them and of the side that saw them free)."""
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
        z_from = float(xyz[:, 2].min() - half - grid.base[2])
        z_to = float(xyz[:, 2].max() + half - grid.base[2])
        distance = float(np.hypot(dx, dy))
        feats = region_features(
            cells, kind == "added", cfg.voxel_m, z_from, z_to, distance, holding, free_side, nearest_m
        )
        out.append(
            ChangeRegion(
                kind=kind,
                cells=len(cells),
                volume_m3=float(len(cells) * cfg.voxel_m**3),
                z_from_m=z_from,
                z_to_m=z_to,
                bearing_deg=float(np.degrees(np.arctan2(dy, dx)) % 360.0),
                distance_m=distance,
                centre=(float(c[0]), float(c[1]), float(c[2])),
                flat_cells=tuple(int(f) for f in np.ravel_multi_index(tuple(cells.T), grid.shape).ravel()),
                features=tuple(feats.tolist()),
            )
        )
    return out


def compare(
    grid: CylinderGrid, reference: Votes, current: Votes, nearest_m: float, scorer: Scorer | None = None
) -> Evidence:
    """Added and removed regions of ``current`` (one pass, whose nearest view of the pole was ``nearest_m``
    metres away) against ``reference``, where both saw, each scored by ``scorer`` (the shipped
    ``RegionScorer`` where None)."""
    cfg = grid.config
    if not (np.isfinite(nearest_m) and nearest_m >= 0.0):
        raise PoleImageError(f"a pass's nearest range must be a distance, not {nearest_m}")
    scorer = scorer or RegionScorer.default()
    ref, cur = cell_states(reference, grid), cell_states(current, grid)
    leaves = _dilate(ref.foliage | cur.foliage, cfg.foliage_clearance_cells)
    added = cur.occupied & ref.free & ~_dilate(ref.occupied, cfg.clearance_cells) & ~leaves
    removed = ref.occupied & cur.free & ~_dilate(cur.occupied, cfg.clearance_cells) & ~leaves
    found = _regions("added", added, grid, current, reference, nearest_m)
    found += _regions("removed", removed, grid, reference, current, nearest_m)
    if found:
        scores = scorer.score(np.array([r.features for r in found]), np.array([r.volume_m3 for r in found]))
        found = [dataclasses.replace(r, score=float(v)) for r, v in zip(found, scores, strict=True)]
    regions = sorted(found, key=lambda r: (-r.score, -r.volume_m3))
    inside = int(grid.inside.sum())
    both = int((ref.seen & cur.seen).sum())
    foliage_changed = int(((ref.foliage & cur.free) | (cur.foliage & ref.free)).sum())
    return Evidence(
        regions=tuple(regions),
        score=regions[0].score if regions else 0.0,
        compared=both / inside,
        unknown=1.0 - both / inside,
        foliage_changed_m3=foliage_changed * cfg.voxel_m**3,
        scorer=scorer.version,
    )
