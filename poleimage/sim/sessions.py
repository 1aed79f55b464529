"""Sessions: the same city on different days. Each has its own drive, its own nuisance (parked cars,
pedestrians, foliage by season, sensor noise) and the real static changes introduced up to that day.

Changes persist: a change introduced in session s is present in sessions s, s+1, ... Session 0 is the day the
map is built from and has no changes.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from poleimage.errors import SimulationError
from poleimage.sim import objects as ob
from poleimage.sim.city import (
    LANE_WIDTH,
    NUISANCE_UID0,
    PARKING_WIDTH,
    City,
    Footprints,
    add_furniture,
    add_pole,
    free_spot,
    street_span,
)
from poleimage.sim.config import SimConfig
from poleimage.sim.geometry import Mesh, concat
from poleimage.sim.sensor import SceneArrays

logger = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]
ChangeKind = Literal["object_added", "object_removed", "object_moved", "pole_removed", "pole_added"]
CHANGE_KINDS: tuple[ChangeKind, ...] = (
    "object_added",
    "object_removed",
    "object_moved",
    "pole_removed",
    "pole_added",
)
SEASONS = {"summer": 1.0, "autumn": 0.65, "winter": 0.22, "spring": 0.55}
NEAR_POLE_M = 3.0


@dataclass(frozen=True)
class Change:
    """A real static change of the world, first present in ``session``.

    position: where the world changed (the new place of an added or moved object, the old place of a removed
    one), world frame, metres. from_position: the old place of a moved object. volume_m3: the volume of the
    object that appeared, disappeared or moved. poles_within_3m: every pole whose 3 m neighbourhood it
    touches.
    """

    id: int
    kind: ChangeKind
    session: int
    pole_id: int
    object_id: int
    object_kind: str
    position: tuple[float, float, float]
    from_position: tuple[float, float, float] | None
    volume_m3: float
    distance_to_pole_m: float
    poles_within_3m: tuple[int, ...]

    def to_json(self) -> dict[str, object]:
        return asdict(self)


@dataclass
class SessionWorld:
    """Everything that is true of one session: what stands, who is around, and how the robot drove."""

    index: int
    season: str
    foliage_density: float
    noise_scale: float  # this day's sensor range noise and dropout, relative to the sensor model's
    dropout_scale: float
    static: list[ob.SimObject]
    nuisance: list[ob.SimObject]
    poses: F64  # (K, 4, 4) LiDAR poses, world frame
    route: list[tuple[int, int]]  # grid nodes driven through

    def poles(self) -> list[ob.SimObject]:
        return [o for o in self.static if o.pole is not None]

    def scene(self, ground: ob.SimObject) -> SceneArrays:
        """The triangles of this world state, each with its class and instance id."""
        meshes = [ground.mesh]
        inst = [np.zeros(ground.mesh.n_triangles, np.uint16)]
        for o in self.static + self.nuisance:
            meshes.append(o.mesh)
            inst.append(np.full(o.mesh.n_triangles, o.uid, np.uint16))
            if o.foliage is not None and o.foliage_rank is not None:
                keep = o.foliage_rank < self.foliage_density
                tri = np.flatnonzero(keep)
                if tri.size:
                    meshes.append(Mesh(o.foliage.vertices, o.foliage.triangles[tri], o.foliage.labels[tri]))
                    inst.append(np.full(tri.size, o.uid, np.uint16))
        return SceneArrays(concat(meshes), np.concatenate(inst))


def _rng(seed: int, *tags: int) -> np.random.Generator:
    return np.random.default_rng([seed, *tags])


# ---------------------------------------------------------------------------------------------------------
# Trajectories.


def _route(city: City, length: float, rng: np.random.Generator, cover: bool = False) -> list[tuple[int, int]]:
    """A drive through the grid: a random walk without U-turns that prefers streets not yet driven.

    With ``cover`` the drive goes on until every street segment of the grid has been driven (heading for the
    nearest one not yet driven when none is at hand), as a mapping run does.
    """
    nx, ny = len(city.xs), len(city.ys)
    n_edges = (nx - 1) * ny + nx * (ny - 1)
    visited: set[frozenset[tuple[int, int]]] = set()

    def nbrs(n: tuple[int, int]) -> list[tuple[int, int]]:
        i, j = n
        cand = [(i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)]
        return [(a, b) for a, b in cand if 0 <= a < nx and 0 <= b < ny]

    def node_xy(n: tuple[int, int]) -> F64:
        return np.array([city.xs[n[0]], city.ys[n[1]]])

    def toward_unvisited(cur: tuple[int, int], prev: tuple[int, int] | None) -> tuple[int, int]:
        """First step of a shortest path to a node with a segment not yet driven (no U-turn first)."""
        first = {n: n for n in nbrs(cur) if n != prev} or {n: n for n in nbrs(cur)}
        frontier = list(first)
        seen = {cur, *frontier}
        while frontier:
            nxt_frontier = []
            for n in frontier:
                if any(frozenset((n, m)) not in visited for m in nbrs(n)):
                    return first[n]
                for m in nbrs(n):
                    if m not in seen:
                        seen.add(m)
                        first[m] = first[n]
                        nxt_frontier.append(m)
            frontier = nxt_frontier
        return next(iter(first))

    cur = (int(rng.integers(nx)), int(rng.integers(ny)))
    prev: tuple[int, int] | None = None
    route = [cur]
    total = 0.0
    cap = 3.0 * city.road_length_m  # a greedy cover needs about 1.4 times the network; this is a safety stop
    while total < length + 30.0 or (cover and len(visited) < n_edges and total < cap):
        options = [n for n in nbrs(cur) if n != prev] or nbrs(cur)
        fresh = [n for n in options if frozenset((cur, n)) not in visited]
        if cover and not fresh and len(visited) < n_edges:
            nxt = toward_unvisited(cur, prev)
        elif cover and fresh:
            # keep the undriven streets together: head where the most of them remain
            w = np.array([1.0 + sum(frozenset((n, m)) not in visited for m in nbrs(n)) for n in fresh]) ** 2
            nxt = fresh[int(rng.choice(len(fresh), p=w / w.sum()))]
        else:
            w = np.array([6.0 if n in fresh else 1.0 for n in options])
            nxt = options[int(rng.choice(len(options), p=w / w.sum()))]
        visited.add(frozenset((cur, nxt)))
        total += float(np.linalg.norm(node_xy(nxt) - node_xy(cur)))
        prev, cur = cur, nxt
        route.append(cur)
    return route


def _street_of_edge(city: City, a: tuple[int, int], b: tuple[int, int]) -> int:
    if a[1] == b[1]:  # along x, at y = ys[j]: the streets along x come first, in ys order
        return a[1]
    return len(city.ys) + a[0]


def _path(city: City, route: list[tuple[int, int]], rng: np.random.Generator) -> F64:
    """Dense (M, 2) polyline of the lane centre line driven, with rounded turns."""
    pts = np.array([[city.xs[i], city.ys[j]] for i, j in route], dtype=np.float64)
    dirs = np.diff(pts, axis=0)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    right = np.stack([dirs[:, 1], -dirs[:, 0]], axis=1)
    offsets = []
    for k in range(len(route) - 1):
        st = city.streets[_street_of_edge(city, route[k], route[k + 1])]
        lane = int(rng.integers(st.lanes_per_direction))
        offsets.append((lane + 0.5) * LANE_WIDTH + float(rng.normal(0, 0.15)))
    off = np.array(offsets)
    corners = [pts[0] + right[0] * off[0]]
    for k in range(1, len(pts) - 1):
        if abs(float(np.dot(dirs[k - 1], dirs[k]))) > 0.5:  # straight on through the crossing
            corners.append(pts[k] + right[k - 1] * (off[k - 1] + off[k]) / 2)
        else:
            corners.append(pts[k] + right[k - 1] * off[k - 1] + right[k] * off[k])
    corners.append(pts[-1] + right[-1] * off[-1])
    c = np.array(corners)
    dense: list[F64] = [c[:1]]
    for k in range(1, len(c) - 1):
        d_in, d_out = dirs[k - 1], dirs[k]
        if abs(float(np.dot(d_in, d_out))) > 0.5:
            dense.append(c[k : k + 1])
            continue
        reach = min(
            7.0, 0.45 * float(np.linalg.norm(c[k] - c[k - 1])), 0.45 * float(np.linalg.norm(c[k + 1] - c[k]))
        )
        p0, p2 = c[k] - d_in * reach, c[k] + d_out * reach
        t = np.linspace(0, 1, 16)[:, None]
        dense.append((1 - t) ** 2 * p0 + 2 * (1 - t) * t * c[k] + t**2 * p2)
    dense.append(c[-1:])
    poly = np.concatenate(dense)
    # densify so that resampling by arc length is smooth
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-6])
    return np.asarray(poly[keep], dtype=np.float64)


def trajectory_poses(
    city: City, route: list[tuple[int, int]], config: SimConfig, rng: np.random.Generator, whole: bool = False
) -> F64:
    """LiDAR poses every ``scan_spacing_m`` along the route, tilted with the terrain. Returns (K, 4, 4).

    The drive is ``route_length_m`` long, or the whole route with ``whole`` (a mapping run).
    """
    poly = _path(city, route, rng)
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    spacing = config.sessions.scan_spacing_m
    length = max(s[-1] - 30.0, config.sessions.route_length_m) if whole else config.sessions.route_length_m
    n = max(1, int(length // spacing))
    start = float(rng.uniform(0.0, min(20.0, max(0.0, s[-1] - n * spacing))))
    si = start + spacing * np.arange(n)
    si = si[si <= s[-1] - 0.5]
    x = np.interp(si, s, poly[:, 0])
    y = np.interp(si, s, poly[:, 1])
    tx = np.interp(si + 0.5, s, poly[:, 0]) - np.interp(si - 0.5, s, poly[:, 0])
    ty = np.interp(si + 0.5, s, poly[:, 1]) - np.interp(si - 0.5, s, poly[:, 1])
    yaw = np.arctan2(ty, tx)
    # a little weaving within the lane
    wander = 0.2 * np.sin(2 * np.pi * si / 57.0 + rng.uniform(0, 2 * np.pi))
    x = x - np.sin(yaw) * wander
    y = y + np.cos(yaw) * wander
    h = 0.5
    gx = (city.terrain.height(x + h, y) - city.terrain.height(x - h, y)) / (2 * h)
    gy = (city.terrain.height(x, y + h) - city.terrain.height(x, y - h)) / (2 * h)
    up = np.stack([-gx, -gy, np.ones_like(gx)], axis=1)
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    fwd = np.stack([np.cos(yaw), np.sin(yaw), np.cos(yaw) * gx + np.sin(yaw) * gy], axis=1)
    left = np.cross(up, fwd)
    left /= np.linalg.norm(left, axis=1, keepdims=True)
    fwd = np.cross(left, up)
    poses = np.tile(np.eye(4), (len(x), 1, 1))
    poses[:, :3, 0], poses[:, :3, 1], poses[:, :3, 2] = fwd, left, up
    ground = np.stack([x, y, city.ground_z(x, y)], axis=1)
    poses[:, :3, 3] = ground + up * config.sensor.mount_height_m
    return poses


# ---------------------------------------------------------------------------------------------------------
# Changes.


def _dist_to_path(xy: F64, poses: F64) -> F64:
    """Per point of (P, 2): distance to the nearest sensor position of (K, 4, 4) poses."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(poses[:, :2, 3]).query(xy)
    return np.asarray(d, dtype=np.float64)


