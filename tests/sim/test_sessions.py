import itertools

import numpy as np
import pytest

from poleimage.errors import SimulationError
from poleimage.sim import objects as ob
from poleimage.sim.city import NUISANCE_UID0, City, build_city, street_span
from poleimage.sim.config import CityConfig, SimConfig
from poleimage.sim.sessions import (
    SessionWorld,
    _route,
    build_sessions,
    footprint_distance,
    make_nuisance,
)


@pytest.fixture(scope="module")
def city() -> City:
    return build_city(CityConfig(blocks_x=3, blocks_y=2), np.random.default_rng([3, 1]))


def test_mapping_route_drives_every_street_segment(city: City) -> None:
    route = _route(city, 100.0, np.random.default_rng(0), cover=True)
    driven = {frozenset(e) for e in itertools.pairwise(route)}
    nx, ny = len(city.xs), len(city.ys)
    assert len(driven) == (nx - 1) * ny + nx * (ny - 1)
    for a, b in itertools.pairwise(route):
        assert abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1  # moves between neighbouring crossings only


def test_route_makes_no_u_turns(city: City) -> None:
    route = _route(city, 2000.0, np.random.default_rng(1))
    for a, _b, c in zip(route[:-2], route[1:-1], route[2:], strict=True):
        assert a != c


def test_poses_are_rigid_upright_and_at_sensor_height(city: City) -> None:
    cfg = SimConfig(seed=3, city=city.config)
    sessions, _ = build_sessions(city, cfg)
    for s in sessions:
        rot = s.poses[:, :3, :3]
        np.testing.assert_allclose(
            rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-9
        )
        assert (rot[:, 2, 2] > 0.99).all()  # tilted with the hills by a few degrees at most
        ground = city.ground_z(s.poses[:, 0, 3], s.poses[:, 1, 3])
        np.testing.assert_allclose(s.poses[:, 2, 3] - ground, 1.73, atol=0.02)
        steps = np.linalg.norm(np.diff(s.poses[:, :2, 3], axis=0), axis=1)
        assert np.median(steps) == pytest.approx(cfg.sessions.scan_spacing_m, rel=0.05)
        assert city.zone(s.poses[:, 0, 3], s.poses[:, 1, 3]).max() == 0  # always on the road
    assert len(sessions[0].poses) >= len(sessions[1].poses)  # the map drive covers the whole city
    assert sessions[0].season == "summer"
    assert len({s.season for s in sessions}) == 3


# ---------------------------------------------------------------------------------------------------------
# Nuisance: what stands and walks about on one day.

ALL_MOVABLE = {ob.CAR, ob.BICYCLE, ob.BUS, ob.MOTORCYCLE, ob.TRUCK, ob.OTHER_VEHICLE}
ALL_MOVABLE |= {ob.PERSON, ob.BICYCLIST, ob.MOTORCYCLIST}


@pytest.fixture(scope="module")
def small_town() -> tuple[City, list[SessionWorld]]:
    cfg = SimConfig.preset("small", seed=1)
    city = build_city(cfg.city, np.random.default_rng([1, 1]))
    return city, build_sessions(city, cfg)[0]


def test_nuisance_of_a_small_town_holds_every_vehicle_and_person_class(
    small_town: tuple[City, list[SessionWorld]],
) -> None:
    _, sessions = small_town
    seen: set[int] = set()
    seen_kinds: set[str] = set()
    for s in sessions:
        labels = set(ob.semantic(np.concatenate([o.mesh.labels for o in s.nuisance])).tolist())
        # the rare ones (a bus, a motorcyclist) may miss one session of a small town, never all of them
        assert labels <= ALL_MOVABLE and {ob.CAR, ob.BICYCLE, ob.TRUCK, ob.PERSON} <= labels, s.index
        seen |= labels
        kinds = {o.kind for o in s.nuisance}
        assert {"sedan", "hatchback", "suv", "pedestrian", "bicycle"} <= kinds
        seen_kinds |= kinds
        uids = [o.uid for o in s.nuisance]
        assert len(set(uids)) == len(uids) and min(uids) >= NUISANCE_UID0 and max(uids) < 0x10000
        assert max(o.uid for o in s.static) < NUISANCE_UID0
        cars = sum(ob.CAR in o.mesh.labels for o in s.nuisance)
        vehicles = sum(bool(set(o.mesh.labels.tolist()) & ALL_MOVABLE - {ob.PERSON}) for o in s.nuisance)
        assert cars > 0.6 * vehicles  # mostly cars
    assert seen == ALL_MOVABLE
    assert {"child", "sitting", "stroller", "cyclist", "motorcyclist", "bus"} <= seen_kinds


