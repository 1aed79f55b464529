"""The things that stand in the simulated city: one builder per kind, each from a few shared models.

Poles are drawn from few models (two streetlights, a utility pole, four sign plates, a traffic-light pole, a
bollard) so that poles look alike, as on real streets; their surroundings are what tells them apart.
Every builder takes the base point (x, y, z) and the bearing ``toward_road`` (radians, world frame) that
arms and sign plates face.

Vehicles and people (the nuisance of a session) are built in their own frame as a ``Movable`` and placed by
the session: several car shapes, vans, pickups, box trucks, buses, trailers, bicycles and motorcycles; people
walking, standing or sitting, children, with bags, backpacks or a stroller; riders on bicycles and
motorcycles. Their labels follow SemanticKITTI's definitions: a van with a continuous body is a car, a pickup
or a truck with a cab apart from its body is a truck, trailers and caravans are other-vehicle, and a rider
is a bicyclist or motorcyclist on a bicycle or motorcycle labelled as such.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
import numpy.typing as npt

from poleimage.sim.geometry import Mesh, beam, box, concat, cylinder, ellipsoid

# SemanticKITTI class ids, so that simulated labels read like the real ones.
ROAD, PARKING, SIDEWALK, OTHER_GROUND, BUILDING, FENCE, OTHER_STRUCTURE = 40, 44, 48, 49, 50, 51, 52
VEGETATION, TRUNK, TERRAIN, POLE, TRAFFIC_SIGN, OTHER_OBJECT = 70, 71, 72, 80, 81, 99
CAR, BICYCLE, BUS, MOTORCYCLE, TRUCK, OTHER_VEHICLE = 10, 11, 13, 15, 18, 20
PERSON, BICYCLIST, MOTORCYCLIST = 30, 31, 32
VEHICLE_LABELS = (CAR, BICYCLE, BUS, MOTORCYCLE, TRUCK, OTHER_VEHICLE)
PERSON_LABELS = (PERSON, BICYCLIST, MOTORCYCLIST)

SHAFT_LABELS = (POLE, TRUNK)  # the labels of a pole's own shaft (not its sign plate, lamp or canopy)
# a flag on a triangle's label: glass (a car's windows), which the sensor often sees through; it never
# reaches a scan's labels (the sensor strips it)
GLASS = 0x4000


def semantic(labels: npt.NDArray[np.uint16]) -> npt.NDArray[np.uint16]:
    """The SemanticKITTI classes of triangle labels, without the GLASS flag."""
    out: npt.NDArray[np.uint16] = labels & np.uint16(0xFFFF ^ GLASS)
    return out


@dataclass(frozen=True)
class PoleInfo:
    """Ground truth of a pole's shape: its kind, its model, shaft radius and height (metres). Where it
    stands is its object's (x, y, z)."""

    kind: str
    model: str
    radius: float
    height: float


@dataclass
class SimObject:
    """One object of the world. ``uid`` is its instance id in the label files and, for a pole, its pole id."""

    uid: int
    kind: str
    x: float
    y: float
    z: float
    footprint: float
    mesh: Mesh
    pole: PoleInfo | None = None
    foliage: Mesh | None = None
    foliage_rank: npt.NDArray[np.float32] | None = None
    attached_to: int | None = None  # the pole this piece of furniture was placed beside

    @property
    def xy(self) -> tuple[float, float]:
        return (self.x, self.y)

    def volume(self) -> float:
        """Volume of the object in m^3: its solid parts plus its foliage in full leaf."""
        return self.mesh.volume() + (0.0 if self.foliage is None else self.foliage.volume())

    def moved_to(self, x: float, y: float, z: float, uid: int | None = None) -> SimObject:
        """A copy of the object translated so that its base stands at (x, y, z)."""
        d = np.array([x - self.x, y - self.y, z - self.z])
        return SimObject(
            uid=self.uid if uid is None else uid,
            kind=self.kind,
            x=x,
            y=y,
            z=z,
            footprint=self.footprint,
            mesh=self.mesh.translated(d),
            pole=self.pole,
            foliage=None if self.foliage is None else self.foliage.translated(d),
            foliage_rank=self.foliage_rank,
            attached_to=self.attached_to,
        )


def _dir(yaw: float) -> npt.NDArray[np.float64]:
    return np.array([np.cos(yaw), np.sin(yaw), 0.0])


# ---------------------------------------------------------------------------------------------------------
# Poles: the shared models.

POLE_MODELS: dict[str, tuple[str, float, float]] = {
    # model: (kind, shaft radius at the base, shaft height)
    "streetlight_a": ("streetlight", 0.12, 8.0),
    "streetlight_b": ("streetlight", 0.09, 5.5),
    "utility": ("utility", 0.15, 10.5),
    "sign_square": ("sign", 0.035, 2.6),
    "sign_round": ("sign", 0.035, 2.4),
    "sign_tall": ("sign", 0.04, 2.9),
    "sign_wide": ("sign", 0.04, 2.5),
    "traffic_light": ("traffic_light", 0.13, 5.8),
    "bollard": ("bollard", 0.10, 0.9),
}


def make_pole(model: str, base: npt.ArrayLike, toward_road: float) -> tuple[Mesh, PoleInfo]:
    """Build one of the shared pole models at ``base``. Returns the mesh and the pole's ground truth."""
    kind, r, h = POLE_MODELS[model]
    b = np.asarray(base, dtype=np.float64)
    d = _dir(toward_road)
    side = _dir(toward_road + np.pi / 2)
    parts: list[Mesh] = []
    if model == "streetlight_a":
        parts.append(box((0.34, 0.34, 0.45), b - [0, 0, 0.05], POLE, yaw=toward_road))
        parts.append(cylinder(r, h, b, POLE, top_radius=0.07))
        top = b + [0, 0, h - 0.4]
        tip = top + 1.9 * d + [0, 0, 0.35]
        parts.append(beam(top, tip, 0.07, POLE))
        parts.append(box((0.65, 0.3, 0.16), tip - [0, 0, 0.16], POLE, yaw=toward_road))
    elif model == "streetlight_b":
        parts.append(cylinder(r, h, b, POLE, top_radius=0.07))
        parts.append(cylinder(0.24, 0.65, b + [0, 0, h], POLE, top_radius=0.14, resolution=8))
    elif model == "utility":
        parts.append(cylinder(r, h, b, POLE, top_radius=0.12))
        arm_z = b + [0, 0, h - 0.8]
        parts.append(beam(arm_z - 1.2 * side, arm_z + 1.2 * side, 0.1, POLE))
        for k in (-1.0, -0.4, 0.4, 1.0):
            parts.append(cylinder(0.05, 0.25, arm_z + k * side + [0, 0, 0.05], POLE, resolution=6))
        parts.append(beam(b + [0, 0, 2.6] - 0.05 * d, b + [0, 0, 3.2] - 0.05 * d, 0.05, POLE))
    elif model.startswith("sign_"):
        parts.append(cylinder(r, h, b, POLE, resolution=8))
        plate = {
            "sign_square": (0.62, 0.62),
            "sign_round": (0.66, 0.66),
            "sign_tall": (0.55, 0.85),
            "sign_wide": (0.95, 0.45),
        }[model]
        centre = b + [0, 0, h - plate[1] / 2 - 0.05] + 0.06 * side
        # The plate faces the traffic: its normal runs along the street, i.e. perpendicular to toward_road.
        parts.append(
            box((plate[0], 0.03, plate[1]), centre - [0, 0, plate[1] / 2], TRAFFIC_SIGN, yaw=toward_road)
        )
        if model == "sign_round":
            parts.append(box((0.45, 0.03, 0.45), centre - [0, 0, 0.9], TRAFFIC_SIGN, yaw=toward_road))
    elif model == "traffic_light":
        parts.append(cylinder(r, h, b, POLE, top_radius=0.10))
        arm0 = b + [0, 0, h - 0.5]
        arm1 = arm0 + 4.6 * d + [0, 0, 0.3]
        parts.append(beam(arm0, arm1, 0.12, POLE))
        for t in (0.55, 0.95):
            at = arm0 + t * (arm1 - arm0) - [0, 0, 1.05]
            parts.append(box((0.32, 0.3, 1.0), at, TRAFFIC_SIGN, yaw=toward_road))
        parts.append(box((0.3, 0.25, 0.5), b + [0, 0, 2.3] - 0.2 * d, TRAFFIC_SIGN, yaw=toward_road))
    elif model == "bollard":
        parts.append(cylinder(r, h, b, POLE, resolution=10))
    else:  # pragma: no cover - POLE_MODELS lookup above already failed
        raise KeyError(model)
    return concat(parts), PoleInfo(kind=kind, model=model, radius=r, height=h)


