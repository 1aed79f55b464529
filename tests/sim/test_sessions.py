import itertools

import numpy as np
import pytest

from poleimage.sim.city import City, build_city
from poleimage.sim.config import CityConfig, SimConfig
from poleimage.sim.sessions import _route, build_sessions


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
