"""Sessions: the same city on different days. Each has its own drive, its own nuisance (vehicles parked and
in traffic, cyclists, people walking, standing and sitting, foliage by season, sensor noise) and the real
static changes introduced up to that day.

Changes persist: a change introduced in session s is present in sessions s, s+1, ... Session 0 is the day the
map is built from and has no changes.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, replace

import numpy as np
import numpy.typing as npt

from poleimage.errors import SimulationError
from poleimage.sim import objects as ob
from poleimage.sim.city import (
    BOUNDARY_KINDS,
    NUISANCE_UID0,
    City,
    Footprints,
    Street,
    add_boundary,
    add_bus_shelter,
    add_furniture,
    add_pole,
    free_spot,
    street_span,
)
from poleimage.sim.config import CHANGE_KINDS, MORE_CHANGE_KINDS, ChangeKind, SimConfig
from poleimage.sim.geometry import Mesh, box, concat
from poleimage.sim.sensor import SceneArrays

logger = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]
# poles whose own change it is (a pole's 3 m is touched by every change within it; these are the pole)
OWN_POLE_KINDS = ("pole_removed", "pole_added", "tree_felled", "sign_removed", "sign_replaced", "pole_tilted")
IN_PLACE_KINDS = ("sign_removed", "sign_replaced", "pole_tilted")  # the pole stays, its shape changed
# plates a sign may be given instead of its own (width, height), metres
PLATES = {"square": (0.62, 0.62), "round": (0.66, 0.66), "tall": (0.55, 0.85), "wide": (0.95, 0.45)}
TILT_DEG = (5.0, 10.0)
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

    def touches(self, pole_id: int) -> bool:
        """Whether it lies in the 3 m of ``pole_id`` (a pole removed or added is its own change)."""
        return pole_id in self.poles_within_3m or (self.kind in OWN_POLE_KINDS and self.pole_id == pole_id)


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
        offsets.append((lane + 0.5) * st.lane_width + float(rng.normal(0, 0.15)))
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
    cycle: tuple[ChangeKind, ...] = CHANGE_KINDS,
) -> tuple[list[ob.SimObject], list[Change]]:
    """Introduce up to ``n`` static changes around poles seen from both the map drive and this drive, of
    the kinds of ``cycle`` in turn.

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
    # the turn goes on from session to session (the five standard kinds start it again in each, as they
    # always did: their data sets keep their bytes)
    start = 0 if cycle == CHANGE_KINDS else (session - 1) * n
    kinds = [cycle[(start + k) % len(cycle)] for k in range(n)]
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
            moved = obj_old is not None and obj_new is not None and kind not in IN_PLACE_KINDS
            frm = (obj_old.x, obj_old.y, obj_old.z) if moved and obj_old is not None else None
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
                    volume_m3=round(_changed_volume(kind, obj_new, obj_old), 4),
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


def _changed_volume(kind: str, new: ob.SimObject | None, old: ob.SimObject | None) -> float:
    """What appeared, disappeared or moved, m^3: a sign's plate, a tilted pole whole, else the object."""
    if kind == "sign_removed" and new is not None and old is not None:
        return old.volume() - new.volume()
    if kind == "sign_replaced" and new is not None and old is not None:
        bare = _without_signs(old)
        assert bare is not None
        return max(old.volume(), new.volume()) - bare.volume()  # the larger of the two plates
    obj = new if new is not None else old
    assert obj is not None
    return obj.volume()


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
    if kind in MORE_CHANGE_KINDS:
        return _apply_more(city, taken, kind, pole, rng)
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


def _without_signs(pole: ob.SimObject) -> ob.SimObject | None:
    """The pole with its sign plates taken off, or None if it has none."""
    m = pole.mesh
    keep = ob.semantic(m.labels) != ob.TRAFFIC_SIGN
    if keep.all():
        return None
    return replace(pole, mesh=Mesh(m.vertices, m.triangles[keep], m.labels[keep]))