def make_tree(
    base: npt.ArrayLike, rng: np.random.Generator
) -> tuple[Mesh, Mesh, npt.NDArray[np.float32], PoleInfo]:
    """A street tree: trunk (label trunk), branches, and a canopy of leaf clusters (label vegetation).

    Each canopy triangle gets a rank in [0, 1): a session with foliage density f keeps the clusters whose
    rank is below f, so that seasons thin the same canopy rather than draw a new one.
    """
    b = np.asarray(base, dtype=np.float64)
    r = float(rng.uniform(0.11, 0.28))
    crown_base = float(rng.uniform(2.2, 3.4))
    trunk_h = crown_base + float(rng.uniform(0.8, 1.6))
    canopy_r = float(rng.uniform(1.6, 3.0))
    parts = [cylinder(r, trunk_h, b, TRUNK, top_radius=0.65 * r, resolution=10)]
    top = b + [0, 0, trunk_h]
    for k in range(int(rng.integers(3, 6))):
        ang = 2 * np.pi * k / 5 + rng.uniform(-0.4, 0.4)
        tip = top + [0.8 * canopy_r * np.cos(ang), 0.8 * canopy_r * np.sin(ang), rng.uniform(0.3, 1.2)]
        parts.append(beam(top - [0, 0, 0.5], tip, 0.6 * r, TRUNK))
    centre = top + [0, 0, 0.4 * canopy_r]
    n = int(rng.integers(45, 90))
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    rad = canopy_r * rng.uniform(0.35, 1.0, size=(n, 1)) ** (1 / 3)
    pts = centre + u * rad * np.array([1.0, 1.0, 0.75])
    clusters = [ellipsoid(tuple(rng.uniform(0.25, 0.5, 3)), p, VEGETATION) for p in pts]
    foliage = concat(clusters)
    ranks = np.repeat(rng.uniform(0, 1, n).astype(np.float32), [c.n_triangles for c in clusters])
    info = PoleInfo(kind="tree", model="tree", radius=r, height=trunk_h)
    return concat(parts), foliage, ranks, info


# ---------------------------------------------------------------------------------------------------------
# Street furniture and other static objects.

FURNITURE_KINDS = ("bench", "bin", "hydrant", "bike_rack", "cabinet", "planter", "mailbox")
FURNITURE_FOOTPRINT = {
    "bench": 1.0,
    "bin": 0.35,
    "hydrant": 0.25,
    "bike_rack": 1.5,
    "cabinet": 0.55,
    "planter": 0.75,
    "mailbox": 0.35,
}


def make_furniture(kind: str, base: npt.ArrayLike, yaw: float, rng: np.random.Generator) -> Mesh:
    """A piece of street furniture standing at ``base``, turned by ``yaw`` (its length along yaw)."""
    b = np.asarray(base, dtype=np.float64)
    d = _dir(yaw)
    n = _dir(yaw + np.pi / 2)
    if kind == "bench":
        parts = [
            box((1.8, 0.45, 0.06), b + [0, 0, 0.42], OTHER_OBJECT, yaw),
            box((1.8, 0.05, 0.45), b + [0, 0, 0.5] - 0.22 * n, OTHER_OBJECT, yaw),
            box((0.06, 0.45, 0.42), b - 0.8 * d, OTHER_OBJECT, yaw),
            box((0.06, 0.45, 0.42), b + 0.8 * d, OTHER_OBJECT, yaw),
        ]
        return concat(parts)
    if kind == "bin":
        if rng.uniform() < 0.5:
            return cylinder(0.28, 0.95, b, OTHER_OBJECT, resolution=10)
        return box((0.55, 0.55, 1.05), b, OTHER_OBJECT, yaw)
    if kind == "hydrant":
        return concat(
            [
                cylinder(0.12, 0.62, b, OTHER_OBJECT, resolution=8),
                ellipsoid((0.14, 0.14, 0.12), b + [0, 0, 0.62], OTHER_OBJECT),
                box((0.36, 0.09, 0.09), b + [0, 0, 0.38], OTHER_OBJECT, yaw),
            ]
        )
    if kind == "bike_rack":
        parts = []
        for k in range(4):
            c = b + (k - 1.5) * 0.8 * d
            a0, a1 = c - 0.3 * n, c + 0.3 * n
            parts += [
                beam(a0, a0 + [0, 0, 0.8], 0.05, OTHER_OBJECT),
                beam(a1, a1 + [0, 0, 0.8], 0.05, OTHER_OBJECT),
                beam(a0 + [0, 0, 0.8], a1 + [0, 0, 0.8], 0.05, OTHER_OBJECT),
            ]
        return concat(parts)
    if kind == "cabinet":
        return box((0.9, 0.45, 1.3), b, OTHER_STRUCTURE, yaw)
    if kind == "planter":
        return concat(
            [
                box((1.0, 1.0, 0.6), b, OTHER_OBJECT, yaw),
                ellipsoid((0.45, 0.45, 0.5), b + [0, 0, 0.95], VEGETATION, resolution=1),
            ]
        )
    if kind == "mailbox":
        return box((0.5, 0.45, 1.15), b, OTHER_OBJECT, yaw)
    raise KeyError(kind)


