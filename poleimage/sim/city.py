"""The procedural city: a street grid over gentle hills, with buildings, boundaries, poles and furniture.

Streets run along x and y; ``Street.coord`` is the constant coordinate of its centre line. Every street has a
pole style picked from a few templates, with regular spacing, so that whole street layouts repeat: the
perceptual aliasing the Pole-Image method is meant to overcome.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from poleimage.errors import SimulationError
from poleimage.sim import objects as ob
from poleimage.sim.config import CityConfig
from poleimage.sim.geometry import Mesh, box, concat, ellipsoid

logger = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]

CURB_HEIGHT = 0.15
NUISANCE_UID0 = 40000  # instance ids of cars and pedestrians start here; static objects stay below
LANE_WIDTH = 3.25
PARKING_WIDTH = 2.1
PROPERTY_LINE_REACH_M = 0.7

# Pole styles of a street: (kind/model, spacing m, sides) per row of poles. "+"/"-" is the side of the street,
# "both" places a row on each side, "stagger" both sides offset by half the spacing.
STREET_STYLES: dict[str, list[tuple[str, float, str]]] = {
    "lights_both": [("streetlight_a", 30.0, "stagger")],
    "lights_trees": [("streetlight_b", 24.0, "+"), ("tree", 9.0, "-")],
    "utility_lights": [("utility", 38.0, "+"), ("streetlight_a", 34.0, "-")],
    "avenue": [("tree", 8.5, "both"), ("streetlight_b", 26.0, "both")],
    "lights_one": [("streetlight_a", 28.0, "-")],
}
POLE_CURB_OFFSET = {"streetlight_a": 0.6, "streetlight_b": 0.55, "utility": 0.5, "tree": 1.1}


class Terrain:
    """Smooth hills: a tilt plus three long sine waves; ``height`` is the bare terrain under everything."""

    def __init__(self, rng: np.random.Generator, amplitude: float) -> None:
        self.tilt = rng.uniform(-0.012, 0.012, size=2) * (amplitude > 0)
        self.waves = [
            (
                amplitude * w,
                2 * np.pi / rng.uniform(250.0, 700.0),
                rng.uniform(0, 2 * np.pi),
                rng.uniform(0, np.pi),
            )
            for w in (0.5, 0.3, 0.2)
        ]

    def height(self, x: npt.ArrayLike, y: npt.ArrayLike) -> F64:
        xa = np.asarray(x, dtype=np.float64)
        ya = np.asarray(y, dtype=np.float64)
        z = self.tilt[0] * xa + self.tilt[1] * ya
        for amp, k, phase, angle in self.waves:
            z = z + amp * np.sin(k * (np.cos(angle) * xa + np.sin(angle) * ya) + phase)
        return np.asarray(z, dtype=np.float64)


@dataclass(frozen=True)
class Street:
    """A straight street. axis "x": runs along x at y = coord; axis "y": runs along y at x = coord."""

    index: int
    axis: Literal["x", "y"]
    coord: float
    lanes_per_direction: int
    sidewalk_width: float
    style: str
    lane_width: float = LANE_WIDTH
    parking_width: float = PARKING_WIDTH  # 0: no parking lane, the lanes run up to the curb

    @property
    def half_width(self) -> float:
        """Centre line to curb, metres."""
        return self.lanes_per_direction * self.lane_width + self.parking_width

    def point(self, u: float, side: int, offset: float) -> tuple[float, float]:
        """World (x, y) at distance ``u`` along the street, ``offset`` metres beyond the curb of ``side``."""
        d = side * (self.half_width + offset)
        return (u, self.coord + d) if self.axis == "x" else (self.coord + d, u)

    def toward_road(self, side: int) -> float:
        """Bearing from a point of ``side``'s sidewalk toward the centre line, radians."""
        if self.axis == "x":
            return -np.pi / 2 if side > 0 else np.pi / 2
        return np.pi if side > 0 else 0.0

    @property
    def yaw(self) -> float:
        return 0.0 if self.axis == "x" else np.pi / 2