def _registry(objs: list[ob.SimObject]) -> Footprints:
    reg = Footprints()
    for o in objs:
        if o.footprint > 0 and o.kind != "building":
            reg.add(o.x, o.y, o.footprint)
    return reg


def _poles_near(objs: list[ob.SimObject], x: float, y: float, radius: float) -> tuple[int, ...]:
    return tuple(
        sorted(o.uid for o in objs if o.pole is not None and (o.x - x) ** 2 + (o.y - y) ** 2 <= radius**2)
    )


def make_changes(
    city: City,
    world: list[ob.SimObject],
    session: int,
    poses_ref: F64,
    poses_now: F64,
    n: int,
    used: set[int],
    first_id: int,
    rng: np.random.Generator,
) -> tuple[list[ob.SimObject], list[Change]]:
    """Introduce up to ``n`` static changes around poles seen from both the map drive and this drive.

    ``used`` holds the ids of poles and objects changed before; each is changed at most once over the
    data set, so every change record describes the world exactly. Returns the new world (a new list;
    objects are not mutated) and the changes.
    """
    world = list(world)
    poles = [o for o in world if o.pole is not None and o.uid not in used]
    if not poles:
        return world, []
    pxy = np.array([o.xy for o in poles])
    seen = (_dist_to_path(pxy, poses_ref) < 14.0) & (_dist_to_path(pxy, poses_now) < 14.0)
    candidates = [p for p, s in zip(poles, seen, strict=True) if s]
    rng.shuffle(candidates)
    kinds = [CHANGE_KINDS[k % 5] for k in range(n)]
    rng.shuffle(kinds)
    changes: list[Change] = []
    taken = _registry(world)
    furniture = set(ob.FURNITURE_KINDS)

    def near_furniture(p: ob.SimObject) -> list[ob.SimObject]:
        return [
            o
            for o in world
            if o.kind in furniture
            and o.uid not in used
            and (o.x - p.x) ** 2 + (o.y - p.y) ** 2 < (NEAR_POLE_M - 0.2) ** 2
        ]

    for kind in kinds:
        for _ in range(len(candidates)):
            if not candidates:
                break
            pole = candidates.pop()
            if pole.uid in used:
                continue
            made = _apply(city, taken, kind, pole, near_furniture(pole), rng)
            if made is None:
                candidates.insert(0, pole)  # may suit another kind
                continue
            obj_new, obj_old, target = made
            if obj_old is not None:
                world.remove(obj_old)
            if obj_new is not None:
                world.append(obj_new)
            changed = obj_new if obj_new is not None else obj_old
            assert changed is not None
            pos = (changed.x, changed.y, changed.z)
            frm = (obj_old.x, obj_old.y, obj_old.z) if (obj_old is not None and obj_new is not None) else None
            near = set(_poles_near(world, changed.x, changed.y, NEAR_POLE_M))
            if frm is not None:
                near |= set(_poles_near(world, frm[0], frm[1], NEAR_POLE_M))
            near.discard(changed.uid)
            target_obj = changed if changed.pole is not None else pole
            changes.append(
                Change(
                    id=first_id + len(changes),
                    kind=kind,
                    session=session,
                    pole_id=target,
                    object_id=changed.uid,
                    object_kind=changed.kind,
                    position=_round3(pos),
                    from_position=None if frm is None else _round3(frm),
                    volume_m3=round(changed.volume(), 4),
                    distance_to_pole_m=round(
                        float(np.hypot(changed.x - target_obj.x, changed.y - target_obj.y)), 3
                    ),
                    poles_within_3m=tuple(sorted(near)),
                )
            )
            used.update((pole.uid, target, changed.uid))
            break
    if len(changes) < n:
        logger.warning("session %d: only %d of %d changes could be placed", session, len(changes), n)
    return world, changes