def make_bus_shelter(base: npt.ArrayLike, yaw: float) -> Mesh:
    """A bus shelter 3.6 m long: roof, a back wall and two side panels (no free-standing posts)."""
    b = np.asarray(base, dtype=np.float64)
    d = _dir(yaw)
    n = _dir(yaw + np.pi / 2)  # from the back wall toward the road
    return concat(
        [
            box((3.6, 1.7, 0.12), b + [0, 0, 2.45] + 0.1 * n, OTHER_STRUCTURE, yaw),
            box((3.6, 0.05, 2.2), b + [0, 0, 0.25] - 0.7 * n, OTHER_STRUCTURE, yaw),
            box((0.05, 1.4, 2.2), b + [0, 0, 0.25] - 1.78 * d, OTHER_STRUCTURE, yaw),
            box((0.05, 1.4, 2.2), b + [0, 0, 0.25] + 1.78 * d, OTHER_STRUCTURE, yaw),
            box((2.4, 0.4, 0.05), b + [0, 0, 0.45] - 0.45 * n, OTHER_OBJECT, yaw),
        ]
    )


def _segment(
    p0: npt.ArrayLike, p1: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float, float]:
    """Ends of a ground segment as arrays, with its horizontal length and bearing."""
    a = np.asarray(p0, dtype=np.float64)
    c = np.asarray(p1, dtype=np.float64)
    return a, c, float(np.linalg.norm((c - a)[:2])), float(np.arctan2(c[1] - a[1], c[0] - a[0]))


def make_fence(p0: npt.ArrayLike, p1: npt.ArrayLike, style: str, height: float) -> Mesh:
    """A boundary along the segment p0-p1: ``panel`` (solid), ``picket`` or ``railing`` (posts and rails)."""
    a, c, length, yaw = _segment(p0, p1)
    mid = (a + c) / 2
    if style == "panel":
        return box((length, 0.05, height), mid, FENCE, yaw)
    parts: list[Mesh] = []
    if style == "picket":
        for t in np.arange(0.06, length, 0.14):
            p = a + (c - a) * (t / length)
            parts.append(box((0.06, 0.03, height), p, FENCE, yaw))
        parts.append(box((length, 0.04, 0.08), mid + [0, 0, height * 0.75], FENCE, yaw))
        return concat(parts)
    for t in np.arange(0.0, length + 1e-6, 2.0):
        p = a + (c - a) * (t / length)
        parts.append(box((0.06, 0.06, height), p, FENCE, yaw))
    for hz in (0.35 * height, 0.95 * height):
        parts.append(box((length, 0.04, 0.05), mid + [0, 0, hz], FENCE, yaw))
    return concat(parts)


def make_wall(p0: npt.ArrayLike, p1: npt.ArrayLike, height: float) -> Mesh:
    a, c, length, yaw = _segment(p0, p1)
    return box((length, 0.25, height), (a + c) / 2, OTHER_STRUCTURE, yaw)


def make_hedge(p0: npt.ArrayLike, p1: npt.ArrayLike, height: float, rng: np.random.Generator) -> Mesh:
    """A hedge: overlapping foliage clumps along p0-p1, porous like the real thing."""
    a, c, length, _ = _segment(p0, p1)
    parts = []
    for t in np.arange(0.3, length, 0.55):
        p = a + (c - a) * (t / length)
        for zf in (0.35, 0.75):
            rad = (rng.uniform(0.35, 0.5), rng.uniform(0.3, 0.45), height * rng.uniform(0.25, 0.35))
            parts.append(ellipsoid(rad, p + [0, 0, height * zf], VEGETATION))
    return concat(parts)


# ---------------------------------------------------------------------------------------------------------
# Nuisance: vehicles and people, different every session. Each is built in its own frame: x forward, y to
# its left, z up, the ground at z = 0; a session turns it by its heading and sets it down.


@dataclass(frozen=True)
class Movable:
    """A vehicle, person or rider in its own frame (metres): x forward, y left, z up from the ground.

    ``kind`` names the model (``sedan``, ``bus``, ``cyclist``, ...). The origin is the point that is set down
    on the world: the middle of a vehicle's footprint, the point between a person's feet or under a seated
    person's hips.
    """

    kind: str
    mesh: Mesh

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """The footprint rectangle in the own frame: (x_min, x_max, y_min, y_max), metres."""
        lo = self.mesh.vertices.min(axis=0)
        hi = self.mesh.vertices.max(axis=0)
        return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))

    @property
    def length(self) -> float:
        x0, x1, _, _ = self.extent
        return x1 - x0

    @property
    def width(self) -> float:
        _, _, y0, y1 = self.extent
        return y1 - y0

    @property
    def height(self) -> float:
        return float(self.mesh.vertices[:, 2].max())

    @property
    def reach(self) -> float:
        """Horizontal distance from the origin to the farthest corner of the footprint, metres."""
        x0, x1, y0, y1 = self.extent
        return float(np.hypot(max(-x0, x1), max(-y0, y1)))

    def corners(self, x: float, y: float, yaw: float, pad: float = 0.0) -> npt.NDArray[np.float64]:
        """The footprint rectangle, grown by ``pad`` metres on every side, in the world with the origin at
        (x, y) and heading ``yaw``: (4, 2), counter-clockwise."""
        x0, x1, y0, y1 = self.extent
        x0, x1, y0, y1 = x0 - pad, x1 + pad, y0 - pad, y1 + pad
        local = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        c, s = np.cos(yaw), np.sin(yaw)
        return np.asarray(local @ np.array([[c, s], [-s, c]]) + [x, y], dtype=np.float64)

    def placed(self, base: npt.ArrayLike, yaw: float) -> Mesh:
        """The mesh in the world: the origin at ``base`` (x, y, z), heading ``yaw`` (radians)."""
        return _to_world(self.mesh, np.asarray(base, dtype=np.float64), yaw)


def _to_world(mesh: Mesh, base: npt.NDArray[np.float64], yaw: float) -> Mesh:
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Mesh(mesh.vertices @ rot.T + base, mesh.triangles, mesh.labels)


@cache
def _unit_box() -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int32]]:
    m = box((1.0, 1.0, 1.0), (0.0, 0.0, 0.0), 0)
    return m.vertices, m.triangles


def _block(
    x_bottom: tuple[float, float],
    x_top: tuple[float, float],
    w_bottom: float,
    w_top: float,
    z0: float,
    z1: float,
    label: int,
) -> Mesh:
    """A box whose top face is shorter and narrower than its base: a hood, a cabin, a chamfered roof.

    x_bottom, x_top: (rear, front) of the bottom and the top face; w_*: their widths, centred on y = 0.
    """
    verts, tris = _unit_box()
    v = verts.copy()
    top = v[:, 2] > 0.5
    rear = np.where(top, x_top[0], x_bottom[0])
    front = np.where(top, x_top[1], x_bottom[1])
    v[:, 0] = rear + (v[:, 0] + 0.5) * (front - rear)
    v[:, 1] *= np.where(top, w_top, w_bottom)
    v[:, 2] = z0 + v[:, 2] * (z1 - z0)
    return Mesh(v, tris, np.full(tris.shape[0], label, np.uint16))