@dataclass
class City:
    """The static world: streets, ground, buildings and every static object, with their ground truth."""

    config: CityConfig
    terrain: Terrain
    xs: F64  # x coordinates of the streets running along y (grid columns)
    ys: F64  # y coordinates of the streets running along x (grid rows)
    streets: list[Street]
    extent: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax of the ground
    ground: Mesh
    buildings: F64  # (B, 5): xmin, ymin, xmax, ymax, height
    objects: list[ob.SimObject] = field(default_factory=list)
    next_uid: int = 1

    # ---- geometry queries ---------------------------------------------------------------------------------
    def _street_distance(self, x: F64, y: F64) -> tuple[F64, F64, F64]:
        """Per point: distance beyond the nearest curb (negative on the road), its street's sidewalk width and
        the distance to that centre line."""
        best, walk, centre, _ = self._nearest_street(x, y)
        return best, walk, centre

    def _nearest_street(self, x: F64, y: F64) -> tuple[F64, F64, F64, F64]:
        """``_street_distance`` and, last, the nearest street's parking-lane width."""
        best = np.full(x.shape, np.inf)
        walk = np.zeros(x.shape)
        centre = np.full(x.shape, np.inf)
        parking = np.zeros(x.shape)
        for st in self.streets:
            dc = np.abs(y - st.coord) if st.axis == "x" else np.abs(x - st.coord)
            d = dc - st.half_width
            better = d < best
            best = np.where(better, d, best)
            walk = np.where(better, st.sidewalk_width, walk)
            centre = np.where(better, dc, centre)
            parking = np.where(better, st.parking_width, parking)
        return best, walk, centre, parking

    def zone(self, x: npt.ArrayLike, y: npt.ArrayLike) -> npt.NDArray[np.int8]:
        """0 = road, 1 = sidewalk, 2 = lot (private land behind the sidewalk), per point."""
        xa = np.atleast_1d(np.asarray(x, dtype=np.float64))
        ya = np.atleast_1d(np.asarray(y, dtype=np.float64))
        d, walk, _ = self._street_distance(xa, ya)
        return np.where(d < 0, 0, np.where(d < walk, 1, 2)).astype(np.int8)

    def surface(self, x: F64, y: F64) -> F64:
        """Height of the built surface above bare terrain: road crown, or the curb height off the road."""
        d, _, centre = self._street_distance(x, y)
        hw = np.maximum(centre - d, 1e-6)  # the half width of the nearest street
        crown = 0.08 * (1.0 - (centre / hw) ** 2)
        return np.where(d < 0, crown, CURB_HEIGHT)

    def ground_z(self, x: npt.ArrayLike, y: npt.ArrayLike) -> F64:
        """Height of the ground (road, sidewalk or lot surface) at (x, y), metres."""
        xa = np.atleast_1d(np.asarray(x, dtype=np.float64))
        ya = np.atleast_1d(np.asarray(y, dtype=np.float64))
        return self.terrain.height(xa, ya) + self.surface(xa, ya)

    def in_building(self, x: npt.ArrayLike, y: npt.ArrayLike, pad: float = 0.3) -> npt.NDArray[np.bool_]:
        xa = np.atleast_1d(np.asarray(x, dtype=np.float64))[:, None]
        ya = np.atleast_1d(np.asarray(y, dtype=np.float64))[:, None]
        b = self.buildings
        inside = (xa > b[:, 0] - pad) & (xa < b[:, 2] + pad) & (ya > b[:, 1] - pad) & (ya < b[:, 3] + pad)
        return np.asarray(inside.any(axis=1))

    def on_property_line(self, x: float, y: float, pad: float) -> bool:
        """Whether a footprint of radius ``pad`` at (x, y) would touch a fence, wall or hedge line (a hedge's
        clumps and the foliage returns inside them reach PROPERTY_LINE_REACH_M off its line)."""
        d, walk, _ = self._street_distance(np.array([x]), np.array([y]))
        return bool(abs(d[0] - walk[0] - 0.15) < pad + PROPERTY_LINE_REACH_M)

    def nearest_street(self, x: float, y: float) -> tuple[Street, int]:
        """The street whose centre line is nearest to (x, y), and the side of it the point is on."""
        best = min(self.streets, key=lambda st: abs((y if st.axis == "x" else x) - st.coord))
        return best, (1 if (y if best.axis == "x" else x) >= best.coord else -1)

    def near_crossing(self, st: Street, u: float, clearance: float) -> bool:
        """Whether distance ``u`` along ``st`` lies within ``clearance`` of a crossing street's sidewalk."""
        return any(
            cs.axis != st.axis and abs(u - cs.coord) < cs.half_width + cs.sidewalk_width + clearance
            for cs in self.streets
        )

    def poles(self) -> list[ob.SimObject]:
        return [o for o in self.objects if o.pole is not None]

    def new_uid(self) -> int:
        uid = self.next_uid
        self.next_uid += 1
        if uid >= NUISANCE_UID0:
            raise SimulationError(
                f"the city holds more than {NUISANCE_UID0 - 1} static objects, more than the label files' "
                "16-bit instance ids can name; simulate fewer or smaller blocks"
            )
        return uid

    @property
    def road_length_m(self) -> float:
        """Length of street centre line inside the grid (between the outer streets), metres."""
        return float(len(self.xs) * (self.ys[-1] - self.ys[0]) + len(self.ys) * (self.xs[-1] - self.xs[0]))