def _round3(p: tuple[float, float, float]) -> tuple[float, float, float]:
    return (round(p[0], 3), round(p[1], 3), round(p[2], 3))


def _apply(
    city: City,
    taken: Footprints,
    kind: ChangeKind,
    pole: ob.SimObject,
    nearby: list[ob.SimObject],
    rng: np.random.Generator,
) -> tuple[ob.SimObject | None, ob.SimObject | None, int] | None:
    """One change at ``pole``: returns (object that appears, object that disappears, pole id) or None."""
    if kind == "object_added":
        fk = str(rng.choice(["bench", "bin", "cabinet", "planter", "mailbox", "bike_rack"]))
        foot = ob.FURNITURE_FOOTPRINT[fk]
        spot = free_spot(city, taken, rng, pole.xy, 0.5 + foot, 2.5, foot)
        if spot is None:
            return None
        new = add_furniture(city, taken, fk, *spot, float(rng.choice([0.0, np.pi / 2])), rng, pole.uid)
        city.objects.remove(new)  # it belongs to this session's world, not to the base city
        return new, None, pole.uid
    if kind == "object_removed":
        if not nearby:
            return None
        old = nearby[int(rng.integers(len(nearby)))]
        return None, old, pole.uid
    if kind == "object_moved":
        if not nearby:
            return None
        old = nearby[int(rng.integers(len(nearby)))]
        for _ in range(40):
            # somewhere else within the pole's 3 m, at least 1 m from where it stood
            r_max = NEAR_POLE_M - 0.2
            spot = free_spot(city, taken, rng, pole.xy, 0.5 + old.footprint, r_max, old.footprint, tries=1)
            if spot is None or np.hypot(spot[0] - old.x, spot[1] - old.y) < 1.0:
                continue
            z = float(city.ground_z(*spot)[0])
            taken.add(spot[0], spot[1], old.footprint)
            return old.moved_to(spot[0], spot[1], z), old, pole.uid
        return None
    if kind == "pole_removed":
        return None, pole, pole.uid
    # pole_added: a new sign post or streetlight on the sidewalk, 4-9 m from a pole the robots pass
    for _ in range(30):
        spot = free_spot(city, taken, rng, pole.xy, 4.0, 9.0, 0.35, tries=1)
        if spot is None or city.zone(*spot)[0] != 1:
            continue
        model = str(rng.choice(["sign_square", "sign_wide", "sign_tall", "streetlight_b"]))
        st, side = city.nearest_street(*spot)
        new = add_pole(city, taken, model, spot[0], spot[1], st.toward_road(side), rng)
        city.objects.remove(new)
        return new, None, new.uid
    return None


