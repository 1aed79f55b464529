"""Pole detection on scenes built by hand and cast with the simulated sensors (the HDL-64E unless named)."""

import numpy as np
import pytest

from poleimage import detect_poles
from poleimage.detection.poles import DetectionConfig, _quantiles, _slice_spread
from poleimage.errors import PoleImageError
from poleimage.segmentation.range_image import azimuths_of
from poleimage.sensors import SensorName
from poleimage.sim.config import SensorConfig
from poleimage.sim.geometry import Mesh, box, concat, cylinder
from poleimage.sim.sensor import Lidar, SceneArrays


def _scan(parts: list[Mesh], slope: float = 0.0, sensor: SensorName = "HDL-64E") -> np.ndarray:
    """Cast one noise-free sweep of ``sensor`` from 1.73 m above the origin of a plane of the given slope."""
    g = np.linspace(-60, 60, 61)
    x, y = np.meshgrid(g, g, indexing="ij")
    verts = np.stack([x.ravel(), y.ravel(), slope * x.ravel()], axis=1)
    n = len(g)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)
    ground = Mesh(verts, tris, np.full(len(tris), 40, np.uint16))
    mesh = concat([ground, *parts])
    scene = SceneArrays(mesh, np.zeros(mesh.n_triangles, np.uint16))
    lidar = Lidar(SensorConfig(model=sensor, range_noise_m=0.0, dropout=0.0), scene)
    pose = np.eye(4)
    pose[2, 3] = 1.73
    return lidar.scan(pose, np.random.default_rng(0))[0]


def test_cylinder_on_a_slope_is_found_at_its_axis() -> None:
    slope = 0.06
    x0, y0 = 8.0, 3.0
    pole = cylinder(0.12, 6.0, (x0, y0, slope * x0 - 0.05), label=80)
    poles = detect_poles(_scan([pole], slope))
    assert len(poles) == 1
    p = poles[0]
    assert np.hypot(p.x - x0, p.y - y0) < 0.05
    assert p.radius == pytest.approx(0.12, abs=0.05)
    assert p.z == pytest.approx(slope * x0 - 1.73, abs=0.15)  # base on the local ground, sensor frame


def test_wall_and_box_are_not_poles() -> None:
    wall = box((12.0, 0.3, 3.0), (10.0, -6.0, -0.05), label=50)
    car = box((4.5, 1.8, 1.5), (7.0, 4.0, -0.05), label=10)
    assert detect_poles(_scan([wall, car])) == []


def test_pole_beside_a_wall_and_a_sign_post_are_found() -> None:
    wall = box((10.0, 0.3, 3.0), (10.0, -4.0, -0.05), label=50)
    pole = cylinder(0.1, 5.0, (10.0, -2.8, -0.05), label=80)
    sign = concat(
        [
            cylinder(0.035, 2.6, (6.0, 5.0, -0.05), label=80, resolution=8),
            box((0.6, 0.03, 0.6), (6.0, 5.06, 1.9), label=81),
        ]
    )
    poles = detect_poles(_scan([wall, pole, sign]))
    found = sorted((round(p.x), round(p.y)) for p in poles)
    assert found == [(6, 5), (10, -3)]


def test_tree_trunk_under_its_canopy_is_found() -> None:
    from poleimage.sim.objects import make_tree

    trunk, canopy, _, info = make_tree((9.0, -4.0, -0.05), np.random.default_rng(4))
    poles = detect_poles(_scan([trunk, canopy]))
    assert len(poles) == 1
    assert np.hypot(poles[0].x - 9.0, poles[0].y + 4.0) < 0.08
    assert poles[0].radius == pytest.approx(info.radius, abs=0.06)


@pytest.mark.parametrize("sensor", ["OS1-64", "VLS-128"])
def test_a_wall_seen_at_a_grazing_angle_by_a_sensor_of_few_columns_is_no_pole(sensor: SensorName) -> None:
    # the OS1-64's 1024 columns a turn cut a wall along the line of sight into columns of returns most of a
    # metre apart, each thin and free around in the grid: beside each, the wall's next ones, in line. The
    # VLS-128's 1800 cut it too, and its lasers lie two or three to a quarter degree of elevation: the
    # returns of one firing share their azimuth and are no next column
    wall = box((20.0, 0.3, 6.0), (21.0, 3.0, -0.05), label=50)
    points = _scan([wall], sensor=sensor)
    seen_as_poles = detect_poles(points, DetectionConfig(surface_share=1.0), sensor=sensor)
    assert len(seen_as_poles) >= 2 and all(abs(p.y - 2.85) < 0.2 for p in seen_as_poles)
    assert detect_poles(points, sensor=sensor) == []


