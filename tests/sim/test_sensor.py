"""The ray-cast LiDAR against a scene built by hand: a flat ground and a wall 20 m ahead."""

import numpy as np
import pytest

from poleimage.sensors import PROFILES, check_sensor, tell_sensor
from poleimage.sim import objects as ob
from poleimage.sim.config import SensorConfig
from poleimage.sim.geometry import box, concat
from poleimage.sim.sensor import (
    FOLIAGE_DEPTH_M,
    GLASS_DEPTH_M,
    GLASS_RETURN,
    REFLECTIVITY,
    Lidar,
    SceneArrays,
)

WALL_X = 20.0


def _scene() -> SceneArrays:
    ground = box((400.0, 400.0, 1.0), (0.0, 0.0, -1.0), label=40)  # top face at z = 0
    wall = box((1.0, 30.0, 10.0), (WALL_X + 0.5, 0.0, 0.0), label=50)  # face toward the sensor at x = 20
    mesh = concat([ground, wall])
    inst = np.concatenate([np.zeros(12, np.uint16), np.full(12, 7, np.uint16)])
    return SceneArrays(mesh, inst)


def _pose(height: float = 1.73) -> np.ndarray:
    pose = np.eye(4)
    pose[2, 3] = height
    return pose


@pytest.mark.parametrize("model", list(PROFILES))
def test_points_lie_on_the_surfaces_they_hit(model: str) -> None:
    lidar = Lidar(SensorConfig(model=model, range_noise_m=0.0, dropout=0.0), _scene())
    pts, sem, inst = lidar.scan(_pose(), np.random.default_rng(0))
    assert pts.dtype == np.float32 and len(pts) <= PROFILES[model].lasers * PROFILES[model].columns
    on_ground = sem == 40
    on_wall = sem == 50
    assert on_ground.sum() > 0 and on_wall.sum() > 0 and (on_ground | on_wall).all()
    np.testing.assert_allclose(pts[on_ground, 2], -1.73, atol=1e-3)
    np.testing.assert_allclose(pts[on_wall, 0], WALL_X, atol=1e-3)
    assert (inst[on_wall] == 7).all() and (inst[on_ground] == 0).all()
    ranges = np.linalg.norm(pts[:, :3], axis=1)
    assert ranges.min() > PROFILES[model].min_range_m


@pytest.mark.parametrize("model", list(PROFILES))
def test_rings_follow_the_beam_pattern(model: str) -> None:
    lidar = Lidar(SensorConfig(model=model, range_noise_m=0.0, dropout=0.0), _scene())
    pts, _, _ = lidar.scan(_pose(), np.random.default_rng(1))
    elev = np.degrees(np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1])))
    lasers = np.asarray(PROFILES[model].elevations_deg)
    nearest = np.abs(elev[:, None] - lasers[None, :]).min(axis=1)
    assert nearest.max() < 1e-3  # every point lies on one of the lasers' cones
    seen = np.unique(np.argmin(np.abs(elev[:, None] - lasers[None, :]), axis=1))
    assert len(seen) >= len(lasers) - 2  # upward lasers may see only sky past the wall's ends


def test_range_noise_has_the_configured_spread() -> None:
    lidar = Lidar(SensorConfig(model="HDL-64E", range_noise_m=0.05, dropout=0.0), _scene())
    pts, sem, _ = lidar.scan(_pose(), np.random.default_rng(2))
    wall = pts[sem == 50]
    # on a wall facing the sensor square-on, range noise shows along x, scaled by cos(bearing) ~ 1
    assert np.std(wall[:, 0] - WALL_X) == pytest.approx(0.05, rel=0.15)


def test_ego_vehicle_blocks_the_steepest_rays_behind() -> None:
    lidar = Lidar(SensorConfig(model="HDL-64E", range_noise_m=0.0, dropout=0.0), _scene())
    pts, _, _ = lidar.scan(_pose(), np.random.default_rng(3))
    elev = np.degrees(np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1])))
    behind = pts[:, 0] < 0
    steep = elev < -24.0
    sideways = np.abs(pts[:, 1]) > 0.5 * np.abs(pts[:, 0])
    assert (steep & behind & ~sideways).sum() == 0  # the car's roof hides the ground right behind it
    assert (steep & sideways).sum() > 0  # but not beside it


def test_same_rng_gives_same_scan() -> None:
    lidar = Lidar(SensorConfig(), _scene())
    a = lidar.scan(_pose(), np.random.default_rng(4))[0]
    b = lidar.scan(_pose(), np.random.default_rng(4))[0]
    np.testing.assert_array_equal(a, b)


def _wall_and_hedge() -> SceneArrays:
    """The ground, and 20 m ahead two equal walls side by side: masonry on the right, foliage on the left."""
    ground = box((400.0, 400.0, 1.0), (0.0, 0.0, -1.0), label=40)
    wall = box((1.0, 16.0, 4.0), (WALL_X + 0.5, -8.0, 0.0), label=50)
    hedge = box((1.0, 16.0, 4.0), (WALL_X + 0.5, 8.0, 0.0), label=70)
    return SceneArrays(concat([ground, wall, hedge]), np.zeros(36, np.uint16))