# ---------------------------------------------------------------------------------------------------------
# Nuisance.


def make_nuisance(
    city: City, world: list[ob.SimObject], config: SimConfig, rng: np.random.Generator
) -> list[ob.SimObject]:
    """Parked cars along the curbs and pedestrians on the sidewalks, drawn afresh for one session."""
    out: list[ob.SimObject] = []
    taken = _registry(world)
    lo_p, hi_p = config.sessions.parked_car_p
    occupancy = float(rng.uniform(lo_p, hi_p))
    uids = iter(range(NUISANCE_UID0, 0x10000))  # nuisance instance ids live above the static world's

    def next_uid() -> int:
        uid = next(uids, None)
        if uid is None:
            raise SimulationError(
                f"more than {0x10000 - NUISANCE_UID0} cars and pedestrians in one session: more than the "
                "label files' 16-bit instance ids can name; simulate fewer or smaller blocks"
            )
        return uid

    for st in city.streets:
        lo, hi = street_span(city, st, margin=0.0)
        for side in (-1, 1):
            for u in np.arange(lo + 8.0 + rng.uniform(0, 6), hi - 8.0, 5.6):
                if rng.uniform() > occupancy:
                    continue
                uj = float(u + rng.normal(0, 0.4))
                if city.near_crossing(st, uj, 5.0):
                    continue
                x, y = st.point(uj, side, -PARKING_WIDTH / 2 + float(rng.normal(0, 0.1)))
                z = float(city.ground_z(x, y)[0])
                yaw = st.yaw + (np.pi if rng.uniform() < 0.5 else 0.0) + float(rng.normal(0, 0.03))
                mesh, kind = ob.make_car((x, y, z - 0.02), yaw, rng)
                out.append(ob.SimObject(uid=next_uid(), kind=kind, x=x, y=y, z=z, footprint=2.5, mesh=mesh))
    lo_d, hi_d = config.sessions.pedestrians_per_km
    density = float(rng.uniform(lo_d, hi_d))
    n_ped = int(rng.poisson(density * city.road_length_m * 2 / 1000.0))
    poles = [o for o in world if o.pole is not None]
    xmin, ymin, xmax, ymax = city.extent
    placed = 0
    for _ in range(n_ped * 6):
        if placed >= n_ped:
            break
        if poles and rng.uniform() < 0.25:
            p = poles[int(rng.integers(len(poles)))]
            spot = free_spot(city, taken, rng, p.xy, 0.6, 2.2, 0.3, tries=3)
        else:
            x, y = float(rng.uniform(xmin, xmax)), float(rng.uniform(ymin, ymax))
            spot = (x, y) if city.zone(x, y)[0] == 1 and taken.free(x, y, 0.3) else None
        if spot is None:
            continue
        z = float(city.ground_z(*spot)[0])
        mesh = ob.make_pedestrian((spot[0], spot[1], z - 0.02), float(rng.uniform(0, 2 * np.pi)), rng)
        out.append(
            ob.SimObject(
                uid=next_uid(), kind="pedestrian", x=spot[0], y=spot[1], z=z, footprint=0.3, mesh=mesh
            )
        )
        taken.add(spot[0], spot[1], 0.3)
        placed += 1
    return out