@cache
def _unit_wheel(resolution: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int32]]:
    """A cylinder of radius 1 and width 1 with its axis along y, centred on the origin."""
    m = cylinder(1.0, 1.0, (0.0, 0.0, 0.0), 0, resolution=resolution)
    v = m.vertices  # axis along z, z in [0, 1]; turned a quarter about x: (a, b, c) -> (a, -c, b)
    out = np.stack([v[:, 0], 0.5 - v[:, 2], v[:, 1]], axis=1)
    out.setflags(write=False)
    return out, m.triangles


def _wheel(x: float, y: float, radius: float, width: float, label: int, resolution: int = 8) -> Mesh:
    """A wheel on the ground: a cylinder whose axis runs along y, centred at (x, y, radius)."""
    verts, tris = _unit_wheel(resolution)
    v = verts * [radius, width, radius] + [x, y, radius]
    return Mesh(v, tris, np.full(tris.shape[0], label, np.uint16))


def _ring(x: float, y: float, radius: float, thickness: float, label: int, n: int = 8) -> Mesh:
    """A spoked wheel as the LiDAR sees it: its tyre, a ring of ``n`` beams in the x-z plane."""
    ang = 2 * np.pi * np.arange(n + 1) / n
    pts = np.stack([x + radius * np.cos(ang), np.full(n + 1, y), radius + radius * np.sin(ang)], axis=1)
    return concat([_rod(pts[k], pts[k + 1], thickness, label) for k in range(n)])


def _pitched(mesh: Mesh, angle: float, at: npt.ArrayLike) -> Mesh:
    """``mesh`` tilted forward by ``angle`` (radians, about y: +z leans toward +x), then moved to ``at``."""
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return Mesh(mesh.vertices @ rot.T + np.asarray(at, dtype=np.float64), mesh.triangles, mesh.labels)