def test_the_views_azimuths_handed_on_find_the_same_poles() -> None:
    # the pipeline hands the detector the azimuths the segmenter computed; the tests of what the rays saw
    # (a slit, a surface, a floating column) read them as their own
    wall = box((20.0, 0.3, 6.0), (21.0, 3.0, -0.05), label=50)
    pole = cylinder(0.1, 5.0, (10.0, -2.8, -0.05), label=80)
    points = _scan([wall, pole], sensor="OS1-64")
    alone = detect_poles(points, sensor="OS1-64")
    assert len(alone) == 1
    assert detect_poles(points, sensor="OS1-64", view_azimuths=azimuths_of(points)) == alone
    # azimuths of other points, or of float64 points, are refused before anything is read, not taken
    with pytest.raises(PoleImageError, match=r"view_azimuths must be \(\d+,\) float32"):
        detect_poles(points, sensor="OS1-64", view_azimuths=azimuths_of(points[1:]))
    with pytest.raises(PoleImageError, match="float32 points only; the view's points are float64"):
        detect_poles(points.astype(np.float64), sensor="OS1-64", view_azimuths=azimuths_of(points))
    empty = np.zeros((50, 4), np.float32)  # no candidate: the check does not wait for the tests of the rays
    with pytest.raises(PoleImageError, match="view_azimuths must be"):
        detect_poles(empty, sensor="OS1-64", view_azimuths=np.zeros(3, np.float32))


def test_leaves_over_a_gap_are_no_pole_and_a_pole_behind_a_car_is() -> None:
    # a column of leaves 1.8 m above the ground, seen by a VLP-16's rings: below it rays pass on; a pole
    # as thin whose foot a car hides has the car in front of its foot
    leaves = cylinder(0.12, 2.0, (10.0, 3.0, 1.8), label=70)
    pole = cylinder(0.12, 5.0, (12.0, -4.0, -0.05), label=80)
    car = box((4.0, 1.8, 1.5), (9.5, -3.3, -0.05), label=10)
    points = _scan([leaves, pole, car], sensor="VLP-16")
    found = sorted(
        (round(p.x), round(p.y))
        for p in detect_poles(points, DetectionConfig(under_rings=0), sensor="VLP-16")
    )
    assert found == [(10, 3), (12, -4)]
    found = [(round(p.x), round(p.y)) for p in detect_poles(points, sensor="VLP-16")]
    assert found == [(12, -4)]


def test_person_is_not_a_pole() -> None:
    from poleimage.sim.objects import make_pedestrian

    people = [
        make_pedestrian((x, y, -0.02), 0.3, np.random.default_rng(k))
        for k, (x, y) in enumerate([(6.0, 3.0), (12.0, -5.0), (17.0, 2.0)])
    ]
    assert detect_poles(_scan(people)) == []


def test_sign_post_whose_plate_is_the_top_the_sensor_sees_is_found() -> None:
    # At 8.5 m the highest beam reaches about 2.03 m above the ground: it sees the post and the lower part
    # of the plate, nothing above it. The plate is what proves the pole, and it must not pull the axis.
    sign = concat(
        [
            cylinder(0.04, 2.7, (8.5, -3.0, -0.05), label=80, resolution=8),
            box((0.05, 0.8, 1.0), (8.5, -3.0, 1.6), label=81),
        ]
    )
    poles = detect_poles(_scan([sign]))
    assert len(poles) == 1
    assert np.hypot(poles[0].x - 8.5, poles[0].y + 3.0) < 0.06
    assert poles[0].radius < 0.1


def test_pole_with_mixed_returns_at_its_silhouette_is_found() -> None:
    # Real sensors return ranges between a thin object's edge and what lies behind it ("mixed pixels"):
    # the full depth spread of such a pole's returns is far larger than its radius.
    x0, y0 = 6.0, 1.0
    wall = box((0.3, 8.0, 3.0), (x0 + 4.0, y0, -0.05), label=50)
    pole = cylinder(0.05, 4.0, (x0, y0, -0.05), label=80)
    pts = _scan([wall, pole])
    on = np.hypot(pts[:, 0] - x0, pts[:, 1] - y0) < 0.1
    rows = np.round(np.degrees(np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1]))) * 4)
    u = np.array([x0, y0]) / np.hypot(x0, y0)
    trails = []
    rng = np.random.default_rng(3)
    for row in np.unique(rows[on]):
        edge = pts[np.flatnonzero(on & (rows == row))]
        edge = edge[np.argmax(edge[:, :2] @ np.array([-u[1], u[0]]))]  # the left edge of this beam's arc
        if rng.random() < 0.5:  # about every other beam, a return part-way to the wall
            p = edge.copy()
            p[:2] += u * rng.uniform(0.3, 1.5)
            trails.append(p)
    assert len(trails) >= 5
    poles = detect_poles(np.concatenate([pts, np.array(trails, np.float32)]))
    assert [(round(p.x), round(p.y)) for p in poles] == [(6, 1)]