class Footprints:
    """Circles already taken on the ground, in a hash grid, to keep objects from overlapping."""

    def __init__(self, cell: float = 4.0) -> None:
        self.cell = cell
        self.cells: dict[tuple[int, int], list[tuple[float, float, float]]] = {}

    def _key(self, x: float, y: float) -> tuple[int, int]:
        return (int(np.floor(x / self.cell)), int(np.floor(y / self.cell)))

    def free(self, x: float, y: float, r: float, clearance: float = 0.25) -> bool:
        i, j = self._key(x, y)
        reach = int(np.ceil((r + clearance + 3.0) / self.cell))
        for di in range(-reach, reach + 1):
            for dj in range(-reach, reach + 1):
                for ox, oy, orad in self.cells.get((i + di, j + dj), ()):
                    if (ox - x) ** 2 + (oy - y) ** 2 < (orad + r + clearance) ** 2:
                        return False
        return True

    def add(self, x: float, y: float, r: float) -> None:
        self.cells.setdefault(self._key(x, y), []).append((x, y, r))


def _grid_lines(rng: np.random.Generator, n_blocks: int, lo: float, hi: float) -> F64:
    sizes = rng.uniform(lo, hi, size=n_blocks)
    return np.concatenate([[0.0], np.cumsum(sizes)])


def _ground_mesh(city: City, res: float) -> Mesh:
    """Heightfield of the whole ground with break lines at every curb, so curbs are sharp 15 cm steps."""
    xmin, ymin, xmax, ymax = city.extent

    def axis_samples(lo: float, hi: float, axis: str) -> F64:
        breaks = []
        for st in city.streets:
            if st.axis != axis:
                continue
            for s in (-1, 1):
                c = st.coord + s * st.half_width
                breaks += [c - 0.02, c + 0.02]
        brk = np.array(breaks)
        uni = np.arange(lo, hi + 1e-9, res)
        if brk.size:
            uni = uni[np.min(np.abs(uni[:, None] - brk[None, :]), axis=1) > 0.15 * res]
        return np.unique(np.concatenate([uni, brk[(brk > lo) & (brk < hi)], [lo, hi]]))

    gx = axis_samples(xmin, xmax, "y")  # streets along y have constant x: their curbs break the x axis
    gy = axis_samples(ymin, ymax, "x")
    mx, my = np.meshgrid(gx, gy, indexing="ij")
    z = city.ground_z(mx.ravel(), my.ravel())
    verts = np.stack([mx.ravel(), my.ravel(), z], axis=1)
    nx, ny = len(gx), len(gy)
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)
    cen = verts[tris].mean(axis=1)
    zone = city.zone(cen[:, 0], cen[:, 1])
    dist, _, _, parking = city._nearest_street(cen[:, 0], cen[:, 1])
    labels = np.where(
        zone == 0,
        np.where(dist > -parking, ob.PARKING, ob.ROAD),
        np.where(zone == 1, ob.SIDEWALK, ob.TERRAIN),
    ).astype(np.uint16)
    return Mesh(verts, tris, labels)