def _replaced_sign(pole: ob.SimObject, rng: np.random.Generator) -> ob.SimObject | None:
    """The sign with its plates replaced by one plate of another size, facing as its top plate did."""
    bare = _without_signs(pole)
    if bare is None:
        return None
    m = pole.mesh
    plate_tris = m.triangles[ob.semantic(m.labels) == ob.TRAFFIC_SIGN]
    v = m.vertices[np.unique(plate_tris)]
    top = v[v[:, 2] >= v[:, 2].max() - 0.9]  # the top plate (a round sign has a second one below)
    xy = top[:, :2] - top[:, :2].mean(axis=0)
    across = np.linalg.eigh(xy.T @ xy)[1][:, -1]  # the plate's width runs along its longest horizontal axis
    yaw = math.atan2(across[1], across[0])
    old_size = (float(np.ptp(xy @ across)), float(np.ptp(top[:, 2])))
    options = [wh for wh in PLATES.values() if abs(wh[0] - old_size[0]) + abs(wh[1] - old_size[1]) > 0.1]
    w, h = options[int(rng.integers(len(options)))]
    centre = np.array([*top[:, :2].mean(axis=0), top[:, 2].max() - h])
    plate = box((w, 0.03, h), centre, ob.TRAFFIC_SIGN, yaw=yaw)
    return replace(bare, mesh=concat([bare.mesh, plate]))


def _tilted(pole: ob.SimObject, rng: np.random.Generator) -> ob.SimObject:
    """The pole leaning by 5-10 degrees toward a random bearing, about its base."""
    lean = math.radians(float(rng.uniform(*TILT_DEG)))
    toward = float(rng.uniform(0.0, 2 * math.pi))
    axis = np.array([-math.sin(toward), math.cos(toward), 0.0])  # horizontal, across the lean
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    rot = np.eye(3) + math.sin(lean) * k + (1.0 - math.cos(lean)) * (k @ k)  # Rodrigues
    base = np.array([pole.x, pole.y, pole.z])
    m = pole.mesh
    return replace(pole, mesh=Mesh((m.vertices - base) @ rot.T + base, m.triangles, m.labels))


def _boundary_segment(
    city: City, taken: Footprints, pole: ob.SimObject, rng: np.random.Generator
) -> tuple[tuple[float, float, float], tuple[float, float, float]] | None:
    """A free stretch of 2-3.5 m along the street, 1.2-2.6 m from ``pole``, off the road, clear of
    buildings, property lines and what stands there: its ends (z: the ground's)."""
    for _ in range(20):
        spot = free_spot(city, taken, rng, pole.xy, 1.2, 2.6, 0.4, tries=1)
        if spot is None:
            continue
        st, _side = city.nearest_street(*spot)
        half = float(rng.uniform(1.0, 1.75))
        d = np.array([math.cos(st.yaw), math.sin(st.yaw)])
        pts = np.asarray(spot) + np.linspace(-half, half, 9)[:, None] * d
        if (city.zone(pts[:, 0], pts[:, 1]) == 0).any() or city.in_building(pts[:, 0], pts[:, 1], 0.3).any():
            continue
        if any(
            not taken.free(float(x), float(y), 0.3) or city.on_property_line(float(x), float(y), 0.3)
            for x, y in pts
        ):
            continue
        for x, y in pts:
            taken.add(float(x), float(y), 0.3)
        za, zb = (float(city.ground_z(*q)[0]) - 0.03 for q in (pts[0], pts[-1]))
        return (float(pts[0, 0]), float(pts[0, 1]), za), (float(pts[-1, 0]), float(pts[-1, 1]), zb)
    return None