def test_foliage_returns_scatter_into_the_canopy() -> None:
    lidar = Lidar(SensorConfig(model="HDL-64E", range_noise_m=0.0, dropout=0.0), _wall_and_hedge())
    pts, sem, _ = lidar.scan(_pose(), np.random.default_rng(5))
    rng = np.linalg.norm(pts[:, :3], axis=1)
    # how far beyond the face (x = 20) each return lies, along its ray
    beyond = rng - WALL_X * rng / pts[:, 0]
    wall, hedge = sem == 50, sem == 70
    assert np.abs(beyond[wall]).max() < 1e-3  # a wall is a surface
    assert beyond[hedge].min() > -1e-3  # foliage returns come from on or inside the canopy
    # exponential depths: mean and spread both FOLIAGE_DEPTH_M, a few centimetres as in real canopies in leaf
    assert 0.03 <= FOLIAGE_DEPTH_M <= 0.08
    assert beyond[hedge].mean() == pytest.approx(FOLIAGE_DEPTH_M, rel=0.1)
    assert beyond[hedge].std() == pytest.approx(FOLIAGE_DEPTH_M, rel=0.1)
    # the two faces are mirror images, and a canopy in leaf is as dense as a wall: as many returns
    assert hedge.sum() / wall.sum() == pytest.approx(1.0, rel=0.05)
    # leaves face every way: their intensity varies far more than a wall's at the same ranges
    assert pts[hedge, 3].std() > 2 * pts[wall, 3].std()


def test_car_windows_let_beams_through_and_never_reach_the_labels() -> None:
    # two equal panels 20 m ahead: a car's body on the right, its window glass on the left
    ground = box((400.0, 400.0, 1.0), (0.0, 0.0, -1.0), label=40)
    body = box((1.0, 16.0, 4.0), (WALL_X + 0.5, -8.0, 0.0), label=ob.CAR)
    glass = box((1.0, 16.0, 4.0), (WALL_X + 0.5, 8.0, 0.0), label=ob.CAR | ob.GLASS)
    lidar = Lidar(
        SensorConfig(model="HDL-64E", range_noise_m=0.0, dropout=0.0),
        SceneArrays(concat([ground, body, glass]), np.zeros(36, np.uint16)),
    )
    pts, sem, _ = lidar.scan(_pose(), np.random.default_rng(5))
    assert set(np.unique(sem).tolist()) == {40, ob.CAR}  # the flag is the sensor's business only
    left = (sem == ob.CAR) & (pts[:, 1] > 0)
    right = (sem == ob.CAR) & (pts[:, 1] < 0)
    rng = np.linalg.norm(pts[:, :3], axis=1)
    beyond = rng - WALL_X * rng / pts[:, 0]
    assert np.abs(beyond[right]).max() < 1e-3
    assert left.sum() / right.sum() == pytest.approx(GLASS_RETURN, rel=0.05)
    assert beyond[left].mean() == pytest.approx(GLASS_DEPTH_M, rel=0.1)


def test_foliage_scan_is_seeded() -> None:
    lidar = Lidar(SensorConfig(), _wall_and_hedge())
    a = lidar.scan(_pose(), np.random.default_rng(6))
    b = lidar.scan(_pose(), np.random.default_rng(6))
    c = lidar.scan(_pose(), np.random.default_rng(7))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert len(a[0]) != len(c[0]) or not np.array_equal(a[0], c[0])


def test_every_class_the_builders_use_has_a_reflectivity() -> None:
    rng = np.random.default_rng(0)
    meshes = [ob.make_vehicle(k, rng).mesh for k in ob.VEHICLE_KINDS]
    meshes += [ob.make_rider(k, rng).mesh for k in ob.RIDER_KINDS]
    meshes += [ob.make_person(rng, p).mesh for p in ob.POSTURES]
    labels = np.concatenate([m.labels for m in meshes])
    used = set(ob.semantic(labels).tolist())
    assert used == set(ob.VEHICLE_LABELS) | set(ob.PERSON_LABELS)
    assert set(labels[(labels & ob.GLASS) != 0].tolist()) == {ob.CAR | ob.GLASS}  # windows: cars only
    assert used <= set(REFLECTIVITY)


@pytest.mark.parametrize("model", list(PROFILES))
def test_a_scan_of_each_sensor_is_told_as_it(model: str) -> None:
    # a wall 60 m high and wide 20 m ahead: every laser, the highest too, returns from something
    ground = box((400.0, 400.0, 1.0), (0.0, 0.0, -1.0), label=40)
    wall = box((1.0, 60.0, 60.0), (WALL_X + 0.5, 0.0, 0.0), label=50)
    inst = np.concatenate([np.zeros(12, np.uint16), np.full(12, 7, np.uint16)])
    lidar = Lidar(SensorConfig(model=model), SceneArrays(concat([ground, wall]), inst))
    pts, _, _ = lidar.scan(_pose(), np.random.default_rng(3))
    assert tell_sensor(pts) == model
    assert check_sensor(pts, model) == model