def build_city(config: CityConfig, rng: np.random.Generator) -> City:
    """Lay out the whole static city. Deterministic for a given ``rng`` state."""
    xs = _grid_lines(rng, config.blocks_x, config.block_min_m, config.block_max_m)
    ys = _grid_lines(rng, config.blocks_y, config.block_min_m, config.block_max_m)
    styles = list(STREET_STYLES)
    narrowing = rng.spawn(1)[0]  # a child stream: drawing from it leaves rng where it was
    streets: list[Street] = []
    for axis, coords in (("x", ys), ("y", xs)):
        for c in coords:
            main = rng.uniform() < 0.15
            sidewalk = float(rng.choice([2.5, 3.0, 3.5, 4.0]))
            style = str(rng.choice(styles))
            # side streets as real ones come: some narrow, some without a parking lane, so that facades,
            # walls and hedges stand 4-6 m from a drive as often as parked cars do (a stream of its own,
            # so that the rest of a seed's city is drawn as before)
            narrow = not main and narrowing.uniform() < config.narrow_street_p
            streets.append(
                Street(
                    index=len(streets),
                    axis=axis,  # type: ignore[arg-type]
                    coord=float(c),
                    lanes_per_direction=2 if main else 1,
                    sidewalk_width=float(narrowing.choice([1.5, 2.0, 2.5])) if narrow else sidewalk,
                    style=style,
                    lane_width=float(narrowing.uniform(2.75, 3.1)) if narrow else LANE_WIDTH,
                    parking_width=(0.0 if narrowing.uniform() < 0.5 else 2.0) if narrow else PARKING_WIDTH,
                )
            )
    m = config.margin_m
    extent = (-m, -m, float(xs[-1]) + m, float(ys[-1]) + m)
    city = City(
        config=config,
        terrain=Terrain(rng, config.terrain_amplitude_m),
        xs=xs,
        ys=ys,
        streets=streets,
        extent=extent,
        ground=Mesh.empty(),
        buildings=np.zeros((0, 5)),
    )
    city.ground = _ground_mesh(city, config.ground_resolution_m)
    taken = Footprints()
    _place_buildings(city, taken, rng)
    _place_street_poles(city, taken, rng)
    _place_intersection_poles(city, taken, rng)
    _place_signs(city, taken, rng)
    _place_bus_shelters(city, taken, rng)
    _place_furniture(city, taken, rng)
    logger.info(
        "city: %.1f km of road, %d buildings, %d poles, %d objects",
        city.road_length_m / 1000,
        len(city.buildings),
        len(city.poles()),
        len(city.objects),
    )
    return city


# ---------------------------------------------------------------------------------------------------------
# Buildings and property boundaries.


def _block_sides(city: City) -> list[tuple[Street, int, float, float]]:
    """Every sidewalk back edge that fronts a block: (street, side, u_start, u_end)."""
    out = []
    for st in city.streets:
        cross = city.xs if st.axis == "x" else city.ys
        lo_ext, hi_ext = street_span(city, st, margin=0.0)
        cross_streets = [s for s in city.streets if s.axis != st.axis]
        cuts = [lo_ext]
        for cs, c in zip(cross_streets, cross, strict=True):
            cuts += [c - cs.half_width - cs.sidewalk_width, c + cs.half_width + cs.sidewalk_width]
        cuts.append(hi_ext)
        for side in (-1, 1):
            for k in range(0, len(cuts), 2):
                if cuts[k + 1] - cuts[k] > 4.0:
                    out.append((st, side, cuts[k], cuts[k + 1]))
    return out


def _add(
    city: City, obj_kind: str, x: float, y: float, z: float, foot: float, mesh: Mesh, **kw: object
) -> ob.SimObject:
    o = ob.SimObject(uid=city.new_uid(), kind=obj_kind, x=x, y=y, z=z, footprint=foot, mesh=mesh, **kw)  # type: ignore[arg-type]
    city.objects.append(o)
    return o