def _hull_distance(points: np.ndarray, xy: np.ndarray) -> float:
    """Shortest distance from the points (N, 2) to the convex hull of xy (M, 2); 0 for a point inside."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(xy)
    if (points @ hull.equations[:, :2].T + hull.equations[:, 2] <= 0).all(axis=1).any():
        return 0.0
    a = xy[hull.vertices]
    b = np.roll(a, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("nmk,mk->nm", points[:, None] - a, ab) / (ab**2).sum(axis=1), 0.0, 1.0)
    return float(np.linalg.norm(points[:, None] - (a + t[..., None] * ab), axis=-1).min())


def _in_lane(city: City, x: float, y: float) -> bool:
    """Whether (x, y) lies in a traffic lane of its nearest street (not in the parking lane, not off the
    road)."""
    st, _ = city.nearest_street(x, y)
    return abs((y if st.axis == "x" else x) - st.coord) < st.lanes_per_direction * st.lane_width


def test_nothing_of_the_nuisance_stands_in_the_way_of_the_drive(
    small_town: tuple[City, list[SessionWorld]],
) -> None:
    city, sessions = small_town
    in_lane = []
    for s in sessions:
        in_lane += _clearances(city, s.nuisance, s.poses)
    assert len(in_lane) >= 10  # traffic stands in the lanes


def _clearances(city: City, nuisance: list[ob.SimObject], poses: np.ndarray) -> list[float]:
    """Check that no footprint (the hull of its mesh) comes within 3.5 m of the drive through ``poses``
    where it stands in a traffic lane, nor within 1 m elsewhere; returns the distances of those in a lane."""
    p = poses[:, :2, 3]
    dense = np.concatenate([a + np.linspace(0, 1, 80)[:, None] * (b - a) for a, b in itertools.pairwise(p)])
    in_lane = []
    for o in nuisance:
        xy = o.mesh.vertices[:, :2]
        near = dense[np.hypot(*(dense - xy.mean(axis=0)).T) < 12.0]
        d = _hull_distance(near, xy) if len(near) else np.inf
        if _in_lane(city, float(xy.mean(axis=0)[0]), float(xy.mean(axis=0)[1])):
            assert d >= 3.5 - 1e-6, (o.kind, d)  # the ego never comes within 3.5 m
            in_lane.append(d)
        else:
            assert d >= 1.0 - 1e-6, (o.kind, d)  # the ego's half width and a margin
    return in_lane


def test_a_drive_down_the_parking_lane_finds_it_clear(small_town: tuple[City, list[SessionWorld]]) -> None:
    city, _ = small_town
    st = next(s for s in city.streets if s.axis == "x" and s.parking_width > 0)
    lo, hi = street_span(city, st, margin=0.0)
    poses = np.tile(np.eye(4), (int((hi - lo - 20) // 4), 1, 1))
    for k, u in enumerate(lo + 10 + 4.0 * np.arange(len(poses))):
        poses[k, :2, 3] = st.point(float(u), -1, -st.parking_width / 2)
    nuisance = make_nuisance(
        city, city.objects, SimConfig.preset("small", seed=1), poses, np.random.default_rng(2)
    )
    _clearances(city, nuisance, poses)
    mirror = 2 * st.coord - poses[0, 1, 3]  # the parking lane across the street
    across = [o for o in nuisance if abs(o.y - mirror) < 1.5 and ob.CAR in o.mesh.labels]
    assert len(across) >= 5  # while the curb across the street is parked up


def test_vehicles_do_not_overlap(small_town: tuple[City, list[SessionWorld]]) -> None:
    from scipy.spatial import Delaunay

    _, sessions = small_town
    for s in sessions:
        solid = [o for o in s.nuisance if o.kind not in ("pedestrian", "child", "sitting", "stroller")]
        solid = [o for o in solid if o.kind != "bicycle"]  # parked on the sidewalks, among the people
        centres = np.array([o.mesh.vertices[:, :2].mean(axis=0) for o in solid])
        for i, o in enumerate(solid):
            near = np.flatnonzero(np.hypot(*(centres - centres[i]).T) < o.footprint + 7.0)
            hull = Delaunay(o.mesh.vertices[:, :2])
            for j in near[near > i]:
                other = solid[j].mesh.vertices[:, :2]
                lo, hi = other.min(axis=0), other.max(axis=0)
                g = np.stack(np.meshgrid(*[np.arange(a, b, 0.1) for a, b in zip(lo, hi, strict=True)]), -1)
                inside_other = Delaunay(other).find_simplex(g.reshape(-1, 2)) >= 0
                assert not (hull.find_simplex(g.reshape(-1, 2)[inside_other]) >= 0).any(), (
                    o.kind,
                    solid[j].kind,
                )


def test_people_sit_on_the_benches(small_town: tuple[City, list[SessionWorld]]) -> None:
    _, sessions = small_town
    seated = 0
    for s in sessions:
        benches = [o for o in s.static if o.kind == "bench"]
        for person in (o for o in s.nuisance if o.kind == "sitting"):
            on = [b for b in benches if np.hypot(b.x - person.x, b.y - person.y) < 0.8]
            if not on:
                continue
            seat = on[0].mesh.vertices[:8]  # the bench's first box is its seat
            lo, hi = seat.min(axis=0), seat.max(axis=0)
            v = person.mesh.vertices
            over = (v[:, 0] > lo[0]) & (v[:, 0] < hi[0]) & (v[:, 1] > lo[1]) & (v[:, 1] < hi[1])
            assert over.any() and v[over, 2].min() > hi[2] - 0.03  # on the seat, not through it
            seated += 1
    assert seated >= 3


def test_nuisance_beyond_the_16_bit_ids_raises_simulation_error(
    small_town: tuple[City, list[SessionWorld]], monkeypatch: pytest.MonkeyPatch
) -> None:
    import poleimage.sim.sessions as sessions_module

    city, sessions = small_town
    monkeypatch.setattr(sessions_module, "NUISANCE_UID0", 0x10000 - 5)
    cfg = SimConfig.preset("small", seed=1)
    with pytest.raises(SimulationError, match="16-bit instance ids"):
        make_nuisance(city, sessions[0].static, cfg, sessions[0].poses, np.random.default_rng(0))


def test_footprint_distance_is_zero_across_and_exact_beside() -> None:
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    assert footprint_distance(square, np.array([[-1.0, 1.0]]), np.array([[3.0, 1.0]])) == 0.0  # crosses
    assert footprint_distance(square, np.array([[0.5, 0.5]]), np.array([[1.0, 1.0]])) == 0.0  # inside
    assert footprint_distance(square, np.array([[-1.0, 5.0]]), np.array([[3.0, 5.0]])) == pytest.approx(3.0)
    assert footprint_distance(square, np.array([[5.0, 6.0]]), np.array([[9.0, 6.0]])) == pytest.approx(5.0)