def _apply_more(
    city: City, taken: Footprints, kind: ChangeKind, pole: ob.SimObject, rng: np.random.Generator
) -> tuple[ob.SimObject | None, ob.SimObject | None, int] | None:
    """The changes of ``MORE_CHANGE_KINDS`` at ``pole`` (``_apply``'s contract)."""
    info = pole.pole
    if info is None:
        return None
    if kind == "sign_removed":
        bare = _without_signs(pole) if info.kind == "sign" else None
        return None if bare is None else (bare, pole, pole.uid)
    if kind == "sign_replaced":
        other = _replaced_sign(pole, rng) if info.kind == "sign" else None
        return None if other is None else (other, pole, pole.uid)
    if kind == "pole_tilted":
        if info.kind not in ("streetlight", "utility", "sign", "traffic_light"):
            return None
        return _tilted(pole, rng), pole, pole.uid
    if kind == "tree_felled":
        return (None, pole, pole.uid) if info.kind == "tree" else None
    if kind == "shelter_added":
        spot = free_spot(city, taken, rng, pole.xy, 0.5 + 2.0, NEAR_POLE_M, 2.0)
        if spot is None:
            return None
        st, side = city.nearest_street(*spot)
        new = add_bus_shelter(city, taken, *spot, st.toward_road(side) - np.pi / 2)
        city.objects.remove(new)
        return new, None, pole.uid
    # boundary_built
    ends = _boundary_segment(city, taken, pole, rng)
    if ends is None:
        return None
    new = add_boundary(city, str(rng.choice(BOUNDARY_KINDS)), *ends, rng)
    city.objects.remove(new)
    return new, None, pole.uid


# ---------------------------------------------------------------------------------------------------------
# Nuisance.

# What stands in a traffic lane keeps its whole footprint this far from the day's drive; everything else
# (parked, on the sidewalks) the ego's half width and a margin.
LANE_CLEARANCE_M = 3.5
CURB_CLEARANCE_M = 1.0
SLOT_M = 5.6  # an empty parking slot: the curb left free
# what is parked along the curbs (mostly cars) and what stands in the lanes, with its share
PARKED_MIX = {
    "sedan": 0.27,
    "hatchback": 0.2,
    "estate": 0.12,
    "suv": 0.15,
    "van": 0.09,
    "pickup": 0.03,
    "box_truck": 0.03,
    "caravan": 0.015,
    "trailer": 0.025,
    "motorcycle": 0.06,
}
TRAFFIC_MIX = {
    "sedan": 0.22,
    "hatchback": 0.15,
    "estate": 0.1,
    "suv": 0.14,
    "van": 0.1,
    "pickup": 0.04,
    "box_truck": 0.07,
    "bus": 0.07,
    "motorcyclist": 0.06,
    "cyclist": 0.05,
}
TRAFFIC_EVERY_M = 45.0  # mean spacing of the vehicles standing in one lane
CYCLISTS_PER_KM = 8.0  # riding at the right edge of the road, per km of street (both directions)
BIKES_PER_KM = 6.0  # bicycles left on the sidewalks, per km of street (both sides)
BIKE_RACK_P = 0.6  # a rack holds bicycles
BUS_AT_STOP_P = 0.5  # a bus waits at a shelter
SIT_P = 0.2  # someone sits on a bench (or in a shelter)
GROUP_P = 0.15  # a pedestrian comes as a group of two to four


def _draw(mix: dict[str, float], rng: np.random.Generator) -> str:
    kinds = list(mix)
    p = np.array([mix[k] for k in kinds])
    return kinds[int(rng.choice(len(kinds), p=p / p.sum()))]


def _heading(st: Street, side: int) -> float:
    """Heading of the traffic on ``side`` of ``st``: right-hand traffic, as the drives keep."""
    with_axis = side < 0 if st.axis == "x" else side > 0
    return st.yaw if with_axis else st.yaw + np.pi


def _along(st: Street, x: float, y: float) -> float:
    return x if st.axis == "x" else y


def _cross(a: F64, b: F64) -> F64:
    return np.asarray(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0], dtype=np.float64)