def _overlaps(rect: list[float], others: list[list[float]], pad: float = 0.3) -> bool:
    x0, y0, x1, y1 = rect[:4]
    return any(x0 < o[2] + pad and o[0] - pad < x1 and y0 < o[3] + pad and o[1] - pad < y1 for o in others)


def _place_buildings(city: City, taken: Footprints, rng: np.random.Generator) -> None:
    """Facades along every block side, then what stands in front of them: boundaries, shrubs, yard trees.

    A building that would overlap one already placed (at block corners, where two frontages meet) is left
    out; yards are furnished only once every building stands, so nothing ends up inside one.
    """
    rects: list[list[float]] = []
    yards: list[tuple[Street, int, float, float, float, bool]] = []
    for st, side, u0, u1 in _block_sides(city):
        u = u0
        while u < u1 - 3.0:
            seg = min(float(rng.uniform(9.0, 30.0)), u1 - u)
            gap_lot = rng.uniform() < 0.06
            setback = 0.0 if rng.uniform() < 0.4 else float(rng.uniform(0.8, 5.0))
            if not gap_lot:
                depth = float(rng.uniform(9.0, 18.0))
                height = float(rng.uniform(5.5, 24.0))
                gap = float(rng.choice([0.0, 0.0, 0.0, rng.uniform(1.0, 4.0)]))
                a = st.point(u + gap / 2, side, st.sidewalk_width + setback)
                b = st.point(u + seg - gap / 2, side, st.sidewalk_width + setback + depth)
                x0, x1 = sorted((a[0], b[0]))
                y0, y1 = sorted((a[1], b[1]))
                rect = [x0, y0, x1, y1, height]
                if x1 - x0 > 1.0 and y1 - y0 > 1.0 and not _overlaps(rect, rects):
                    rects.append(rect)
            yards.append((st, side, u, u + seg, setback, gap_lot))
            u += seg
    city.buildings = np.asarray(rects, dtype=np.float64).reshape(-1, 5)
    for x0, y0, x1, y1, h in city.buildings:
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        zb = float(city.ground_z(np.array([x0, x1, x0, x1]), np.array([y0, y0, y1, y1])).min()) - 0.3
        mesh = box((x1 - x0, y1 - y0, h + 0.3), (cx, cy, zb), ob.BUILDING)
        _add(city, "building", cx, cy, zb, max(x1 - x0, y1 - y0) / 2, mesh)
    for st, side, ua, ub, setback, gap_lot in yards:
        if setback > 0.9 or gap_lot:
            _property_line(city, st, side, ua, ub, rng)
        if setback > 2.5 and rng.uniform() < 0.6:
            px, py = st.point(
                ua + (ub - ua) * float(rng.uniform(0.3, 0.7)), side, st.sidewalk_width + setback / 2
            )
            if not city.in_building(px, py, 1.0)[0] and taken.free(px, py, 0.5):
                add_pole(city, taken, "tree", px, py, 0.0, rng)
        if setback > 1.5 or gap_lot:
            _yard_shrubs(city, taken, st, side, ua, ub, setback if not gap_lot else 8.0, rng)


def _yard_shrubs(
    city: City,
    taken: Footprints,
    st: Street,
    side: int,
    u0: float,
    u1: float,
    depth: float,
    rng: np.random.Generator,
) -> None:
    """Bushes in a front yard: clumps of foliage between the property line and the facade."""
    if rng.uniform() > 0.85:
        return
    for _ in range(int(rng.integers(2, 3 + int((u1 - u0) / 3)))):
        off = st.sidewalk_width + float(rng.uniform(0.9, max(1.0, depth - 0.6)))
        x, y = st.point(float(rng.uniform(u0 + 0.5, u1 - 0.5)), side, off)
        if city.in_building(x, y, 0.9)[0] or city.on_property_line(x, y, 0.7) or not taken.free(x, y, 0.9):
            continue
        z = float(city.ground_z(x, y)[0])
        h = float(rng.uniform(0.5, 1.8))
        parts = []
        for _ in range(3):
            c = (x + rng.normal(0, 0.15), y + rng.normal(0, 0.15), z + h * rng.uniform(0.3, 0.6))
            radii = (rng.uniform(0.3, 0.6), rng.uniform(0.3, 0.6), h * 0.45)
            parts.append(ellipsoid(radii, c, ob.VEGETATION))
        _add(city, "shrub", x, y, z, 0.9, concat(parts))
        taken.add(x, y, 0.9)