def build_sessions(city: City, config: SimConfig) -> tuple[list[SessionWorld], list[Change]]:
    """All sessions of a data set, with the changes between them."""
    seed = config.seed
    cover = config.sessions.map_covers_city
    routes = [
        _route(city, config.sessions.route_length_m, _rng(seed, 2, s), cover=cover and s == 0)
        for s in range(config.sessions.count)
    ]
    poses = [
        trajectory_poses(city, r, config, _rng(seed, 3, s), whole=cover and s == 0)
        for s, r in enumerate(routes)
    ]
    world = list(city.objects)
    changes: list[Change] = []
    used: set[int] = set()
    sessions: list[SessionWorld] = []
    # the map is built in summer; later days run through the other seasons in a seeded order
    later = [str(n) for n in _rng(seed, 7).permutation(["autumn", "winter", "spring"])]
    seasons = ["summer"] + [later[k % 3] for k in range(config.sessions.count - 1)]
    for s in range(config.sessions.count):
        rng = _rng(seed, 4, s)
        if s > 0:
            world, new = make_changes(
                city, world, s, poses[0], poses[s], config.changes.per_session, used, len(changes) + 1, rng
            )
            changes += new
        season = seasons[s]
        nuisance = make_nuisance(city, world, config, _rng(seed, 5, s))
        sessions.append(
            SessionWorld(
                index=s,
                season=season,
                foliage_density=SEASONS[season],
                noise_scale=float(rng.uniform(0.85, 1.25)),
                dropout_scale=float(rng.uniform(0.7, 1.4)),
                static=world,
                nuisance=nuisance,
                poses=poses[s],
                route=routes[s],
            )
        )
    return sessions, changes