def _point_segment(p: F64, a: F64, b: F64) -> F64:
    """Distances (N, M) from the points p (N, 2) to the segments a-b (M, 2 each)."""
    ab = b - a
    t = np.einsum("nmk,mk->nm", p[:, None] - a[None], ab) / np.maximum(np.einsum("mk,mk->m", ab, ab), 1e-12)
    closest = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return np.asarray(np.linalg.norm(p[:, None] - closest, axis=-1), dtype=np.float64)


def footprint_distance(corners: F64, a: F64, b: F64) -> float:
    """Shortest distance (m) between a convex polygon (P, 2), counter-clockwise, and the segments a-b
    (M, 2 each); 0 where a segment crosses it or lies inside."""
    ea, eb = corners, np.roll(corners, -1, axis=0)
    ends = np.concatenate([a, b])
    inside = (_cross((eb - ea)[None], ends[:, None] - ea[None]) >= 0).all(axis=1)
    if inside.any():
        return 0.0
    e, s = (eb - ea)[:, None], (b - a)[None]
    d1 = _cross(e, a[None] - ea[:, None])
    d2 = _cross(e, b[None] - ea[:, None])
    d3 = _cross(s, ea[:, None] - a[None])
    d4 = _cross(s, eb[:, None] - a[None])
    if ((d1 * d2 < 0) & (d3 * d4 < 0)).any():
        return 0.0
    return float(min(_point_segment(corners, a, b).min(), _point_segment(ends, ea, eb).min()))


class _Drive:
    """The day's drive as the polyline through its sensor positions, for clearance queries."""

    def __init__(self, poses: F64) -> None:
        from scipy.spatial import cKDTree

        self.xy = np.asarray(poses[:, :2, 3], dtype=np.float64)
        self.tree = cKDTree(self.xy)
        steps = np.linalg.norm(np.diff(self.xy, axis=0), axis=1)
        self.step = float(steps.max()) if steps.size else 0.0

    def clear(self, corners: F64, margin: float) -> bool:
        """Whether the footprint ``corners`` (P, 2) keeps at least ``margin`` metres from the drive."""
        centre = corners.mean(axis=0)
        reach = float(np.linalg.norm(corners - centre, axis=1).max())
        # a point of the polyline lies within step / 2 of one of its vertices: farther ones cannot be closer
        near = np.asarray(self.tree.query_ball_point(centre, reach + margin + self.step), dtype=np.int64)
        if near.size == 0:
            return True
        if len(self.xy) == 1:
            return footprint_distance(corners, self.xy, self.xy) >= margin
        seg = np.unique(np.concatenate([near - 1, near]))
        seg = seg[(seg >= 0) & (seg < len(self.xy) - 1)]
        return footprint_distance(corners, self.xy[seg], self.xy[seg + 1]) >= margin


def _overlap(p: F64, q: F64) -> bool:
    """Whether two convex polygons (P, 2) and (Q, 2) overlap (separating-axis test)."""
    for poly in (p, q):
        edges = np.roll(poly, -1, axis=0) - poly
        axes = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
        pp, qq = p @ axes.T, q @ axes.T
        if ((pp.max(axis=0) < qq.min(axis=0)) | (qq.max(axis=0) < pp.min(axis=0))).any():
            return False
    return True