def _property_line(city: City, st: Street, side: int, u0: float, u1: float, rng: np.random.Generator) -> None:
    r = rng.uniform()
    if r < 0.2:
        return
    off = st.sidewalk_width + 0.15
    # keep the longest stretch clear of buildings (a corner building of the crossing street may stand here)
    us = np.arange(u0 + 0.2, u1 - 0.2, 0.25)
    if us.size < 2:
        return
    pts = np.array([st.point(float(u), side, off) for u in us])
    clear = ~city.in_building(pts[:, 0], pts[:, 1], 0.25)
    best, run_start, best_span = 0, None, (0, 0)
    for k, ok in enumerate([*clear.tolist(), False]):
        if ok and run_start is None:
            run_start = k
        elif not ok and run_start is not None:
            if k - run_start > best:
                best, best_span = k - run_start, (run_start, k - 1)
            run_start = None
    if best * 0.25 < 2.0:
        return
    a2 = st.point(float(us[best_span[0]]), side, off)
    b2 = st.point(float(us[best_span[1]]), side, off)
    za = float(city.ground_z(*a2)[0]) - 0.03
    zb = float(city.ground_z(*b2)[0]) - 0.03
    a, b = (a2[0], a2[1], za), (b2[0], b2[1], zb)
    add_boundary(city, "fence" if r < 0.6 else "wall" if r < 0.8 else "hedge", a, b, rng)


BOUNDARY_KINDS = ("fence", "wall", "hedge")


def add_boundary(
    city: City,
    kind: str,
    a: tuple[float, float, float],
    b: tuple[float, float, float],
    rng: np.random.Generator,
) -> ob.SimObject:
    """A fence (panel, picket or railing, 1.0-1.8 m), a wall (0.6-2.0 m) or a hedge (0.9-1.8 m) from ``a``
    to ``b`` (their z: the ground's), added to the city."""
    if kind == "fence":
        mesh = ob.make_fence(
            a, b, str(rng.choice(["panel", "picket", "railing"])), float(rng.uniform(1.0, 1.8))
        )
    elif kind == "wall":
        mesh = ob.make_wall(a, b, float(rng.uniform(0.6, 2.0)))
    elif kind == "hedge":
        mesh = ob.make_hedge(a, b, float(rng.uniform(0.9, 1.8)), rng)
    else:
        raise KeyError(kind)
    cx, cy = (a[0] + b[0]) / 2, (a[1] + b[1]) / 2
    return _add(city, kind, cx, cy, min(a[2], b[2]), 0.0, mesh)


# ---------------------------------------------------------------------------------------------------------
# Poles.


def street_span(city: City, st: Street, margin: float = 5.0) -> tuple[float, float]:
    """Extent of a street along its axis, through the built-up ring, less ``margin`` at each end."""
    if st.axis == "x":
        return city.extent[0] + margin, city.extent[2] - margin
    return city.extent[1] + margin, city.extent[3] - margin


def add_pole(
    city: City,
    taken: Footprints | None,
    model: str,
    x: float,
    y: float,
    toward_road: float,
    rng: np.random.Generator,
) -> ob.SimObject:
    """Build a pole of ``model`` at (x, y), add it to the city and return it."""
    z = float(city.ground_z(x, y)[0])
    if model == "tree":
        mesh, foliage, ranks, info = ob.make_tree((x, y, z - 0.05), rng)
        obj = _add(
            city, "tree", x, y, z, info.radius + 0.25, mesh, pole=info, foliage=foliage, foliage_rank=ranks
        )
    else:
        mesh, info = ob.make_pole(model, (x, y, z - 0.05), toward_road)
        obj = _add(city, info.kind, x, y, z, info.radius + 0.25, mesh, pole=info)
    if taken is not None:
        taken.add(x, y, obj.footprint)
    return obj


