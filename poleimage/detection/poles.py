"""Pole detection in one LiDAR scan.

After Polex (Schaefer et al.): a pole is a vertical run of thin, isolated occupancy. The scan's points above
the local ground are binned into height slices of a fine 2-D grid. In every slice, a small block of cells is
*isolated* when it is occupied and the ring of cells around it is (almost) empty. A column of the grid that is
isolated in enough slices is a pole candidate: walls, facades and cars fail the ring test, and blobs that are
thin in one slice only fail the vertical one. Poles with attached signs, arms and canopies pass, because the
ring is tested slice by slice and only the slices where the pole stands alone are counted.

Each candidate is then refined on its own points: the axis from the visible arc (a LiDAR sees the near half
of a pole, so the centroid of the returns lies ``2 r / pi`` in front of the axis), the radius from the arc's
width across the line of sight, the base from the local ground and the height from the vertical extent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field
from scipy import ndimage

from poleimage.detection.ground import GroundConfig, GroundModel, estimate_ground
from poleimage.errors import PoleImageError
from poleimage.sensors import DEFAULT_SENSOR, profile

F64 = npt.NDArray[np.float64]


class DetectionConfig(BaseModel):
    """Settings of the detector; the defaults suit a sensor on a car's roof (KITTI's HDL-64E, 1.73 m up).
    What depends on the sensor (its highest laser) comes from its profile (``for_sensor``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    ground: GroundConfig = GroundConfig()
    max_range_m: float = Field(30.0, gt=1.0, description="poles farther than this are not searched")
    cell_m: float = Field(0.2, gt=0.02, le=0.5, description="grid cell of the occupancy slices")
    block_cells: int = Field(3, ge=1, le=5, description="width of the pole block, cells")
    guard_cells: int = Field(1, ge=0, le=3, description="cells between the block and its ring")
    ring_cells: int = Field(2, ge=1, le=5, description="width of the ring that must be free, cells")
    ring_max_occupied: int = Field(
        0, ge=0, le=1, description="ring cells that may be occupied in an isolated slice (0 or 1)"
    )
    slice_m: float = Field(0.25, gt=0.05, description="height of one occupancy slice")
    min_height_m: float = Field(0.3, ge=0.0, description="lowest point of the band above the ground")
    max_height_m: float = Field(3.5, gt=0.5, description="highest point of the band above the ground")
    min_isolated_slices: int = Field(3, ge=1, description="isolated slices a column needs to be a candidate")
    proof_height_m: float = Field(1.6, ge=0.0, description="slices above this height prove a pole")
    min_high_slices: int = Field(2, ge=0, description="isolated slices above proof_height_m a pole needs")
    slit_front_share: float = Field(
        0.6, gt=0.0, le=1.0, description="beside a pole, a larger share of nearer returns means a slit view"
    )
    surface_share: float = Field(
        0.7,
        gt=0.0,
        le=1.0,
        description="a larger share of a pole's rings in line with the returns beside it means a surface",
    )
    surface_step_ratio: float = Field(
        4.0,
        ge=1.0,
        description="range steps from column to column one way, the largest at most this many times the "
        "smallest: one surface",
    )
    plate_depth_m: float = Field(
        0.08, ge=0.0, description="returns over a gap no deeper than this are a plate, not leaves"
    )
    under_rings: int = Field(
        2,
        ge=0,
        description="rings passing below a pole's lowest return, or through the widest gap between its "
        "returns, that make it no pole (0: never)",
    )
    top_slack_m: float = Field(0.1, ge=0.0, description="a pole's returns reach this close to the top beam")
    tall_m: float = Field(2.2, gt=0.0, description="returns this high above the ground mark a pole anyway")
    carried_height_m: float = Field(2.05, ge=0.0, description="anything held above this marks a pole")
    sensor_max_elevation_deg: float | None = Field(
        None,
        description="the sensor's highest laser, degrees; None: the scan's sensor's profile (HDL-64E's +2 "
        "where the sensor is not known)",
    )
    max_radius_m: float = Field(0.45, gt=0.0, description="thicker structures are not poles")
    min_points: int = Field(8, ge=3, description="returns a pole needs on its shaft")
    max_depth_ratio: float = Field(
        1.5, gt=0.0, description="returns may lie this many radii deep along the line of sight (plus slack)"
    )
    max_depth_slack_m: float = Field(0.12, ge=0.0, description="and this much more, metres")
    depth_quantile: float = Field(
        0.1,
        ge=0.0,
        lt=0.5,
        description="a slice's depth: spread of its returns from this quantile to 1 - it",
    )
    min_extent_m: float = Field(0.4, gt=0.0, description="vertical extent of the returns on the shaft")
    merge_m: float = Field(0.6, gt=0.0, description="candidates closer than this are one pole")

    def for_sensor(self, sensor: str | None) -> DetectionConfig:
        """This config with what it leaves to the sensor taken from ``sensor``'s profile (the HDL-64E's where
        None): the highest laser."""
        if self.sensor_max_elevation_deg is not None:
            return self
        top = profile(sensor or DEFAULT_SENSOR).top_deg
        return self.model_copy(update={"sensor_max_elevation_deg": top})


@dataclass(frozen=True)
class Pole:
    """A detected pole in the sensor frame: axis at (x, y), base height z (the local ground), metres.

    height: vertical extent of the returns on it above the base (the sensor may not see its top).
    radius: estimated shaft radius. score: in [0, 1], higher is surer.
    """

    x: float
    y: float
    z: float
    height: float
    radius: float
    score: float
    points: int

    @property
    def range_m(self) -> float:
        return float(np.hypot(self.x, self.y))


_POPCOUNT16 = np.array([bin(k).count("1") for k in range(1 << 16)], dtype=np.uint8)


def _beam_reach(dist: npt.ArrayLike, ground_z: npt.ArrayLike, cfg: DetectionConfig) -> F64:
    """How high above the ground the sensor's highest beam reaches at horizontal distance ``dist`` where the
    ground lies at ``ground_z`` (sensor frame), metres."""
    top = cfg.for_sensor(None).sensor_max_elevation_deg
    assert top is not None
    reach = np.asarray(dist) * np.tan(np.radians(top)) - np.asarray(ground_z)
    return np.asarray(reach, dtype=np.float64)


def _or_shifted(a: npt.NDArray[np.uint16], rows: range, cols: range) -> npt.NDArray[np.uint16]:
    """``out[i, j]`` = the OR of ``a[i + di, j + dj]`` over di in ``rows`` and dj in ``cols`` (cells beyond
    the grid count as empty): along the columns first, then the rows, each shift OR-ed in place."""
    n, m = a.shape
    along = np.zeros_like(a)
    for dj in cols:
        along[:, max(0, -dj) : m - max(0, dj)] |= a[:, max(0, dj) : m - max(0, -dj)]
    out = np.zeros_like(a)
    for di in rows:
        out[max(0, -di) : n - max(0, di)] |= along[max(0, di) : n - max(0, -di)]
    return out


def _isolated_slices(
    cols: npt.NDArray[np.uint16], cfg: DetectionConfig
) -> tuple[npt.NDArray[np.uint16], npt.NDArray[np.uint16]]:
    """Per cell, the bit sets of the slices in which the block around the cell is occupied, and of those in
    which its ring is also free. ``cols``: (W, H) uint16, bit s set where slice s of the cell has a return."""
    half = cfg.block_cells // 2
    block = _or_shifted(cols, range(-half, half + 1), range(-half, half + 1))
    inner = half + cfg.guard_cells
    outer = inner + cfg.ring_cells
    if cfg.ring_max_occupied == 0:
        # the ring (the square of ``outer`` less the square of ``inner``) as four bands: above, below,
        # left and right; any return in it takes the slice away
        whole, low, high = range(-outer, outer + 1), range(-outer, -inner), range(inner + 1, outer + 1)
        middle = range(-inner, inner + 1)
        taken = _or_shifted(cols, low, whole) | _or_shifted(cols, high, whole)
        taken |= _or_shifted(cols, middle, low) | _or_shifted(cols, middle, high)
    else:
        once = np.zeros_like(cols)
        taken = np.zeros_like(cols)
        for di in range(-outer, outer + 1):
            for dj in range(-outer, outer + 1):
                if max(abs(di), abs(dj)) <= inner:
                    continue
                x = _or_shifted(cols, range(di, di + 1), range(dj, dj + 1))
                taken |= once & x  # a two-deep bit counter per slice: seen once, seen at least twice
                once |= x
    return block, np.asarray(block & ~taken, dtype=np.uint16)


def ground_range_m(config: DetectionConfig) -> float:
    """How far ``pole_ground`` tells the ground: the pole search's range plus the margin of the free ring."""
    return min(config.ground.max_range_m, config.max_range_m + 4.0)


def pole_ground(
    points: npt.NDArray[np.float32], config: DetectionConfig | None = None
) -> tuple[GroundModel, npt.NDArray[np.bool_]]:
    """The ground as far as ``detect_poles`` needs it (its search range plus the margin of the free ring):
    the model and the ground mask of the points."""
    cfg = config or DetectionConfig()
    ground_cfg = cfg.ground.model_copy(update={"max_range_m": ground_range_m(cfg)})
    return estimate_ground(points, ground_cfg)


def detect_poles(
    points: npt.NDArray[np.float32],
    config: DetectionConfig | None = None,
    ground_fit: tuple[GroundModel, npt.NDArray[np.bool_]] | None = None,
    within_m: float | None = None,
    sensor: str | None = None,
    view_points: npt.NDArray[np.float32] | None = None,
    view_azimuths: npt.NDArray[np.float32] | None = None,
) -> list[Pole]:
    """Find the poles in one scan.

    points: (N, 4) float32, x, y, z in metres in the sensor frame, then intensity; ``sensor``: the sensor
    it came from (``poleimage.sensors``; None: an HDL-64E's settings); ``ground_fit``: what
    ``pole_ground`` gives for these points and config (computed here when not given); ``within_m``: only
    candidates within this horizontal distance of the sensor are refined (a caller that keeps the poles
    within some range passes that range and a margin: refining a candidate costs most of the time, and
    the search grid's corners reach 1.4 times ``max_range_m``); ``view_points``: the one scan whose range
    image the tests of what the rays saw read (None: ``points``; a window of scans moved into one scan's
    frame passes that scan: ``poleimage.detection.window``); ``view_azimuths``: (N,) float32 the azimuths
    of those points (``segmentation.range_image.azimuths_of``), where the caller has them (the segmenter
    computed them), for float32 points only (PoleImageError otherwise: of float64 points the view
    computes its own in float64). Returns the poles, best score first.
    """
    cfg = (config or DetectionConfig()).for_sensor(sensor)
    r = cfg.max_range_m
    seen = points if view_points is None else view_points
    if view_azimuths is not None:
        _check_azimuths(seen, view_azimuths)
    ground, is_ground = ground_fit if ground_fit is not None else pole_ground(points, cfg)
    pts = np.asarray(points)
    # float64 only for the returns near the sensor; the bounds compare exactly with float32 coordinates
    bound = np.float64(r)
    near = (~is_ground) & (np.abs(pts[:, 0]) < bound) & (np.abs(pts[:, 1]) < bound)
    xyz = np.asarray(pts[near, :3], dtype=np.float64)
    gz = ground.height_at(xyz[:, 0], xyz[:, 1])
    hag = xyz[:, 2] - gz
    band = np.isfinite(hag) & (hag >= cfg.min_height_m) & (hag < cfg.max_height_m)
    hag, xyz = hag[band], xyz[band]
    if len(hag) == 0:
        return []
    n_cells = int(np.ceil(2 * r / cfg.cell_m))
    n_slices = int(np.ceil((cfg.max_height_m - cfg.min_height_m) / cfg.slice_m))
    if n_slices > 16:
        raise ValueError("at most 16 height slices: raise slice_m or narrow the height band")
    ci = np.clip(((xyz[:, 0] + r) / cfg.cell_m).astype(np.int64), 0, n_cells - 1)
    cj = np.clip(((xyz[:, 1] + r) / cfg.cell_m).astype(np.int64), 0, n_cells - 1)
    cs = np.clip(((hag - cfg.min_height_m) / cfg.slice_m).astype(np.int64), 0, n_slices - 1)
    cols = np.zeros((n_cells, n_cells), np.uint16)
    np.bitwise_or.at(cols, (ci, cj), (1 << cs).astype(np.uint16))
    occupied, isolated = _isolated_slices(cols, cfg)
    half = cfg.block_cells // 2
    votes = _POPCOUNT16[isolated].astype(np.int32)
    peak = ndimage.maximum_filter(votes, size=2 * half + 1, mode="constant")
    cand = np.argwhere((votes >= cfg.min_isolated_slices) & (votes == peak))
    if cand.size == 0:
        return []
    ci_, cj_ = cand[:, 0], cand[:, 1]
    # Only slices above the tallest nuisance (cars, people) prove a pole; lower ones add support. Where
    # the sensor cannot see that high (close by, or uphill) the top slices it can see take their place.
    cx, cy = (ci_ + 0.5) * cfg.cell_m - r, (cj_ + 0.5) * cfg.cell_m - r
    visible_top = _beam_reach(np.hypot(cx, cy), ground.height_at(cx, cy), cfg)
    proof = np.minimum(
        cfg.proof_height_m, np.nan_to_num(visible_top, nan=cfg.proof_height_m) - 2 * cfg.slice_m
    )
    high_from = np.clip(np.ceil((proof - cfg.min_height_m) / cfg.slice_m), 0, 15).astype(np.uint16)
    high = _POPCOUNT16[isolated[ci_, cj_] >> high_from]
    # A pole may also carry something wide above people's height (a sign plate, a lamp, a canopy) that hides
    # its own proof slices: then it stands alone below and holds something above 2 m, which no person does.
    # Where the sensor sees no higher than that, something wide (not isolated) in the highest slice it sees
    # to the top will do.
    carried_slice = int(np.ceil((cfg.carried_height_m - cfg.min_height_m) / cfg.slice_m - 1e-9))
    top_seen = (
        np.floor((np.nan_to_num(visible_top, nan=cfg.max_height_m) - cfg.min_height_m) / cfg.slice_m) - 1
    )
    low_view = top_seen < carried_slice
    carried_from = np.clip(np.where(low_view, top_seen, carried_slice), 0, 15).astype(np.uint16)
    held = np.where(low_view, occupied[ci_, cj_] & ~isolated[ci_, cj_], occupied[ci_, cj_])
    carries = (held >> carried_from) > 0
    v = votes[ci_, cj_]
    proven = (high >= cfg.min_high_slices) | (carries & (v >= cfg.min_isolated_slices + 1))
    if within_m is not None:
        proven &= np.hypot(cx, cy) <= within_m
    cand = cand[proven]
    if cand.size == 0:
        return []
    order = np.argsort(-votes[cand[:, 0], cand[:, 1]], kind="stable")
    cand = cand[order]
    centres = (cand + 0.5) * cfg.cell_m - r
    # one candidate per merge distance, strongest first (plateaus of equal votes give several peaks)
    taken = np.zeros((n_cells, n_cells), bool)
    m = max(1, round(cfg.merge_m / cfg.cell_m))
    kept: list[int] = []
    for k, (i, j) in enumerate(cand):
        if not taken[i, j]:
            kept.append(k)
            taken[max(0, i - m) : i + m + 1, max(0, j - m) : j + m + 1] = True
    # The points of the band in the cells the kept candidates read, sorted by cell, to fetch a candidate's
    # neighbourhood without a search tree (sorting the whole band took a tenth of the detector's time).
    flat = ci * n_cells + cj
    reach = int(np.ceil(0.45 / cfg.cell_m))
    offsets = np.arange(-reach, reach + 1)
    # per kept candidate, the first cell of each grid row around it, and the runs of cells it reads
    at = cand[kept]
    row_first = (at[:, :1] + offsets) * n_cells + at[:, 1:] - reach  # (K, 2 reach + 1)
    runs = np.stack([row_first, row_first + 2 * reach + 1], axis=-1)  # (K, 2 reach + 1, 2)
    # +1 where a run starts, -1 past its end, clipped to the grid (int32: many runs may start or end in one
    # cell; int8 marks, clipped otherwise, wrapped where 43 candidates stood along the grid's edge)
    read = np.zeros(n_cells * n_cells + 1, np.int32)
    ends = np.clip(runs, 0, n_cells * n_cells).reshape(-1, 2)
    np.add.at(read, ends[:, 0], 1)
    np.add.at(read, ends[:, 1], -1)
    sel = np.flatnonzero((np.cumsum(read[:-1], dtype=np.int32) > 0)[flat])
    sort = sel[np.argsort(flat[sel], kind="stable")]
    flat_sorted = flat[sort]
    poles: list[Pole] = []
    view: _RangeView | None = None
    for n, k in enumerate(kept):
        i, j = cand[k]
        bounds = np.searchsorted(flat_sorted, runs[n])
        local = np.concatenate([sort[a:b] for a, b in bounds])
        pts_k, hag_k = xyz[local], hag[local]
        pole = _refine(pts_k, hag_k, centres[k], int(votes[i, j]), n_slices, ground, cfg)
        if pole is None:
            continue
        if cfg.slit_front_share < 1.0:
            if view is None:
                view = _RangeView(seen, centres[kept], r + 2.0, view_azimuths)
            near = np.hypot(pts_k[:, 0] - pole.x, pts_k[:, 1] - pole.y) < pole.radius + 0.08
            # the shaft's own returns below the height of plates, lamps and canopies
            if view.seen_through_slit(pole, pts_k[near & (hag_k < 2.0)], cfg):
                continue
            if view.on_surface(pole, pts_k[near], cfg) or view.floats(pole, pts_k[near], cfg):
                continue
        poles.append(pole)
    poles = _merge(poles, cfg.merge_m)
    poles.sort(key=lambda p: -p.score)
    return poles


def _check_azimuths(view: npt.NDArray[np.floating], azimuths: npt.NDArray[np.floating]) -> None:
    """PoleImageError unless ``azimuths`` are what the view would compute of ``view`` (N, >=3): (N,) float32
    of float32 points (of float64 points it computes them in float64, and float32 ones would differ)."""
    got, n = np.asarray(azimuths), len(view)
    if np.asarray(view).dtype != np.float32:
        raise PoleImageError(f"view_azimuths are of float32 points only; the view's points are {view.dtype}")
    if got.shape != (n,) or got.dtype != np.float32:
        raise PoleImageError(
            f"view_azimuths must be ({n},) float32 (azimuths_of), got {got.shape} {got.dtype}"
        )


def _bearing(pole: Pole, half_width_m: float) -> tuple[float, float, float]:
    """A pole's horizontal range (metres), its azimuth and the half-angle a width of ``2 * half_width_m``
    across it spans seen from the sensor (radians)."""
    r = pole.range_m
    return r, float(np.arctan2(pole.y, pole.x)), float(np.arcsin(min(1.0, half_width_m / max(r, 0.1))))


class _RangeView:
    """The scan as seen from the sensor (azimuth, elevation, horizontal range), sorted by azimuth."""

    BINS = 7200  # 0.05-degree azimuth bins
    ROW0 = 400  # quarter-degree elevation rows from -100 to +100 degrees

    def __init__(
        self,
        xyz: npt.NDArray[np.float32],
        around: F64,
        max_range: float,
        azimuths: npt.NDArray[np.float32] | None = None,
    ) -> None:
        """Keeps only the returns at the azimuths of the points ``around`` (K, 2) and beside them; those
        within ``max_range`` (horizontal, metres) are what stands beside a pole, those beyond what the rays
        that passed it reached. azimuths: (N,) ``arctan2(y, x)`` of ``xyz``, where the caller has them."""
        x, y = xyz[:, 0], xyz[:, 1]
        az = np.arctan2(y, x) if azimuths is None else azimuths
        bins = ((az + np.float32(np.pi)) * np.float32(self.BINS / (2 * np.pi))).astype(np.int32) % self.BINS
        wanted = np.zeros(self.BINS, bool)
        centre_bins = ((np.arctan2(around[:, 1], around[:, 0]) + np.pi) * (self.BINS / (2 * np.pi))).astype(
            int
        )
        # a candidate's own width (up to the largest radius) and the 1.5 degrees tested beside it, with margin
        ranges = np.maximum(np.hypot(around[:, 0], around[:, 1]), 0.6)
        reach = np.degrees(np.arcsin(np.minimum(1.0, 0.55 / ranges))) + 1.8
        for b, w in zip(centre_bins, np.ceil(reach / (360.0 / self.BINS)).astype(int), strict=True):
            wanted[np.arange(b - w, b + w + 1) % self.BINS] = True
        keep = np.flatnonzero(wanted[bins])
        rng = np.hypot(x[keep], y[keep])
        # sorted by bin (a radix sort on small integers), then made monotone within each bin for searchsorted
        order = np.argsort(bins[keep].astype(np.int16), kind="stable")
        keep = keep[order]
        self.az = np.maximum.accumulate(az[keep])  # moves values by less than one bin
        self.rng = rng[order]
        self.inside = self.rng < max_range
        self.elev = np.degrees(np.arctan2(xyz[keep, 2], self.rng))
        self.row = self._rows(self.elev)

    @classmethod
    def _rows(cls, elev_deg: npt.NDArray[np.floating]) -> npt.NDArray[np.int32]:
        """Quarter-degree elevation rows, as indices into a table of rows (beams span -25..+3 degrees)."""
        return np.clip(np.round(elev_deg * 4).astype(np.int32) + cls.ROW0, 0, 2 * cls.ROW0)

    def seen_through_slit(self, pole: Pole, shaft: F64, cfg: DetectionConfig) -> bool:
        """Whether the returns beside the pole, at its elevations, come mostly from things in front of it.

        A pole standing free has background (or nothing) beside it. A strip of a facade seen through a gap
        between two nearer objects looks thin and isolated in the grid, but beside it are the occluders.
        """
        r, az_c, half = _bearing(pole, pole.radius + 0.05)
        near, far = np.radians(0.25), np.radians(1.5)
        if len(shaft) == 0:
            return False
        elev = np.degrees(np.arctan2(shaft[:, 2], np.hypot(shaft[:, 0], shaft[:, 1])))
        rows = np.zeros(2 * self.ROW0 + 1, bool)
        rows[self._rows(elev)] = True
        front = back = 0
        for lo, hi in ((az_c - half - far, az_c - half - near), (az_c + half + near, az_c + half + far)):
            a, b = np.searchsorted(self.az, np.array([lo, hi], dtype=np.float32))
            d = self.rng[a:b][rows[self.row[a:b]] & self.inside[a:b]]
            front += int((d < r - 0.5).sum())
            back += int((d > r + 0.5).sum())
        return front >= 5 and front > cfg.slit_front_share * (front + back)

    def on_surface(self, pole: Pole, shaft: F64, cfg: DetectionConfig) -> bool:
        """Whether the pole's returns ``shaft`` continue a surface: ring by ring, the range of its own returns
        and of the two nearest in azimuth on either side of it change evenly with the azimuth, as on a
        plane.

        A wall seen at a grazing angle by a sensor of few columns a turn falls apart into columns of returns
        some decimetres apart along it, each as thin and as free around as a pole in the grid; beside each
        lie the wall's next columns, nearer on one side and farther on the other, their range changing by
        the same step from column to column. Beside a pole lies what is behind it or in front of it: the
        range jumps at the pole, or (a wall on one side, a car on the other) it jumps by unequal steps.
        """
        if len(shaft) == 0 or cfg.surface_share >= 1.0:  # a share no row count can exceed: never
            return False
        r, az_c, half = _bearing(pole, pole.radius + 0.05)
        far = np.radians(1.5)
        rows = self._rows(np.degrees(np.arctan2(shaft[:, 2], np.hypot(shaft[:, 0], shaft[:, 1]))))
        own, of_row = np.unique(rows, return_inverse=True)
        # per row of the pole's own: its returns' mean position, then two returns on either side
        n = np.bincount(of_row)
        p = np.stack([np.bincount(of_row, shaft[:, j]) / n for j in (0, 1)], axis=1)
        az = np.full((len(own), 5), np.nan)
        rng = np.full((len(own), 5), np.nan)
        az[:, 2], rng[:, 2] = np.arctan2(p[:, 1], p[:, 0]) - az_c, np.hypot(p[:, 0], p[:, 1])
        a, b = np.searchsorted(self.az, np.array([az_c - half - far, az_c + half + far], dtype=np.float32))
        slot_of = np.full(2 * self.ROW0 + 1, -1)
        slot_of[own] = np.arange(len(own))
        k = np.arange(a, b)
        slot = slot_of[self.row[a:b]]
        d_az = self.az[a:b] - az_c
        # beside the pole, in its rows, and not its own silhouette (its radius may be under-estimated)
        far_from_axis = self.rng[a:b] ** 2 + r * r - 2 * r * self.rng[a:b] * np.cos(d_az)
        keep = (slot >= 0) & self.inside[a:b] & (np.abs(d_az) > half)
        keep &= far_from_axis > (pole.radius + 0.15) ** 2
        k, slot, d_az = k[keep], slot[keep], d_az[keep]
        # per row and side, its two returns nearest the pole in azimuth
        group = 2 * slot + (d_az > 0)
        order = np.lexsort((np.abs(d_az), group))
        k, group, d_az = k[order], group[order], d_az[order]
        # one return per azimuth (the view's bin): a quarter-degree row holds two or three of a VLS-128's
        # lasers (0.11 degrees apart), whose returns of one firing share its azimuth and would be taken for
        # the next columns; the nearest in azimuth of each row, side and bin is kept (sorted so, a bin's
        # returns lie together)
        az_bin = np.round(d_az * (self.BINS / (2 * np.pi))).astype(np.int64)
        first = np.ones(len(k), bool)
        first[1:] = (group[1:] != group[:-1]) | (az_bin[1:] != az_bin[:-1])
        k, group, d_az = k[first], group[first], d_az[first]
        rank = np.arange(len(k)) - np.searchsorted(group, group, side="left")
        two = rank < 2
        k, group, rank = k[two], group[two], rank[two]
        col = np.where(group % 2 == 1, 3 + rank, 1 - rank)
        az[group // 2, col] = d_az[two]
        rng[group // 2, col] = self.rng[k]
        full = np.isfinite(rng).all(axis=1)
        if full.sum() < 2:
            return False
        az, rng = az[full], rng[full]
        # the range's steps from return to return, per radian of azimuth: alike on a plane seen at a slant
        # (a plate facing the sensor, whose steps are noise about none, is no wall seen edge-on)
        steps = np.diff(rng, axis=1) / np.maximum(np.diff(az, axis=1), 1e-9)
        # the two steps at the pole and the next on at least one side alike (the other side may turn a corner)
        ratio = cfg.surface_step_ratio
        even = self._alike(steps[:, 0:3], ratio) | self._alike(steps[:, 1:4], ratio)
        return bool(even.sum() > cfg.surface_share * len(even))

    @staticmethod
    def _alike(steps: F64, ratio: float) -> npt.NDArray[np.bool_]:
        """Per row: its steps all one way, the largest at most ``ratio`` times the smallest."""
        size = np.abs(steps)
        same_way = (np.sign(steps) == np.sign(steps[:, :1])).all(axis=1)
        return np.asarray(same_way & (size.max(axis=1) <= ratio * size.min(axis=1)), bool)

    def floats(self, pole: Pole, shaft: F64, cfg: DetectionConfig) -> bool:
        """Whether rays passed where the pole would stand below its lowest return, or through the widest gap
        between its returns ``shaft`` (sensor frame): a pole stands on the ground and is whole.

        A sparse sensor's rings cross a tree's crown a few at a time, and a column of leaves can look as
        thin and free as a pole; below it, rays pass on to what lies behind. A person standing under the
        edge of a crown looks like a pole's foot, the leaves above it like its top, and rays pass between
        the two. A pole hidden below by a car or a hedge has the car's or the hedge's returns there, in
        front of it; a sign's plate hung beside its post, a flat face at any slant, is exempt (its post may
        be too thin for the rays to find).
        """
        if len(shaft) == 0 or cfg.under_rings == 0:
            return False
        z = shaft[:, 2] - pole.z
        heights = np.sort(z)
        spans = [(cfg.min_height_m, float(heights[0]) - 0.3, 0)]  # (from, to, the returns above: from index)
        if len(heights) > 1:
            g = int(np.argmax(np.diff(heights)))
            spans.append((float(heights[g]) + 0.15, float(heights[g + 1]) - 0.15, g + 1))
        for low, high, first in spans:
            if high - low < 0.3:
                continue
            above = shaft[z >= heights[first]]
            if len(above) < 3 or self._flat(pole, above, cfg) or not self._passed(pole, low, high, cfg):
                continue
            return True
        return False

    @staticmethod
    def _flat(pole: Pole, returns: F64, cfg: DetectionConfig) -> bool:
        """Whether ``returns`` lie on a flat face (a plate, at any slant): leaves return from deep inside."""
        u = np.array([pole.x, pole.y]) / max(pole.range_m, 0.1)
        depth, across = returns[:, :2] @ u, returns[:, :2] @ np.array([-u[1], u[0]])
        da, dd = across - across.mean(), depth - depth.mean()
        off_plane = dd - da * float((da * dd).sum() / max(float((da * da).sum()), 1e-12))
        lo_d, hi_d = np.percentile(off_plane, [10, 90])
        return bool(hi_d - lo_d <= cfg.plate_depth_m)

    def _passed(self, pole: Pole, low: float, high: float, cfg: DetectionConfig) -> bool:
        """Whether ``cfg.under_rings`` rings or more went on past the pole's far side (by 0.15 m) at heights
        from ``low`` to ``high`` above its base."""
        r = pole.range_m
        _, az_c, half = _bearing(pole, 0.7 * pole.radius)
        a, b = np.searchsorted(self.az, np.array([az_c - half, az_c + half], dtype=np.float32))
        # the height at the pole's range of each ray that went on past it
        past = self.rng[a:b] > r + pole.radius + 0.15
        height = r * np.tan(np.radians(self.elev[a:b][past])) - pole.z
        through = (height >= low) & (height <= high)
        return len(np.unique(self.row[a:b][past][through])) >= cfg.under_rings


def _refine(
    pts: F64,
    hag: F64,
    centre: F64,
    votes: int,
    n_slices: int,
    ground: GroundModel,
    cfg: DetectionConfig,
) -> Pole | None:
    """Axis, radius, base and height of one candidate from its own returns; None when it is no pole."""
    c = centre.copy()
    core = np.zeros(len(pts), bool)
    for _ in range(3):  # re-centre on the densest part: signs, lamps or a wall behind may pull the mean
        d = np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1])
        core = d < cfg.max_radius_m
        if core.sum() < cfg.min_points:
            return None
        moved = _quantiles(pts[core, :2], (0.5,))[0]
        if np.abs(moved - c).max() < 0.01:
            break
        c = moved
    p, h = pts[core], hag[core]
    extent = float(h.max() - h.min())
    if extent < cfg.min_extent_m:
        return None
    top = float(h.max())
    sl = ((h - cfg.min_height_m) / cfg.slice_m).astype(np.int64)
    # The line of sight to the candidate, and the across-track coordinate of each return.
    u = c / max(float(np.linalg.norm(c)), 1e-6)
    v = np.array([-u[1], u[0]])
    across = p[:, :2] @ v
    lo, hi, radius = _arc_width(across, cfg)
    if hi - lo > 2 * cfg.max_radius_m * 0.9:
        return None
    # A pole's returns lie on its near half: no deeper along the line of sight than its radius. A wall
    # fragment seen edge-on (cut out by a shadow) is thin across but deep along. Measured slice by slice,
    # between quantiles: mixed returns at a pole's silhouette (between the pole and what lies behind it)
    # and range noise make the full spread grow with the number of returns.
    _, counts, depth = _slice_spread(p[:, :2] @ u, sl, cfg.depth_quantile)
    depth = depth[counts >= 3]
    max_depth = cfg.max_depth_ratio * radius + cfg.max_depth_slack_m
    if depth.size and float(_quantiles(depth, (0.5,))[0]) > max_depth:
        return None
    # The axis and radius from the shaft alone: the slices no wider than most. A sign plate, a lamp or a
    # canopy in a few slices is wider, and would pull them.
    ids, counts, width = _slice_spread(across, sl, cfg.depth_quantile)
    full = counts >= 3
    if full.any():
        narrow = np.zeros(n_slices + 1, bool)
        narrow[ids[full & (width <= 1.5 * _quantiles(width[full], (0.5,))[0] + 0.05)]] = True
        on = narrow[np.clip(sl, 0, n_slices)]
        if on.sum() >= cfg.min_points:
            p, h, across = p[on], h[on], across[on]
            lo, hi, radius = _arc_width(across, cfg)
    # Centroid of the visible half-arc lies 2r/pi in front of the axis (toward the sensor).
    mean = p[:, :2].mean(axis=0)
    axis = np.array([mean @ u + 2 * radius / np.pi, (lo + hi) / 2])
    xy = axis[0] * u + axis[1] * v
    base = float(ground.height_at(np.array([xy[0]]), np.array([xy[1]]))[0])
    if not np.isfinite(base):
        base = float(np.median(p[:, 2] - h))
    # People, shrubs and vans end below the highest beam's reach at their range; a pole goes on above it
    # (or stands clearly taller than anything else on a sidewalk).
    reach = float(_beam_reach(np.hypot(*xy), base, cfg))
    if top < min(reach - cfg.top_slack_m, cfg.tall_m):
        return None
    coverage = votes / n_slices
    score = float(np.clip(0.5 * coverage + 0.5 * min(1.0, extent / 2.0), 0.0, 1.0))
    return Pole(
        x=float(xy[0]),
        y=float(xy[1]),
        z=base,
        height=top,
        radius=radius,
        score=score,
        points=len(p),
    )


I64 = npt.NDArray[np.int64]


def _arc_width(across: F64, cfg: DetectionConfig) -> tuple[float, float, float]:
    """The visible arc across the line of sight (its 5 % and 95 % quantiles) and the radius it gives."""
    lo, hi = _quantiles(across, (0.05, 0.95))
    return float(lo), float(hi), float(np.clip((hi - lo) / 2 + 0.01, 0.02, cfg.max_radius_m))


def _slice_spread(x: F64, sl: I64, q: float) -> tuple[I64, I64, F64]:
    """Per slice of ``sl`` (ids, counts, spread of ``x`` from its q to its 1 - q quantile, nearest rank)."""
    order = np.lexsort((x, sl))
    s_sorted = sl[order]
    # where each slice's run begins, and its length (by comparisons: np.diff's prepend and append cost
    # more than the sort for a pole's few hundred returns)
    head = np.empty(len(sl), bool)
    head[:1] = True
    np.not_equal(s_sorted[1:], s_sorted[:-1], out=head[1:])
    starts = np.flatnonzero(head)
    counts = np.empty(len(starts), np.int64)
    counts[:-1] = starts[1:] - starts[:-1]
    counts[-1:] = len(sl) - starts[-1:]
    xs = x[order]
    first = starts + np.floor(q * (counts - 1)).astype(np.int64)
    last = starts + np.ceil((1 - q) * (counts - 1)).astype(np.int64)
    return s_sorted[starts], np.asarray(counts, np.int64), np.asarray(xs[last] - xs[first], np.float64)


def _quantiles(a: F64, qs: tuple[float, ...]) -> F64:
    """``np.quantile(a, qs, axis=0)`` (linear interpolation) by partial sorting, without its overhead (a
    pole's few hundred returns: the bookkeeping in Python lists, not in arrays of one or two)."""
    n = len(a)
    pos = [q * (n - 1) for q in qs]
    lo = [int(p) for p in pos]  # positions are >= 0: int() is floor
    hi = [min(k + 1, n - 1) for k in lo]
    part = np.partition(a, sorted(set(lo + hi)), axis=0)
    rows = [part[k] * (1 - (p - k)) + part[j] * (p - k) for p, k, j in zip(pos, lo, hi, strict=True)]
    return np.asarray(rows, dtype=np.float64)


def _merge(poles: list[Pole], dist: float) -> list[Pole]:
    """Keep the best of poles whose axes ended up closer than ``dist`` after refinement."""
    out: list[Pole] = []
    for p in sorted(poles, key=lambda q: -q.score):
        if all(np.hypot(p.x - q.x, p.y - q.y) >= dist for q in out):
            out.append(p)
    return out