class _Nuisance:
    """One session's vehicles and people as they are placed, with the rules each new one must keep: clear of
    the drive, vehicles clear of each other, people clear of what stands on the sidewalk."""

    def __init__(self, city: City, drive: _Drive, taken: Footprints) -> None:
        self.city = city
        self.drive = drive
        self.taken = taken
        self.objects: list[ob.SimObject] = []
        self.solid: list[F64] = []  # the padded footprints of the vehicles and riders placed
        self._centres = np.zeros((64, 2))  # their centres and reaches, for a first vectorised look
        self._reaches = np.zeros(64)
        self._uids = iter(
            range(NUISANCE_UID0, 0x10000)
        )  # nuisance instance ids live above the static world's

    def _uid(self) -> int:
        uid = next(self._uids, None)
        if uid is None:
            raise SimulationError(
                f"more than {0x10000 - NUISANCE_UID0} vehicles and people in one session: more than the "
                "label files' 16-bit instance ids can name; simulate fewer or smaller blocks"
            )
        return uid

    def vehicle(self, body: ob.Movable, x: float, y: float, yaw: float, margin: float) -> bool:
        """Set down a vehicle or rider at (x, y) heading ``yaw`` unless it comes within ``margin`` of the
        drive or within 0.3 m of another one. Returns whether it was placed."""
        corners = body.corners(x, y, yaw)
        if not self.drive.clear(corners, margin):
            return False
        padded = body.corners(x, y, yaw, pad=0.3)
        centre = padded.mean(axis=0)
        reach = float(np.linalg.norm(padded - centre, axis=1).max())
        n = len(self.solid)
        d = np.hypot(*(self._centres[:n] - centre).T)
        if any(_overlap(padded, self.solid[k]) for k in np.flatnonzero(d < self._reaches[:n] + reach)):
            return False
        if n == len(self._reaches):
            self._centres = np.concatenate([self._centres, np.zeros_like(self._centres)])
            self._reaches = np.concatenate([self._reaches, np.zeros_like(self._reaches)])
        self._centres[n], self._reaches[n] = centre, reach
        self.solid.append(padded)
        self._add(body, x, y, float(self.city.ground_z(x, y)[0]), yaw)
        return True

    def walker(
        self, body: ob.Movable, x: float, y: float, yaw: float, z: float | None = None, free: bool = True
    ) -> bool:
        """Set down a person or a parked bicycle off the road at (x, y), facing ``yaw``: its footprint off the
        road and out of buildings, and (with ``free``) clear of what already stands there."""
        corners = body.corners(x, y, yaw)
        centre = corners.mean(axis=0)
        radius = 0.5 * max(body.length, body.width)
        city = self.city
        if (city.zone(corners[:, 0], corners[:, 1]) == 0).any() or city.in_building(
            centre[0], centre[1], 0.1
        )[0]:
            return False
        if free and not self.taken.free(float(centre[0]), float(centre[1]), radius):
            return False
        if not self.drive.clear(corners, CURB_CLEARANCE_M):
            return False
        self.taken.add(float(centre[0]), float(centre[1]), radius)
        self._add(body, x, y, float(city.ground_z(x, y)[0]) if z is None else z, yaw)
        return True

    def _add(self, body: ob.Movable, x: float, y: float, z: float, yaw: float) -> None:
        mesh = body.placed((x, y, z - 0.02), yaw)
        self.objects.append(
            ob.SimObject(
                uid=self._uid(),
                kind=body.kind,
                x=float(x),
                y=float(y),
                z=float(z),
                footprint=body.reach,
                mesh=mesh,
            )
        )


def _bus_stops(
    city: City, world: list[ob.SimObject], nz: _Nuisance, rng: np.random.Generator
) -> dict[tuple[int, int], list[tuple[float, float]]]:
    """Now and then a bus at a shelter; the stretch of curb at every shelter is kept free of parked cars.
    Returns those stretches by (street index, side): (from, to) along the street."""
    keep_free: dict[tuple[int, int], list[tuple[float, float]]] = {}
    for o in world:
        if o.kind != "bus_shelter":
            continue
        st, side = city.nearest_street(o.x, o.y)
        u = _along(st, o.x, o.y)
        keep_free.setdefault((st.index, side), []).append((u - 10.0, u + 10.0))
        if rng.uniform() < BUS_AT_STOP_P:
            bus = ob.make_vehicle("bus", rng)
            x, y = st.point(u + float(rng.normal(0.0, 1.0)), side, -(bus.width / 2 + 0.2))
            nz.vehicle(bus, x, y, _heading(st, side) + float(rng.normal(0.0, 0.02)), CURB_CLEARANCE_M)
    return keep_free