def _knee(
    hip: npt.NDArray[np.float64],
    foot: npt.NDArray[np.float64],
    thigh: float,
    shin: float,
    bend: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Two-bone reach: the knee between ``hip`` and ``foot``, bent toward ``bend``, and the foot (pulled in
    to the leg's reach when it is too far)."""
    d = foot - hip
    dist = float(np.linalg.norm(d))
    span = thigh + shin - 1e-3
    if dist > span:
        foot = hip + d * (span / dist)
        d, dist = foot - hip, span
    u = d / dist
    cos_a = np.clip((thigh**2 + dist**2 - shin**2) / (2 * thigh * dist), -1.0, 1.0)
    side = bend - np.dot(bend, u) * u
    side /= np.linalg.norm(side)
    knee = hip + thigh * (cos_a * u + np.sqrt(1.0 - cos_a**2) * side)
    return knee, foot


@cache
def _ico_extent() -> float:
    return float(ellipsoid((1.0, 1.0, 1.0), (0.0, 0.0, 0.0), 0).vertices.max())


def _ico(radii: tuple[float, float, float], at: npt.ArrayLike, label: int) -> Mesh:
    """An icosahedron whose bounding box reaches exactly ``radii`` from ``at`` (``geometry.ellipsoid``'s
    unit icosahedron reaches farther than 1 along each axis)."""
    k = _ico_extent()
    return ellipsoid((radii[0] / k, radii[1] / k, radii[2] / k), at, label)


def _rod(p0: npt.ArrayLike, p1: npt.ArrayLike, thickness: float, label: int) -> Mesh:
    """A square rod from p0 to p1, as ``geometry.beam`` builds it, with its frame worked out by hand: a
    session's people and bicycles take thousands of them."""
    a = np.asarray(p0, dtype=np.float64)
    d = np.asarray(p1, dtype=np.float64) - a
    length = float(np.sqrt(d @ d))
    z = d / length
    # x = ref cross z with ref the x axis, or the y axis where z runs close to x
    x = np.array([0.0, -z[2], z[1]]) if abs(z[0]) < 0.9 else np.array([z[2], 0.0, -z[0]])
    x /= np.sqrt(x @ x)
    y = np.array([z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]])
    verts, tris = _unit_box()
    v = (verts * [thickness, thickness, length]) @ np.stack([x, y, z]) + a
    return Mesh(v, tris, np.full(tris.shape[0], label, np.uint16))


# ---- vehicles --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CarShape:
    """The proportions of a passenger-car model; (low, high) ranges are drawn per car. Metres unless said."""

    length: tuple[float, float]
    width: tuple[float, float]
    height: tuple[float, float]
    clearance: float
    wheel_radius: tuple[float, float]
    belt: float  # the beltline (the bottom of the windows), a share of the height
    cabin: tuple[float, float]  # the cabin's base: (rear, front), shares of the length from the middle
    roof: tuple[float, float]  # the roof: (rear, front), shares of the length
    nose: float  # how far back the hood's front edge is rounded
    tail: float  # the same at the rear


# fmt: off
CAR_SHAPES: dict[str, CarShape] = {
    "sedan": CarShape((4.3, 4.9), (1.72, 1.85), (1.38, 1.50), 0.15, (0.30, 0.33), 0.63,
                      (-0.31, 0.20), (-0.18, 0.04), 0.30, 0.18),
    "hatchback": CarShape((3.7, 4.2), (1.66, 1.80), (1.42, 1.55), 0.15, (0.29, 0.32), 0.62,
                          (-0.47, 0.17), (-0.44, 0.00), 0.28, 0.06),
    "estate": CarShape((4.5, 4.95), (1.78, 1.86), (1.44, 1.52), 0.15, (0.31, 0.33), 0.62,
                       (-0.47, 0.19), (-0.45, 0.03), 0.30, 0.06),
    "suv": CarShape((4.3, 4.9), (1.82, 1.95), (1.65, 1.80), 0.22, (0.35, 0.38), 0.62,
                    (-0.46, 0.20), (-0.44, 0.06), 0.38, 0.10),
}
# fmt: on
VEHICLE_KINDS: dict[str, int] = {
    "sedan": CAR,
    "hatchback": CAR,
    "estate": CAR,
    "suv": CAR,
    "van": CAR,  # one continuous body: a car in SemanticKITTI
    "pickup": TRUCK,
    "box_truck": TRUCK,
    "bus": BUS,
    "caravan": OTHER_VEHICLE,
    "trailer": OTHER_VEHICLE,
    "bicycle": BICYCLE,
    "motorcycle": MOTORCYCLE,
}
RIDER_KINDS: dict[str, tuple[int, int]] = {
    "cyclist": (BICYCLIST, BICYCLE),
    "motorcyclist": (MOTORCYCLIST, MOTORCYCLE),
}


def _u(rng: np.random.Generator, lohi: tuple[float, float]) -> float:
    return float(rng.uniform(lohi[0], lohi[1]))


def _wheels(
    axles: list[float], half_track: float, radius: float, width: float, label: int, resolution: int = 8
) -> list[Mesh]:
    return [_wheel(x, sy * half_track, radius, width, label, resolution) for x in axles for sy in (-1.0, 1.0)]


def _car(kind: str, rng: np.random.Generator) -> list[Mesh]:
    """A passenger car: lower body, hood and trunk tapered at the ends, a cabin narrowing to its roof."""
    shape = CAR_SHAPES[kind]
    length, width, height = _u(rng, shape.length), _u(rng, shape.width), _u(rng, shape.height)
    clear, radius, belt = shape.clearance, _u(rng, shape.wheel_radius), shape.belt * height
    nose, tail, cab, roof = shape.nose, shape.tail, shape.cabin, shape.roof
    hl = length / 2
    mid = clear + 0.45 * (belt - clear)  # the top of the bumpers
    cabin = _block(
        (cab[0] * length, cab[1] * length),
        (roof[0] * length, roof[1] * length),
        width - 0.1,
        width - 0.4,
        belt,
        height,
        CAR,
    )
    # its sides, front and back are the windows and windscreens; the roof is not
    z = cabin.vertices[cabin.triangles, 2]
    cabin.labels[z.max(axis=1) > z.min(axis=1)] |= GLASS
    parts = [
        _block((-hl + 0.2, hl - 0.25), (-hl, hl), width - 0.12, width, clear, mid, CAR),
        _block((-hl, hl), (-hl + tail, hl - nose), width, width - 0.08, mid, belt, CAR),
        cabin,
    ]
    axles = [hl - 0.2 * length, -hl + 0.19 * length]
    return parts + _wheels(axles, width / 2 - 0.13, radius, 0.2, CAR)


def _van(rng: np.random.Generator) -> list[Mesh]:
    length, width = float(rng.uniform(4.8, 5.6)), float(rng.uniform(1.95, 2.05))
    height, radius = float(rng.uniform(1.95, 2.5)), float(rng.uniform(0.33, 0.36))
    hood = float(rng.uniform(0.7, 1.1))  # the raked windscreen and short bonnet
    hl = length / 2
    parts = [
        _block((-hl + 0.15, hl - 0.25), (-hl, hl), width - 0.1, width, 0.2, 0.75, CAR),
        _block((-hl, hl), (-hl + 0.05, hl - hood), width, width - 0.12, 0.75, height, CAR),
    ]
    return parts + _wheels([hl - 0.85, -hl + 1.0], width / 2 - 0.14, radius, 0.22, CAR)


def _pickup(rng: np.random.Generator) -> list[Mesh]:
    length, width = float(rng.uniform(5.2, 5.8)), float(rng.uniform(1.88, 2.0))
    height, radius = float(rng.uniform(1.8, 1.95)), float(rng.uniform(0.38, 0.4))
    hl = length / 2
    cab_rear = -hl + float(rng.uniform(1.6, 2.0))  # the bed lies behind it
    parts = [
        _block((cab_rear, hl - 0.2), (cab_rear, hl), width - 0.1, width, 0.3, 1.05, TRUCK),
        _block(
            (cab_rear, cab_rear + 2.2),
            (cab_rear + 0.05, cab_rear + 1.5),
            width - 0.1,
            width - 0.3,
            1.05,
            height,
            TRUCK,
        ),
        _block((-hl, cab_rear - 0.05), (-hl, cab_rear - 0.05), width, width, 0.45, 0.85, TRUCK),
    ]
    bed = cab_rear - 0.05 + hl
    for sy in (-1.0, 1.0):
        parts.append(box((bed, 0.06, 0.42), (-hl + bed / 2, sy * (width / 2 - 0.03), 0.85), TRUCK))
    parts.append(box((0.06, width, 0.42), (-hl + 0.03, 0.0, 0.85), TRUCK))  # the tailgate
    return parts + _wheels([hl - 0.95, -hl + 1.15], width / 2 - 0.15, radius, 0.26, TRUCK)


def _box_truck(rng: np.random.Generator) -> list[Mesh]:
    length, width = float(rng.uniform(6.5, 8.5)), float(rng.uniform(2.3, 2.5))
    box_h, cab_h = float(rng.uniform(3.0, 3.6)), float(rng.uniform(2.5, 2.9))
    cab_l, radius = float(rng.uniform(1.9, 2.2)), float(rng.uniform(0.45, 0.5))
    hl = length / 2
    parts = [
        _block((hl - cab_l, hl), (hl - cab_l, hl - 0.35), width, width - 0.1, 0.45, cab_h, TRUCK),
        _block((-hl, hl - cab_l - 0.15), (-hl, hl - cab_l - 0.15), width, width, 1.0, box_h, TRUCK),
        _block((-hl + 0.8, hl - cab_l), (-hl + 0.8, hl - cab_l), 1.0, 1.0, 0.55, 1.0, TRUCK),
    ]
    rear = [-hl + 0.3 * length] if length < 7.5 else [-hl + 0.3 * length - 0.65, -hl + 0.3 * length + 0.65]
    track = width / 2 - 0.3
    parts += _wheels([hl - 0.55 * cab_l], track, radius, 0.3, TRUCK, resolution=10)
    parts += _wheels(rear, track - 0.1, radius, 0.5, TRUCK, resolution=10)  # twin tyres
    return parts


def _bus(rng: np.random.Generator) -> list[Mesh]:
    length, width = float(rng.uniform(11.8, 12.2)), float(rng.uniform(2.5, 2.55))
    height = float(rng.uniform(2.95, 3.2))
    hl = length / 2
    roof_unit = float(rng.uniform(2.5, 3.5))
    parts = [
        _block((-hl + 0.25, hl - 0.2), (-hl, hl), width - 0.06, width, 0.3, 1.0, BUS),
        _block((-hl, hl), (-hl + 0.12, hl - 0.18), width, width - 0.18, 1.0, height, BUS),
        box((roof_unit, 1.6, 0.3), (float(rng.uniform(-0.25, 0.25)) * length, 0.0, height - 0.02), BUS),
    ]
    parts += _wheels([hl - 2.7], width / 2 - 0.3, 0.5, 0.32, BUS, resolution=10)
    parts += _wheels([-hl + 3.3], width / 2 - 0.4, 0.5, 0.55, BUS, resolution=10)
    return parts


def _trailer(kind: str, rng: np.random.Generator) -> list[Mesh]:
    """A caravan (a closed body) or a utility trailer (an open bed), each on one axle with a drawbar."""
    if kind == "caravan":
        body_l, width = float(rng.uniform(4.5, 7.0)), float(rng.uniform(2.1, 2.3))
        height, radius = float(rng.uniform(2.4, 2.7)), 0.32
        hb = body_l / 2
        parts = [_block((-hb, hb), (-hb + 0.15, hb - 0.35), width, width - 0.15, 0.35, height, OTHER_VEHICLE)]
    else:
        body_l, width, radius = float(rng.uniform(2.0, 3.2)), float(rng.uniform(1.4, 1.8)), 0.28
        hb = body_l / 2
        wall = float(rng.uniform(0.3, 0.5))
        parts = [box((body_l, width, 0.15), (0.0, 0.0, 0.45), OTHER_VEHICLE)]
        for sy in (-1.0, 1.0):
            parts.append(box((body_l, 0.05, wall), (0.0, sy * (width / 2 - 0.025), 0.6), OTHER_VEHICLE))
        for sx in (-1.0, 1.0):
            parts.append(box((0.05, width, wall), (sx * (hb - 0.025), 0.0, 0.6), OTHER_VEHICLE))
    hitch = np.array([hb + 1.3, 0.0, 0.45])
    for sy in (-1.0, 1.0):
        parts.append(_rod((hb - 0.1, sy * 0.5, 0.45), hitch, 0.08, OTHER_VEHICLE))
    return parts + _wheels([0.0], width / 2 - 0.15, radius, 0.2, OTHER_VEHICLE)


def _bicycle(
    rng: np.random.Generator,
) -> tuple[list[Mesh], dict[str, npt.NDArray[np.float64]]]:
    """A bicycle: spoked wheels, a diamond frame, handlebar and saddle (label bicycle). Also returns where
    a rider's hips, hands and feet go: ``saddle``, ``grip`` (the left one), ``crank`` (the bottom bracket)."""
    r, wb = float(rng.uniform(0.3, 0.35)), float(rng.uniform(0.98, 1.1))
    t = 0.035
    rear, front = np.array([-wb / 2, 0.0, r]), np.array([wb / 2, 0.0, r])
    bb = np.array([-wb / 2 + 0.42, 0.0, 0.28])
    seat = bb + [-0.17, 0.0, float(rng.uniform(0.48, 0.56))]
    head_lo, head_hi = np.array([wb / 2 - 0.16, 0.0, 0.62]), np.array([wb / 2 - 0.2, 0.0, 0.82])
    bar = np.array([wb / 2 - 0.26, 0.0, float(rng.uniform(0.95, 1.05))])
    half_bar = float(rng.uniform(0.27, 0.32))
    saddle = seat + [-0.03, 0.0, 0.12]
    parts = [
        _ring(-wb / 2, 0.0, r, 0.04, BICYCLE),
        _ring(wb / 2, 0.0, r, 0.04, BICYCLE),
        _rod(rear, bb, t, BICYCLE),
        _rod(bb, seat, t, BICYCLE),
        _rod(rear, seat, t, BICYCLE),
        _rod(bb, head_lo, t, BICYCLE),
        _rod(seat, head_hi, t, BICYCLE),
        _rod(front, head_hi, t, BICYCLE),  # fork and head tube in one
        _rod(head_hi, bar, t, BICYCLE),
        _rod(bar - [0.0, half_bar, 0.0], bar + [0.0, half_bar, 0.0], 0.03, BICYCLE),
        _rod(seat, saddle, t, BICYCLE),
        box((0.26, 0.14, 0.06), saddle, BICYCLE),
    ]
    return parts, {
        "saddle": saddle + [0.0, 0.0, 0.06],
        "grip": bar + [0.0, half_bar - 0.05, 0.0],
        "crank": bb,
    }


def _motorcycle(
    rng: np.random.Generator,
) -> tuple[list[Mesh], dict[str, npt.NDArray[np.float64]]]:
    """A motorcycle: solid wheels, engine, tank, seat, fork and handlebar (label motorcycle), with the rider's
    ``saddle``, left ``grip`` and left ``peg``."""
    r, wb = float(rng.uniform(0.29, 0.33)), float(rng.uniform(1.35, 1.55))
    tyre = float(rng.uniform(0.12, 0.18))
    seat_h = float(rng.uniform(0.76, 0.86))
    head = np.array([wb / 2 - 0.25, 0.0, 0.95])
    bar = np.array([wb / 2 - 0.32, 0.0, float(rng.uniform(1.0, 1.12))])
    half_bar = float(rng.uniform(0.32, 0.4))
    parts = [
        _wheel(-wb / 2, 0.0, r, tyre, MOTORCYCLE, resolution=10),
        _wheel(wb / 2, 0.0, r, tyre, MOTORCYCLE, resolution=10),
        box((0.55, 0.36, 0.38), (0.0, 0.0, 0.25), MOTORCYCLE),  # the engine
        _block((0.0, 0.45), (0.05, 0.38), 0.34, 0.26, 0.62, seat_h + 0.14, MOTORCYCLE),  # the tank
        _block((-0.8, 0.02), (-0.75, 0.02), 0.3, 0.26, 0.62, seat_h, MOTORCYCLE),  # seat and tail
        _rod((wb / 2, 0.0, r), head, 0.09, MOTORCYCLE),  # the fork
        _rod((-wb / 2, 0.0, r), (-0.15, 0.0, 0.4), 0.08, MOTORCYCLE),  # the swing arm
        _rod(head, bar, 0.06, MOTORCYCLE),
        _rod(bar - [0.0, half_bar, 0.0], bar + [0.0, half_bar, 0.0], 0.04, MOTORCYCLE),
    ]
    grip = bar + [0.0, half_bar - 0.05, 0.0]
    return parts, {
        "saddle": np.array([-0.3, 0.0, seat_h]),
        "grip": grip,
        "peg": np.array([-0.15, 0.22, 0.35]),
    }


def make_vehicle(kind: str, rng: np.random.Generator) -> Movable:
    """A vehicle of ``kind`` (a key of VEHICLE_KINDS) in its own frame, its footprint centred on the origin;
    its size is drawn from ``rng``. Labels: VEHICLE_KINDS[kind] on every triangle."""
    if kind in CAR_SHAPES:
        parts = _car(kind, rng)
    elif kind == "van":
        parts = _van(rng)
    elif kind == "pickup":
        parts = _pickup(rng)
    elif kind == "box_truck":
        parts = _box_truck(rng)
    elif kind == "bus":
        parts = _bus(rng)
    elif kind in ("caravan", "trailer"):
        parts = _trailer(kind, rng)
    elif kind == "bicycle":
        parts = _bicycle(rng)[0]
    elif kind == "motorcycle":
        parts = _motorcycle(rng)[0]
    else:
        raise KeyError(kind)
    return _centred(kind, concat(parts))


def _centred(kind: str, mesh: Mesh) -> Movable:
    """The movable with its footprint rectangle centred on the origin."""
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    return Movable(kind, mesh.translated([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, 0.0]))


CAR_MIX = {"sedan": 0.34, "hatchback": 0.24, "estate": 0.14, "suv": 0.18, "van": 0.10}


def make_car(base: npt.ArrayLike, yaw: float, rng: np.random.Generator) -> tuple[Mesh, str]:
    """A passenger car or van drawn from CAR_MIX at ``base`` (the centre of its footprint on the ground),
    its length along ``yaw``. Returns the mesh and its kind."""
    kinds = list(CAR_MIX)
    p = np.array(list(CAR_MIX.values()))
    kind = kinds[int(rng.choice(len(kinds), p=p / p.sum()))]
    return make_vehicle(kind, rng).placed(base, yaw), kind


# ---- people ----------------------------------------------------------------------------------------------

POSTURES = ("standing", "walking", "sitting")


@dataclass(frozen=True)
class _Body:
    """A person's build: height (m), width scale and the joints that follow from them."""

    height: float
    wide: float

    @property
    def s(self) -> float:
        return self.height / 1.75

    @property
    def leg(self) -> float:
        return 0.52 * self.height

    @property
    def thigh(self) -> float:
        return 0.245 * self.height

    @property
    def shin(self) -> float:
        return self.leg - self.thigh

    @property
    def torso(self) -> float:
        return 0.33 * self.height

    @property
    def arm(self) -> float:
        return 0.36 * self.height


def _torso(b: _Body, label: int) -> Mesh:
    """The trunk standing on its lower end at the origin: hips narrower than the shoulders."""
    w, s = b.wide, b.s
    return _block(
        (-0.1 * w * s, 0.1 * w * s),
        (-0.11 * w * s, 0.09 * w * s),
        0.33 * w * s,
        0.42 * w * s,
        0.0,
        b.torso,
        label,
    )


def _head_radii(b: _Body, helmet: bool = False) -> tuple[float, float, float]:
    k = float(np.sqrt(b.s))  # children's heads are large for their height
    return (0.14, 0.13, 0.15) if helmet else (0.095 * k, 0.08 * k, 0.12 * k)


def _head(
    neck: npt.NDArray[np.float64], centre: npt.NDArray[np.float64], b: _Body, label: int, helmet: bool = False
) -> list[Mesh]:
    """The head at ``centre`` on a neck rising from ``neck`` (the middle of the shoulders)."""
    return [_ico(_head_radii(b, helmet), centre, label), _rod(neck, centre, 0.11 * b.s, label)]


def _upright(
    b: _Body,
    hip_z: float,
    feet: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]],
    hands: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]],
    label: int,
) -> list[Mesh]:
    """Legs from the hips to ``feet``, trunk, head and arms down to ``hands`` (left, right)."""
    s, w = b.s, b.wide
    top = hip_z + b.torso
    parts = [_torso(b, label).translated([0.0, 0.0, hip_z - 0.03 * s])]
    for k, sy in enumerate((1.0, -1.0)):
        parts.append(_rod((0.0, sy * 0.09 * w * s, hip_z), feet[k], 0.13 * w * s, label))
        parts.append(_rod((-0.01, sy * 0.2 * w * s, top - 0.04 * s), hands[k], 0.085 * s, label))
    # the top of the head is the person's height above the ground, less what a stride takes off
    head_z = hip_z + b.height - b.leg - _head_radii(b)[2]
    parts += _head(np.array([0.0, 0.0, top - 0.06 * s]), np.array([0.0, 0.0, head_z]), b, label)
    return parts