def _place_street_poles(city: City, taken: Footprints, rng: np.random.Generator) -> None:
    for st in city.streets:
        lo, hi = street_span(city, st)
        for model, spacing, sides in STREET_STYLES[st.style]:
            off = min(POLE_CURB_OFFSET[model], st.sidewalk_width - 0.5)
            phase = float(rng.uniform(0, spacing))
            side_list = [(1, 0.0), (-1, 0.0)] if sides == "both" else [(1, 0.0), (-1, 0.5)]
            if sides in "+-":
                side_list = [(1 if sides == "+" else -1, 0.0)]
            for side, shift in side_list:
                for u in np.arange(lo + phase + shift * spacing, hi, spacing):
                    uj = float(u + rng.normal(0, 0.15))
                    if city.near_crossing(st, uj, 2.0):
                        continue
                    x, y = st.point(uj, side, off + float(rng.normal(0, 0.03)))
                    foot = 0.5 if model == "tree" else 0.35
                    if taken.free(x, y, foot, 0.3):
                        add_pole(city, taken, model, x, y, st.toward_road(side), rng)


def _place_intersection_poles(city: City, taken: Footprints, rng: np.random.Generator) -> None:
    along_x = [s for s in city.streets if s.axis == "x"]
    along_y = [s for s in city.streets if s.axis == "y"]
    for sx in along_y:
        for sy in along_x:
            if rng.uniform() < 0.45:
                for cx in (-1, 1):
                    for cy in (-1, 1):
                        if rng.uniform() < 0.75:
                            x = sx.coord + cx * (sx.half_width + 0.7)
                            y = sy.coord + cy * (sy.half_width + 0.7)
                            # the mast reaches over the street this corner's traffic approaches on
                            toward = sy.toward_road(cy) if rng.uniform() < 0.5 else sx.toward_road(cx)
                            if taken.free(x, y, 0.4):
                                add_pole(city, taken, "traffic_light", x, y, toward, rng)
            if rng.uniform() < 0.2:
                cx, cy = int(rng.choice([-1, 1])), int(rng.choice([-1, 1]))
                for k in range(int(rng.integers(3, 6))):
                    x = sx.coord + cx * (sx.half_width + 0.35)
                    y = sy.coord + cy * (sy.half_width + sy.sidewalk_width + 1.5 + 1.4 * k)
                    if taken.free(x, y, 0.15, 0.3):
                        add_pole(city, taken, "bollard", x, y, sx.toward_road(cx), rng)


def _place_signs(city: City, taken: Footprints, rng: np.random.Generator) -> None:
    models = ["sign_square", "sign_round", "sign_tall", "sign_wide"]
    for st in city.streets:
        cross = [cs.coord for cs in city.streets if cs.axis != st.axis]
        for side in (-1, 1):
            for c in cross:
                for approach in (-1, 1):
                    if rng.uniform() < 0.4:
                        u = c + approach * float(rng.uniform(8.0, 16.0))
                        if city.near_crossing(st, u, 1.0):
                            continue
                        x, y = st.point(u, side, 0.4)
                        if taken.free(x, y, 0.2, 0.4):
                            add_pole(city, taken, str(rng.choice(models)), x, y, st.toward_road(side), rng)
            lo, hi = street_span(city, st)
            for u in rng.uniform(lo, hi, size=int(rng.poisson((hi - lo) / 90.0))):
                if city.near_crossing(st, float(u), 1.0):
                    continue
                x, y = st.point(float(u), side, float(rng.uniform(0.35, 0.6)))
                if taken.free(x, y, 0.2, 0.4):
                    add_pole(city, taken, str(rng.choice(models)), x, y, st.toward_road(side), rng)