def _parked(
    city: City,
    nz: _Nuisance,
    occupancy: float,
    keep_free: dict[tuple[int, int], list[tuple[float, float]]],
    rng: np.random.Generator,
) -> None:
    """Vehicles parked along every curb, one after the other, facing mostly the way their side drives."""
    for st in city.streets:
        lo, hi = street_span(city, st, margin=0.0)
        if st.parking_width <= 0.0:  # no parking lane
            continue
        for side in (-1, 1):
            heading = _heading(st, side)
            free_spans = keep_free.get((st.index, side), [])
            u = lo + 8.0 + float(rng.uniform(0, 6))
            while u < hi - 8.0:
                if rng.uniform() > occupancy:
                    u += SLOT_M
                    continue
                body = ob.make_vehicle(_draw(PARKED_MIX, rng), rng)
                half = body.length / 2
                uc = u + half + float(rng.normal(0, 0.3))
                u += body.length + float(rng.uniform(0.5, 1.8))
                if (
                    uc + half > hi - 8.0
                    or city.near_crossing(st, uc, 2.5 + half)
                    or any(a - half < uc < b + half for a, b in free_spans)
                ):
                    continue
                x, y = st.point(uc, side, -(body.width / 2 + 0.12 + abs(float(rng.normal(0, 0.08)))))
                yaw = heading + (np.pi if rng.uniform() < 0.15 else 0.0) + float(rng.normal(0, 0.03))
                nz.vehicle(body, x, y, yaw, CURB_CLEARANCE_M)


def _traffic(city: City, nz: _Nuisance, rng: np.random.Generator) -> None:
    """Vehicles standing in the lanes (traffic, frozen for the session) and cyclists at the road's edge, all
    of them clear of the day's drive."""
    for st in city.streets:
        lo, hi = street_span(city, st, margin=0.0)
        for side in (-1, 1):
            heading = _heading(st, side)
            for lane in range(st.lanes_per_direction):
                n = int(rng.poisson((hi - lo) / TRAFFIC_EVERY_M))
                for u in np.sort(rng.uniform(lo + 6.0, hi - 6.0, size=n)):
                    kind = _draw(TRAFFIC_MIX, rng)
                    body = ob.make_rider(kind, rng) if kind in ob.RIDER_KINDS else ob.make_vehicle(kind, rng)
                    if city.near_crossing(st, float(u), body.length / 2 + 1.0):
                        continue
                    off = (lane + 0.5) * st.lane_width - st.half_width + float(rng.normal(0, 0.2))
                    if kind == "cyclist":  # at the right edge of the lane, beside the parked cars
                        off = (
                            -(st.parking_width + 0.4 + body.width / 2)
                            if lane == st.lanes_per_direction - 1
                            else off
                        )
                    x, y = st.point(float(u), side, off)
                    nz.vehicle(body, x, y, heading + float(rng.normal(0, 0.03)), LANE_CLEARANCE_M)
            n_cyc = int(rng.poisson(CYCLISTS_PER_KM * (hi - lo) / 2000.0))
            for u in rng.uniform(lo + 6.0, hi - 6.0, size=n_cyc):
                body = ob.make_rider("cyclist", rng)
                if city.near_crossing(st, float(u), 2.0):
                    continue
                x, y = st.point(float(u), side, -(st.parking_width + 0.4 + body.width / 2))
                nz.vehicle(body, x, y, heading + float(rng.normal(0, 0.05)), LANE_CLEARANCE_M)