def _hang(shoulder: npt.NDArray[np.float64], dx: float, dy: float, arm: float) -> npt.NDArray[np.float64]:
    """Where a hand hangs: ``dx`` forward and ``dy`` out from under the shoulder, at the arm's reach."""
    drop = np.sqrt(max(arm**2 - dx**2 - dy**2, 0.0))
    return np.asarray(shoulder + [dx, dy, -drop], dtype=np.float64)


def make_person(
    rng: np.random.Generator,
    posture: str | None = None,
    *,
    child: bool = False,
    seat_height: float = 0.45,
    seat_front: float = 0.28,
    carry: str | None = None,
    stroller: bool = False,
    height: float | None = None,
) -> Movable:
    """A person (label person) in its own frame, facing +x.

    posture: ``standing``, ``walking`` or ``sitting`` (drawn when None: walking or standing). A standing or
    walking person's origin lies between the feet; a seated one's under the hips, the seat ``seat_height``
    metres above the ground (a bench is about 0.45, a step or the ground 0 to 0.2) and ending ``seat_front``
    metres in front of the hips. ``child``: 0.95-1.4 m
    tall and slight; adults are 1.5-1.95 m. carry: None, ``backpack`` or ``bag`` (in the left hand).
    ``stroller``: pushing one (walking), which stands in front and is labelled person too: it leaves with its
    pusher, as everything a person carries.
    """
    if posture is None:
        posture = "walking" if rng.uniform() < 0.6 else "standing"
    if posture not in POSTURES:
        raise KeyError(posture)
    if height is None:
        height = float(rng.uniform(0.95, 1.4) if child else rng.uniform(1.5, 1.95))
    b = _Body(height, float(rng.uniform(0.75, 0.9) if child else rng.uniform(0.85, 1.2)))
    s, w = b.s, b.wide
    parts: list[Mesh]
    kind = "child" if child else "pedestrian"
    if posture == "sitting":
        parts = _seated(b, seat_height, seat_front, rng)
        kind = "sitting"
    else:
        if posture == "walking":
            stride = float(rng.uniform(0.32, 0.46)) * b.leg
            hip_z = float(np.sqrt(b.leg**2 - (stride / 2) ** 2))
            lead = 1.0 if rng.uniform() < 0.5 else -1.0  # which foot is ahead
            feet = (
                np.array([lead * stride / 2, 0.1 * w * s, 0.0]),
                np.array([-lead * stride / 2, -0.1 * w * s, 0.0]),
            )
            swing = (-lead * 0.35 * stride, lead * 0.35 * stride)  # arms swing against the legs
        else:
            hip_z = b.leg
            spread = float(rng.uniform(0.08, 0.17)) * s
            feet = (
                np.array([float(rng.uniform(-0.05, 0.05)), spread, 0.0]),
                np.array([float(rng.uniform(-0.05, 0.05)), -spread, 0.0]),
            )
            swing = (0.03, 0.03)
        top = hip_z + b.torso - 0.04 * s
        shoulders = [np.array([-0.01, sy * 0.2 * w * s, top]) for sy in (1.0, -1.0)]
        hands = [_hang(shoulders[k], swing[k], (1 - 2 * k) * 0.04, b.arm) for k in range(2)]
        if stroller:
            grip_x = 0.42 * s
            hands = [np.array([grip_x, sy * 0.2, 0.56 * b.height]) for sy in (1.0, -1.0)]
            parts = _upright(b, hip_z, (feet[0], feet[1]), (hands[0], hands[1]), PERSON)
            parts += _stroller(grip_x, 0.56 * b.height)
            kind = "stroller"
        else:
            if posture == "standing" and rng.uniform() < 0.3:  # looking at a phone
                hands[0] = shoulders[0] + [0.3 * s, -0.12 * s, -0.22 * s]
            parts = _upright(b, hip_z, (feet[0], feet[1]), (hands[0], hands[1]), PERSON)
        if carry == "bag":
            size = (float(rng.uniform(0.25, 0.4)) * s, 0.12 * s, float(rng.uniform(0.22, 0.35)) * s)
            h = hands[0]
            parts.append(box(size, (h[0], h[1] + 0.06 * s, max(h[2] - size[2] - 0.02, 0.02)), PERSON))
        if carry == "backpack":
            z = hip_z + 0.35 * b.torso
            parts.append(box((0.16 * s, 0.32 * w * s, 0.42 * s), (-0.19 * w * s, 0.0, z), PERSON))
    return Movable(kind, concat(parts))