def _place_bus_shelters(city: City, taken: Footprints, rng: np.random.Generator) -> None:
    for st in city.streets:
        if st.sidewalk_width < 3.0:
            continue
        lo, hi = street_span(city, st)
        for side in (-1, 1):
            if rng.uniform() > 0.3:
                continue
            u = float(rng.uniform(lo + 20, hi - 20))
            if city.near_crossing(st, u, 6.0):
                continue
            x, y = st.point(u, side, st.sidewalk_width - 1.0)
            if not taken.free(x, y, 2.0, 0.2):
                continue
            add_bus_shelter(city, taken, x, y, st.toward_road(side) - np.pi / 2)
            sx, sy = st.point(u + 3.0, side, 0.4)
            if taken.free(sx, sy, 0.2, 0.3):
                add_pole(city, taken, "sign_tall", sx, sy, st.toward_road(side), rng)


def free_spot(
    city: City,
    taken: Footprints,
    rng: np.random.Generator,
    centre: tuple[float, float],
    r_min: float,
    r_max: float,
    foot: float,
    tries: int = 30,
) -> tuple[float, float] | None:
    """A free point off the road and outside buildings between r_min and r_max of ``centre``, or None."""
    for _ in range(tries):
        ang = float(rng.uniform(0, 2 * np.pi))
        rad = float(rng.uniform(r_min, r_max))
        x, y = centre[0] + rad * np.cos(ang), centre[1] + rad * np.sin(ang)
        if (
            city.zone(x, y)[0] == 0
            or city.in_building(x, y, foot + 0.2)[0]
            or city.on_property_line(x, y, foot)
        ):
            continue
        if taken.free(x, y, foot):
            return (x, y)
    return None


def add_bus_shelter(city: City, taken: Footprints | None, x: float, y: float, yaw: float) -> ob.SimObject:
    """A bus shelter centred at (x, y), its open side (local +y, ``yaw`` + 90 degrees) toward the road."""
    z = float(city.ground_z(x, y)[0])
    obj = _add(city, "bus_shelter", x, y, z, 2.0, ob.make_bus_shelter((x, y, z - 0.03), yaw))
    if taken is not None:
        taken.add(x, y, 2.0)
    return obj


def add_furniture(
    city: City,
    taken: Footprints | None,
    kind: str,
    x: float,
    y: float,
    yaw: float,
    rng: np.random.Generator,
    attached_to: int | None = None,
) -> ob.SimObject:
    z = float(city.ground_z(x, y)[0])
    mesh = ob.make_furniture(kind, (x, y, z - 0.03), yaw, rng)
    foot = ob.FURNITURE_FOOTPRINT[kind]
    obj = _add(city, kind, x, y, z, foot, mesh, attached_to=attached_to)
    if taken is not None:
        taken.add(x, y, foot)
    return obj


def _place_furniture(city: City, taken: Footprints, rng: np.random.Generator) -> None:
    kinds = list(ob.FURNITURE_KINDS)
    for pole in list(city.poles()):
        if pole.pole is None or pole.pole.kind == "bollard":
            continue
        n = int(rng.uniform() < city.config.furniture_near_pole_p) + int(rng.uniform() < 0.15)
        for _ in range(n):
            kind = str(rng.choice(kinds))
            foot = ob.FURNITURE_FOOTPRINT[kind]
            spot = free_spot(city, taken, rng, pole.xy, 0.5 + foot, 2.7, foot)
            if spot is not None:
                add_furniture(city, taken, kind, *spot, float(rng.choice([0.0, np.pi / 2])), rng, pole.uid)
    for st in city.streets:
        lo, hi = street_span(city, st)
        for side in (-1, 1):
            n = int(rng.poisson((hi - lo) / city.config.furniture_every_m))
            for u in rng.uniform(lo, hi, size=n):
                kind = str(rng.choice(kinds))
                foot = ob.FURNITURE_FOOTPRINT[kind]
                off = float(rng.uniform(0.3 + foot, max(0.4 + foot, st.sidewalk_width - foot)))
                x, y = st.point(float(u), side, off)
                if city.zone(x, y)[0] == 1 and taken.free(x, y, foot):
                    add_furniture(city, taken, kind, x, y, st.yaw, rng)