def _frame(o: ob.SimObject, first: int, second: int) -> tuple[F64, F64, F64, float, float]:
    """Axes of a piece of furniture from two of its boxes (8 vertices each): the middle of box ``first``,
    the unit vector from box ``second`` toward it and the one across, box ``first``'s top height and its
    half depth along the first vector."""
    a = o.mesh.vertices[8 * first : 8 * first + 8]
    b = o.mesh.vertices[8 * second : 8 * second + 8]
    centre = a.mean(axis=0)[:2]
    n = centre - b.mean(axis=0)[:2]
    n /= np.linalg.norm(n)
    half = float(((a[:, :2] - centre) @ n).max())
    return centre, n, np.array([-n[1], n[0]]), float(a[:, 2].max()), half


def _seated_and_parked(world: list[ob.SimObject], nz: _Nuisance, rng: np.random.Generator) -> None:
    """People sitting on benches and in bus shelters; bicycles at the bike racks."""
    for o in world:
        if o.kind in ("bench", "bus_shelter") and rng.uniform() < SIT_P:
            # a bench: its seat (box 0) and backrest (box 1); a shelter: its bench (box 4), back wall (box 1)
            seat, n, d, top, half = _frame(o, 0, 1) if o.kind == "bench" else _frame(o, 4, 1)
            base_z = o.z - 0.03
            for t in rng.choice([-0.6, -0.2, 0.2, 0.6], size=int(rng.integers(1, 3)), replace=False):
                child = bool(rng.uniform() < 0.1)
                height = top - base_z
                body = ob.make_person(rng, "sitting", seat_height=height, seat_front=half + 0.05, child=child)
                x, y = seat - 0.05 * n + float(t) * d  # the hips a little behind the middle of the seat
                nz.walker(
                    body, float(x), float(y), float(np.arctan2(n[1], n[0])), z=base_z + 0.02, free=False
                )
        elif o.kind == "bike_rack" and rng.uniform() < BIKE_RACK_P:
            v = o.mesh.vertices[:, :2]
            w, vec = np.linalg.eigh(np.cov((v - v.mean(axis=0)).T))
            d = vec[:, int(np.argmax(w))]  # the rack's length: its four loops stand along it
            n = np.array([-d[1], d[0]])
            for k in range(4):
                if rng.uniform() < 0.5:
                    continue
                c = np.array(o.xy) + (k - 1.5) * 0.8 * d + 0.12 * d + float(rng.uniform(-0.2, 0.2)) * n
                yaw = float(np.arctan2(n[1], n[0])) + (np.pi if rng.uniform() < 0.5 else 0.0)
                nz.walker(ob.make_vehicle("bicycle", rng), float(c[0]), float(c[1]), yaw, free=False)


def _left_bicycles(city: City, nz: _Nuisance, rng: np.random.Generator) -> None:
    """Bicycles left on the sidewalks: at the curb or against the property line, along the street."""
    for st in city.streets:
        lo, hi = street_span(city, st, margin=5.0)
        for side in (-1, 1):
            for u in rng.uniform(lo, hi, size=int(rng.poisson(BIKES_PER_KM * (hi - lo) / 2000.0))):
                body = ob.make_vehicle("bicycle", rng)
                off = 0.45 if rng.uniform() < 0.5 else st.sidewalk_width - 0.45
                x, y = st.point(float(u), side, off)
                yaw = st.yaw + (np.pi if rng.uniform() < 0.5 else 0.0) + float(rng.normal(0, 0.1))
                nz.walker(body, x, y, yaw)


def _person(rng: np.random.Generator, posture: str | None = None) -> ob.Movable:
    """A passer-by: now and then a child, with a bag or a backpack, or pushing a stroller."""
    r = rng.uniform()
    carry = "backpack" if r < 0.2 else ("bag" if r < 0.45 else None)
    if posture is None and rng.uniform() < 0.06:
        return ob.make_person(rng, "walking", stroller=True, carry="bag" if carry == "bag" else None)
    return ob.make_person(rng, posture, child=bool(rng.uniform() < 0.1), carry=carry)