def _seated(b: _Body, seat: float, seat_front: float, rng: np.random.Generator) -> list[Mesh]:
    """A person sitting ``seat`` metres above the ground, hips over the origin, facing +x; the seat ends
    ``seat_front`` metres in front of the hips."""
    s, w = b.s, b.wide
    hip = np.array([0.0, 0.0, seat + 0.09 * s])  # the thighs' underside rests on the seat
    lean = float(rng.uniform(-0.15, 0.1))  # a little back against a backrest, or forward
    parts = [_pitched(_torso(b, PERSON), lean, hip - [0.0, 0.0, 0.06 * s])]
    for sy in (1.0, -1.0):
        h = hip + [0.0, sy * 0.09 * w * s, 0.0]
        if seat > 0.3 and b.thigh < seat_front + 0.05:  # short legs end on the seat: out over its edge
            knee = h + [b.thigh, 0.0, 0.0]
            foot = knee + b.shin * np.array([np.cos(0.25), 0.0, -np.sin(0.25)])
        elif seat > 0.3:  # a bench: thighs on the seat, sloping down a little, shins to the ground or hanging
            drop = float(np.clip(h[2] - b.shin, 0.0, 0.06))
            knee = h + [np.sqrt(b.thigh**2 - drop**2), 0.0, -drop]
            reach = np.sqrt(max(b.shin**2 - knee[2] ** 2, 0.0))
            foot = knee + [reach, 0.0, -min(knee[2], b.shin)]
        else:  # on the ground or a step: knees up, feet forward
            target = np.array([0.2 * s + b.thigh + 0.7 * b.shin, sy * 0.12 * w * s, 0.0])
            knee, foot = _knee(h, target, b.thigh, b.shin, np.array([0.6, 0.0, 1.0]))
        parts += [_rod(h, knee, 0.14 * w * s, PERSON), _rod(knee, foot, 0.11 * w * s, PERSON)]
    top = hip + b.torso * np.array([np.sin(lean), 0.0, np.cos(lean)]) - [0.0, 0.0, 0.1 * s]
    for sy in (1.0, -1.0):
        shoulder = top + [0.0, sy * 0.2 * w * s, 0.0]
        hand = hip + [0.55 * b.thigh, sy * 0.17 * w * s, 0.12 * s]  # resting on the thighs
        parts.append(_rod(shoulder, hand, 0.085 * s, PERSON))
    parts += _head(top, top + [0.03 * s, 0.0, 0.19 * s], b, PERSON)
    return parts


