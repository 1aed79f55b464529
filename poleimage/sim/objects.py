"""The things that stand in the simulated city: one builder per kind, each from a few shared models.

Poles are drawn from few models (two streetlights, a utility pole, four sign plates, a traffic-light pole, a
bollard) so that poles look alike, as on real streets; their surroundings are what tells them apart.
Every builder takes the base point (x, y, z) and the bearing ``toward_road`` (radians, world frame) that
arms and sign plates face.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from poleimage.sim.geometry import Mesh, beam, box, concat, cylinder, ellipsoid

# SemanticKITTI class ids, so that simulated labels read like the real ones.
ROAD, PARKING, SIDEWALK, OTHER_GROUND, BUILDING, FENCE, OTHER_STRUCTURE = 40, 44, 48, 49, 50, 51, 52
VEGETATION, TRUNK, TERRAIN, POLE, TRAFFIC_SIGN, OTHER_OBJECT = 70, 71, 72, 80, 81, 99
CAR, OTHER_VEHICLE, PERSON = 10, 20, 30

SHAFT_LABELS = (POLE, TRUNK)  # the labels of a pole's own shaft (not its sign plate, lamp or canopy)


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
# Nuisance: parked vehicles and pedestrians, different every session.


def make_car(base: npt.ArrayLike, yaw: float, rng: np.random.Generator) -> tuple[Mesh, str]:
    """A parked car or van at ``base`` (centre of its footprint), length along ``yaw``."""
    b = np.asarray(base, dtype=np.float64)
    d = _dir(yaw)
    n = _dir(yaw + np.pi / 2)
    if rng.uniform() < 0.15:
        length, width = rng.uniform(4.8, 5.6), 2.0
        parts = [box((length, width, 1.9), b + [0, 0, 0.35], OTHER_VEHICLE, yaw)]
        kind, label = "van", OTHER_VEHICLE
    else:
        length, width = rng.uniform(3.9, 4.8), rng.uniform(1.7, 1.85)
        parts = [
            box((length, width, 0.75), b + [0, 0, 0.3], CAR, yaw),
            box((length * 0.55, width * 0.9, 0.5), b + [0, 0, 1.05] - 0.05 * length * d, CAR, yaw),
        ]
        kind, label = "car", CAR
    for sx in (-0.35, 0.35):
        for sy in (-0.5, 0.5):
            parts.append(box((0.62, 0.2, 0.62), b + sx * length * d + sy * (width - 0.2) * n, label, yaw))
    return concat(parts), kind


def make_pedestrian(base: npt.ArrayLike, yaw: float, rng: np.random.Generator) -> Mesh:
    b = np.asarray(base, dtype=np.float64)
    h = float(rng.uniform(1.55, 1.92))
    n = _dir(yaw + np.pi / 2)
    return concat(
        [
            box((0.14, 0.14, 0.47 * h), b + 0.1 * n, PERSON, yaw),
            box((0.14, 0.14, 0.47 * h), b - 0.1 * n, PERSON, yaw),
            box((0.26, 0.44, 0.36 * h), b + [0, 0, 0.47 * h], PERSON, yaw),
            ellipsoid((0.1, 0.1, 0.12), b + [0, 0, 0.9 * h], PERSON),
        ]
    )