@pytest.mark.parametrize("n", [1, 2, 3, 8, 301])
def test_quantiles_are_numpys_linear_quantiles(n: int) -> None:
    rng = np.random.default_rng(n)
    a, b = rng.normal(size=n), rng.normal(size=(n, 2))
    for qs in [(0.5,), (0.05, 0.95), (0.1, 0.9), (0.0, 1.0)]:
        np.testing.assert_allclose(_quantiles(a, qs), np.quantile(a, qs), rtol=0, atol=1e-12)
        np.testing.assert_allclose(_quantiles(b, qs), np.quantile(b, qs, axis=0), rtol=0, atol=1e-12)
    # by hand: (1, 2, 4, 8) at 0.5 lies halfway between 2 and 4; at 0.25, a quarter of the way from 1 to 2
    assert _quantiles(np.array([8.0, 1.0, 4.0, 2.0]), (0.5, 0.25)).tolist() == [3.0, 1.75]


def test_only_candidates_within_the_given_distance_are_refined() -> None:
    near = cylinder(0.12, 6.0, (8.0, 3.0, -0.05), label=80)
    far = cylinder(0.15, 7.0, (-18.0, -10.0, -0.05), label=80)  # 20.6 m from the sensor
    scan = _scan([near, far])
    every = sorted((round(p.x), round(p.y)) for p in detect_poles(scan))
    assert every == [(-18, -10), (8, 3)]
    # the same poles as without the cut, up to it
    assert [(round(p.x), round(p.y)) for p in detect_poles(scan, within_m=15.0)] == [(8, 3)]
    assert sorted((round(p.x), round(p.y)) for p in detect_poles(scan, within_m=21.0)) == every


@pytest.mark.parametrize("n", [0, 1, 2, 9, 400])
def test_slice_spread_is_each_slices_nearest_rank_spread(n: int) -> None:
    rng = np.random.default_rng(n)
    x, sl = rng.normal(size=n), rng.integers(0, 7, size=n)
    ids, counts, spread = _slice_spread(x, sl, 0.1)
    assert ids.tolist() == sorted(set(sl.tolist()))
    for s, c, w in zip(ids, counts, spread, strict=True):
        xs = np.sort(x[sl == s])
        assert c == len(xs)
        assert w == xs[int(np.ceil(0.9 * (c - 1)))] - xs[int(np.floor(0.1 * (c - 1)))]
    # by hand: slice 2 holds (0, 1, 5): with q = 0 the spread is the full 5; slice 4 holds one return
    ids, counts, spread = _slice_spread(np.array([5.0, 3.0, 0.0, 1.0]), np.array([2, 4, 2, 2]), 0.0)
    assert ids.tolist() == [2, 4] and counts.tolist() == [3, 1] and spread.tolist() == [5.0, 0.0]


@pytest.mark.parametrize("ring_max_occupied", [0, 1])
def test_isolated_slices_are_blocks_with_a_free_ring_cell_by_cell(ring_max_occupied: int) -> None:
    from poleimage.detection.poles import DetectionConfig, _isolated_slices

    cfg = DetectionConfig(ring_max_occupied=ring_max_occupied)
    rng = np.random.default_rng(ring_max_occupied)
    bits = rng.random((14, 11, 16)) < 0.04  # sparse, so that some rings are free
    cols = (bits * (1 << np.arange(16))).sum(axis=2).astype(np.uint16)
    block, isolated = _isolated_slices(cols, cfg)
    half, inner = cfg.block_cells // 2, cfg.block_cells // 2 + cfg.guard_cells
    outer = inner + cfg.ring_cells

    def count(i: int, j: int, s: int, reach: int, skip: int) -> int:
        """Returns of slice s within ``reach`` cells of cell (i, j), less those within ``skip`` of it."""
        return sum(
            bits[i + di, j + dj, s]
            for di in range(-reach, reach + 1)
            for dj in range(-reach, reach + 1)
            if 0 <= i + di < 14 and 0 <= j + dj < 11 and max(abs(di), abs(dj)) > skip
        )

    # by brute force: the returns of each slice in the block and in the ring around each cell
    for i in range(14):
        for j in range(11):
            for s in range(16):
                in_block = count(i, j, s, half, -1) > 0
                ring = count(i, j, s, outer, inner)
                assert bool(block[i, j] >> s & 1) == in_block
                assert bool(isolated[i, j] >> s & 1) == (in_block and ring <= ring_max_occupied)


def test_candidates_along_the_grids_edge_leave_the_others_found() -> None:
    # 43 poles in a row along the search grid's first cells (x 0.1 m inside -max_range_m) and one at 10 m:
    # each candidate there marks the cells it reads from the grid's first, and the marks must not wrap
    r = DetectionConfig().max_range_m
    parts = [cylinder(0.1, 4.0, (-r + 0.1, y + 0.1, -0.05), label=80) for y in np.arange(42) - 21.0]
    parts += [
        cylinder(0.1, 4.0, (-r + 0.5, 23.1, -0.05), label=80),
        cylinder(0.15, 5.0, (10.0, 3.0, -0.05), label=80),
    ]
    poles = detect_poles(_scan(parts))
    assert len(poles) == 44
    assert min(np.hypot(p.x - 10.0, p.y - 3.0) for p in poles) < 0.1