def _stroller(grip_x: float, grip_z: float) -> list[Mesh]:
    """A stroller pushed from its bar at (``grip_x``, ``grip_z``): wheels, a seat basket, its hood."""
    x0 = grip_x + 0.3
    parts = [
        _block((x0, x0 + 0.75), (x0, x0 + 0.75), 0.5, 0.5, 0.2, 0.65, PERSON),
        _block((x0, x0 + 0.42), (x0 + 0.06, x0 + 0.3), 0.52, 0.44, 0.65, 0.95, PERSON),
        _rod((x0, 0.0, 0.65), (grip_x, 0.0, grip_z), 0.04, PERSON),
        _rod((grip_x, -0.24, grip_z), (grip_x, 0.24, grip_z), 0.04, PERSON),
    ]
    for x in (x0 + 0.08, x0 + 0.68):
        for y in (-0.24, 0.24):
            parts.append(_wheel(x, y, 0.1, 0.05, PERSON, resolution=6))
    return parts


def make_pedestrian(base: npt.ArrayLike, yaw: float, rng: np.random.Generator) -> Mesh:
    """A person walking or standing (now and then a child, a bag or a backpack) at ``base``, facing
    ``yaw``."""
    child = bool(rng.uniform() < 0.12)
    r = rng.uniform()
    carry = "backpack" if r < 0.2 else ("bag" if r < 0.45 else None)
    return make_person(rng, child=child, carry=carry).placed(base, yaw)


def make_rider(kind: str, rng: np.random.Generator) -> Movable:
    """A ``cyclist`` (label bicyclist on a bicycle) or a ``motorcyclist`` (label motorcyclist on a
    motorcycle), in the frame of the vehicle: footprint centred on the origin, riding toward +x."""
    rider, _ = RIDER_KINDS[kind]
    b = _Body(float(rng.uniform(1.55, 1.95)), float(rng.uniform(0.85, 1.15)))
    s, w = b.s, b.wide
    if kind == "cyclist":
        vparts, at = _bicycle(rng)
        lean = float(rng.uniform(0.35, 0.85))  # upright city bike to racing crouch
        phase = float(rng.uniform(0, 2 * np.pi))
        crank = at["crank"]
        feet = [
            crank + [0.17 * np.cos(phase + k * np.pi), sy * 0.11, 0.17 * np.sin(phase + k * np.pi)]
            for k, sy in enumerate((1.0, -1.0))
        ]
        hip = at["saddle"] + [-0.02, 0.0, 0.06 * s]
        helmet = bool(rng.uniform() < 0.5)
    else:
        vparts, at = _motorcycle(rng)
        lean = float(rng.uniform(0.15, 0.6))
        peg = at["peg"]
        feet = [peg, peg * [1.0, -1.0, 1.0]]
        hip = at["saddle"] + [0.0, 0.0, 0.08 * s]
        helmet = True
    parts = list(vparts)
    parts.append(_pitched(_torso(b, rider), lean, hip - [0.0, 0.0, 0.04 * s]))
    for k, sy in enumerate((1.0, -1.0)):
        h = hip + [0.0, sy * 0.09 * w * s, 0.0]
        knee, foot = _knee(h, feet[k], b.thigh, b.shin, np.array([1.0, 0.0, 0.3]))
        parts += [_rod(h, knee, 0.14 * w * s, rider), _rod(knee, foot, 0.11 * w * s, rider)]
    top = hip + b.torso * np.array([np.sin(lean), 0.0, np.cos(lean)]) - [0.0, 0.0, 0.06 * s]
    grip = at["grip"]
    for sy in (1.0, -1.0):
        shoulder = top + [0.0, sy * 0.2 * w * s, 0.0]
        parts.append(_rod(shoulder, grip * [1.0, sy, 1.0], 0.085 * s, rider))
    head = top + np.array([np.sin(lean), 0.0, np.cos(lean)]) * 0.17 * s + [0.04 * s, 0.0, 0.0]
    parts += _head(top, head, b, rider, helmet=helmet)
    return _centred(kind, concat(parts))