def _pedestrians(
    city: City, world: list[ob.SimObject], config: SimConfig, nz: _Nuisance, rng: np.random.Generator
) -> None:
    """People on the sidewalks: alone or in groups, some by the poles, some sitting low against the
    property line."""
    lo_d, hi_d = config.sessions.pedestrians_per_km
    density = float(rng.uniform(lo_d, hi_d))
    n_ped = int(rng.poisson(density * city.road_length_m * 2 / 1000.0))
    poles = [o for o in world if o.pole is not None]
    xmin, ymin, xmax, ymax = city.extent
    placed = 0
    for _ in range(n_ped * 6):
        if placed >= n_ped:
            break
        r = rng.uniform()
        if poles and r < 0.25:
            p = poles[int(rng.integers(len(poles)))]
            spot = free_spot(city, nz.taken, rng, p.xy, 0.6, 2.2, 0.3, tries=3)
        else:
            x, y = float(rng.uniform(xmin, xmax)), float(rng.uniform(ymin, ymax))
            spot = (x, y) if city.zone(x, y)[0] == 1 and nz.taken.free(x, y, 0.3) else None
        if spot is None:
            continue
        yaw = float(rng.uniform(0, 2 * np.pi))
        if r >= 0.25 and r < 0.25 + GROUP_P:  # two to four together: talking, or walking side by side
            walking = rng.uniform() < 0.5
            n = int(rng.integers(2, 5))
            for k in range(n):
                ang = yaw + 2 * np.pi * k / n
                rad = float(rng.uniform(0.45, 0.8))
                gx, gy = spot[0] + rad * np.cos(ang), spot[1] + rad * np.sin(ang)
                face = yaw if walking else ang + np.pi  # side by side, or toward the middle
                placed += nz.walker(_person(rng, "walking" if walking else "standing"), gx, gy, face)
        elif r > 0.95:  # sitting on the ground or a step, back to the property line, facing the street
            st, side = city.nearest_street(*spot)
            x, y = st.point(_along(st, *spot), side, st.sidewalk_width - 0.3)
            body = ob.make_person(rng, "sitting", seat_height=float(rng.uniform(0.0, 0.2)))
            placed += nz.walker(body, x, y, st.toward_road(side) + float(rng.normal(0, 0.2)))
        else:
            placed += nz.walker(_person(rng), spot[0], spot[1], yaw)


def make_nuisance(
    city: City, world: list[ob.SimObject], config: SimConfig, poses: F64, rng: np.random.Generator
) -> list[ob.SimObject]:
    """One session's vehicles and people, drawn afresh: parked along the curbs (mostly cars), standing in the
    lanes, buses at shelters, cyclists, bicycles at racks and on sidewalks, people alone, in groups, by the
    poles, sitting on benches.

    poses: (K, 4, 4) the session's LiDAR poses. What stands in a traffic lane keeps its footprint
    LANE_CLEARANCE_M from the polyline through them, everything else CURB_CLEARANCE_M, so the drive never
    runs through a vehicle or a person.
    """
    nz = _Nuisance(city, _Drive(poses), _registry(world))
    lo_p, hi_p = config.sessions.parked_car_p
    occupancy = float(rng.uniform(lo_p, hi_p))
    keep_free = _bus_stops(city, world, nz, rng)
    _parked(city, nz, occupancy, keep_free, rng)
    _traffic(city, nz, rng)
    _seated_and_parked(world, nz, rng)
    _left_bicycles(city, nz, rng)
    _pedestrians(city, world, config, nz, rng)
    return nz.objects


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
                city,
                world,
                s,
                poses[0],
                poses[s],
                config.changes.per_session,
                used,
                len(changes) + 1,
                rng,
                config.changes.kinds,
            )
            changes += new
        season = seasons[s]
        nuisance = make_nuisance(city, world, config, poses[s], _rng(seed, 5, s))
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
