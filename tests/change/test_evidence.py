"""Visibility-aware evidence: hits, cells seen through, and added/removed only where both saw."""

from __future__ import annotations

import numpy as np
import pytest

from poleimage.change.evidence import CylinderGrid, EvidenceConfig, ScanView, Votes, cell_states, compare
from poleimage.change.scorer import VolumeScorer
from poleimage.errors import PoleImageError
from poleimage.segmentation.classes import FOLIAGE, STATIC, VEHICLE
from poleimage.segmentation.range_image import ProjectionConfig

SENSOR = np.array([-10.0, 0.1, 1.0])
POSE = np.eye(4)
POSE[:3, 3] = SENSOR
# lasers every 0.25 degrees from -10 to +10, 4096 columns: finer than a cell anywhere in the cylinder
IMAGE = ProjectionConfig(elevations_deg=tuple(np.arange(-10.0, 10.001, 0.25).tolist()), cols=4096)


def _grid(**kw: float) -> CylinderGrid:
    # base at the origin: cells of 0.2 m, x and y from -3 to 3 (30 each), z from 0.25 to 3.85 (18)
    return CylinderGrid.around((0.0, 0.0, 0.0), EvidenceConfig(**kw))


def _wall(x: float, y: tuple[float, float], z: tuple[float, float], step: float = 0.02) -> np.ndarray:
    ys, zs = np.meshgrid(np.arange(*y, step), np.arange(*z, step))
    return np.stack([np.full(ys.size, x), ys.ravel(), zs.ravel()], axis=1)


def _panel(x_cell: int, n: int = 3) -> np.ndarray:
    """A board one cell thick facing the sensor: returns on the face of its n x n cells of column
    ``x_cell`` (rows and layers around y = 0.1, z = 1.0), 4 cm apart."""
    g = _grid()
    x = g.lower[0] + x_cell * 0.2 + 0.01
    y0, z0 = g.lower[1] + (15 - n // 2) * 0.2, g.lower[2] + (3 - n // 2) * 0.2
    return _wall(x, (y0 + 0.01, y0 + n * 0.2), (z0 + 0.01, z0 + n * 0.2), step=0.04)


def _scene(*panels: int) -> np.ndarray:
    """The far wall beyond the cylinder (x = 5) and boards in the given columns."""
    return np.concatenate([*[_panel(c) for c in panels], _wall(5.0, (-2.0, 2.2), (0.3, 2.0))])


def _votes(grid: CylinderGrid, world: np.ndarray, labels: np.ndarray | int = STATIC, scans: int = 2) -> Votes:
    lab = np.full(len(world), labels, np.uint8) if isinstance(labels, int) else labels
    v = Votes.empty(grid.shape)
    for _ in range(scans):
        v += grid.votes(ScanView.of_scan(world - SENSOR, lab, POSE, IMAGE))
    return v


def test_grid_shape_and_cylinder_follow_the_config() -> None:
    g = _grid()
    assert g.shape == (30, 30, 18)
    np.testing.assert_allclose(g.lower, [-3.0, -3.0, 0.25])
    np.testing.assert_allclose(g.upper, [3.0, 3.0, 3.85])
    assert g.inside[15, 15, 0] and not g.inside[0, 0, 0]  # the corner lies 4.1 m from the axis
    flat, centres = g.cells_inside
    assert len(flat) == int(g.inside.sum()) and centres.shape == (len(flat), 3)


def test_a_wall_behind_the_cylinder_frees_every_cell_in_front_of_it_once_per_scan() -> None:
    g = _grid()
    v = _votes(g, _wall(5.0, (-2.0, 2.2), (0.3, 2.0)), scans=3)
    assert v.scans == 3 and v.hits.sum() == 0
    # the row of cells on the line of sight (y = 0.1: row 15; z 0.85-1.05: layer 3), all 30 inside
    assert v.free[:, 15, 3].tolist() == [3] * 30


def test_a_board_is_hit_once_per_scan_and_hides_what_lies_behind_it() -> None:
    g = _grid()
    v = _votes(g, _scene(20))
    assert (v.hits[20, 14:17, 2:5] == 2).all() and v.hits.sum() == 18
    # in front of the board: free up to the cell next to it (its centre 0.2 m short: within the margin)
    assert v.free[:19, 15, 3].tolist() == [2] * 19
    assert v.free[19:, 15, 3].sum() == 0  # the board's own cells are hit, those behind it unseen
    states = cell_states(v, g)
    assert states.occupied[20, 14:17, 2:5].all() and not states.seen[21:, 15, 3].any()


def test_vehicle_returns_free_the_space_before_them_but_are_no_hits() -> None:
    g = _grid()
    v = _votes(g, _scene(20), VEHICLE)
    assert v.hits.sum() == 0 and v.foliage.sum() == 0
    assert v.free[:19, 15, 3].tolist() == [2] * 19 and v.free[20, 15, 3] == 0


def test_a_cell_is_doubted_where_most_of_its_static_returns_were_doubted() -> None:
    g = _grid()
    world = _scene(20)
    x = world[:, 0] - g.lower[0]
    board = (x >= 20 * 0.2) & (x < 21 * 0.2)
    # every return of the board's lower rows doubted, a third of the returns in its top row
    cell_z = np.floor((world[:, 2] - g.lower[2]) / 0.2).astype(int)
    third = np.arange(len(world)) % 3 == 0
    doubted = board & ((cell_z < 4) | third)
    lab = np.full(len(world), STATIC, np.uint8)
    v = Votes.empty(g.shape)
    for _ in range(2):
        v += g.votes(ScanView.of_scan(world - SENSOR, lab, POSE, IMAGE, doubted=doubted))
    assert (v.doubted[20, 14:17, 2:4] == 2).all() and (v.doubted[20, 14:17, 4] == 0).all()
    assert v.doubted.sum() == 12 and (v.hits == _votes(g, world).hits).all()  # the hits as they were
    # a vehicle's returns are no hits, so never doubted ones
    veh = np.full(len(world), VEHICLE, np.uint8)
    assert g.votes(ScanView.of_scan(world - SENSOR, veh, POSE, IMAGE, doubted=board)).doubted.sum() == 0
    with pytest.raises(PoleImageError, match="labels for"):
        ScanView.of_scan(world - SENSOR, lab, POSE, IMAGE, doubted=board[:-1])


def test_cells_beyond_the_field_of_view_or_range_get_no_vote() -> None:
    g = _grid()
    # a wall high behind the cylinder: the top layers lie above the highest laser (+10 deg from 1 m up
    # is 2.76 m at the far side of the cylinder, 10 m off)
    v = _votes(g, _wall(5.0, (-2.0, 2.2), (0.3, 6.0)))
    assert v.free[29, 15, 17] == 0 and v.free[29, 15, 3] == 2
    lab = np.zeros(len(_scene(20)), np.uint8)
    view = ScanView.of_scan(_scene(20) - SENSOR, lab, POSE, IMAGE, max_range_m=8.0)
    assert len(view.points) == 0  # the board lies 11 m away, the wall 15 m
    near = g.votes(view)
    assert near.hits.sum() == 0
    # only the five cells within 8 m of the sensor (x -3.0 to -2.0) are seen through
    assert near.free[:5, 15, 3].tolist() == [1] * 5 and near.free[5:, 15, 3].sum() == 0


def test_labels_must_match_points_and_sensors_be_known() -> None:
    with pytest.raises(PoleImageError, match="2 labels for 1 points"):
        ScanView.of_scan(np.ones((1, 3)), np.zeros(2, np.uint8), POSE)
    with pytest.raises(PoleImageError, match="no profile for sensor 'HDL-65E'"):
        ScanView.of_scan(np.ones((1, 3)), np.zeros(1, np.uint8), POSE, "HDL-65E")


def test_object_in_space_the_reference_saw_free_is_added_with_its_volume() -> None:
    g = _grid()
    ref, cur = _votes(g, _scene()), _votes(g, _scene(20))  # a board 1.0-1.2 m ahead of the axis
    ev = compare(g, ref, cur, 8.0, VolumeScorer())
    assert [r.kind for r in ev.regions] == ["added"]
    r = ev.regions[0]
    assert r.cells == 9
    assert r.volume_m3 == pytest.approx(9 * 0.008)
    assert ev.score == pytest.approx(0.072)  # the volume scorer's score: the largest region's volume
    assert (r.z_from_m, r.z_to_m) == pytest.approx((0.65, 1.25))
    assert r.distance_m == pytest.approx(np.hypot(1.1, 0.1))
    assert r.bearing_deg == pytest.approx(np.degrees(np.arctan2(0.1, 1.1)))
    # and the other way round it is removed
    back = compare(g, cur, ref, 8.0)
    assert [x.kind for x in back.regions] == ["removed"] and back.regions[0].cells == 9


def test_nothing_is_said_where_the_pass_saw_nothing() -> None:
    g = _grid()
    ref = _votes(g, _scene(20))
    # a van parked between the sensor and the cylinder hides it: no pixel of the pass sees into it
    van = _votes(g, _wall(-4.0, (-5.0, 5.0), (0.3, 2.5)), VEHICLE)
    ev = compare(g, ref, van, 8.0)
    assert ev.regions == () and ev.score == 0.0
    assert ev.compared == 0.0 and ev.unknown == 1.0


def test_unchanged_pass_raises_nothing() -> None:
    g = _grid()
    ev = compare(g, _votes(g, _scene(20)), _votes(g, _scene(20)), 8.0)
    assert ev.regions == () and ev.score == 0.0 and ev.compared > 0.0


def test_foliage_is_never_added_but_counted_apart() -> None:
    g = _grid()
    scene = _scene(20)
    labels = np.full(len(scene), STATIC, np.uint8)
    labels[: len(_panel(20))] = FOLIAGE  # the board is a bush
    cur = _votes(g, scene, labels)
    ev = compare(g, _votes(g, _scene()), cur, 8.0)
    assert ev.regions == ()
    assert ev.foliage_changed_m3 == pytest.approx(9 * 0.008)
    states = cell_states(cur, g)
    assert states.foliage.sum() == 9 and not (states.foliage & states.occupied).any()


def test_a_surface_seen_a_cell_off_is_no_evidence() -> None:
    g = _grid()
    assert compare(g, _votes(g, _scene(20)), _votes(g, _scene(21)), 8.0).regions == ()


def test_a_small_region_is_dropped() -> None:
    g = _grid(min_region_cells=10)
    assert compare(g, _votes(g, _scene()), _votes(g, _scene(20)), 8.0).regions == ()


def test_votes_of_other_grids_do_not_add() -> None:
    v = Votes.empty((2, 2, 2))
    with pytest.raises(PoleImageError, match="do not add"):
        v += Votes.empty((3, 2, 2))


def test_a_cell_the_segmenter_calls_a_vehicle_in_enough_scans_is_no_hit() -> None:
    g = _grid()
    scene = _scene(20)
    car = np.full(len(scene), STATIC, np.uint8)
    car[: len(_panel(20))] = VEHICLE
    # the board is static in three scans and a vehicle in one: 1 of 4 votes, under the 0.3 share
    votes = _votes(g, scene, scans=3)
    votes += _votes(g, scene, car, scans=1)
    assert (votes.hits[20, 14:17, 2:5] == 3).all() and (votes.movable[20, 14:17, 2:5] == 1).all()
    assert cell_states(votes, g).occupied[20, 14:17, 2:5].all()
    # a vehicle in two of four: half its votes, so it is something that moves, not a change
    votes = _votes(g, scene, scans=2)
    votes += _votes(g, scene, car, scans=2)
    assert not cell_states(votes, g).occupied[20].any()
    assert compare(g, _votes(g, _scene()), votes, 8.0).regions == ()


def test_votes_do_not_depend_on_which_way_the_sensor_faces() -> None:
    g = _grid()
    world = _scene(20)
    lab = np.zeros(len(world), np.uint8)
    plain = g.votes(ScanView.of_scan(world - SENSOR, lab, POSE, IMAGE))
    for yaw in (60.0, 180.0, -120.0):
        c, s = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
        pose = POSE.copy()
        pose[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        local = (world - SENSOR) @ pose[:3, :3]  # the same returns, seen by a sensor turned by yaw
        turned = g.votes(ScanView.of_scan(local, lab, pose, IMAGE))
        assert (turned.hits == plain.hits).all()
        # the same cells seen through, but for a few on pixel boundaries
        assert (turned.free != plain.free).sum() <= 0.03 * plain.free.sum()
        assert turned.free[:19, 15, 3].tolist() == [1] * 19


def test_a_cell_that_held_a_vehicle_is_neither_occupied_nor_free() -> None:
    g = _grid()
    v = Votes.empty(g.shape)
    v.hits[20, 15, 3], v.movable[20, 15, 3], v.free[20, 15, 3] = 10, 10, 2
    v.scans = 22
    states = cell_states(v, g)
    assert not states.occupied[20, 15, 3] and not states.free[20, 15, 3] and not states.seen[20, 15, 3]
    v.movable[20, 15, 3] = 2  # 2 of 12 votes: under the share, the static hits stand
    assert cell_states(v, g).occupied[20, 15, 3]


def _cast(elevations: np.ndarray, top: float) -> np.ndarray:
    """Returns of a sensor at SENSOR firing ``elevations`` (degrees) every 0.05 degrees of azimuth within
    +-25 degrees of +x: on a wall across x = -2 (8 m ahead, 0.3 m to ``top`` high, 6 m wide), else on the
    far wall across x = 5 (0.3 to 3.8 m high, 12 m wide)."""
    e, a = np.meshgrid(np.radians(elevations), np.radians(np.arange(-25.0, 25.0, 0.05)), indexing="ij")
    d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)
    out = []
    for x, zmax, half in ((-2.0, top, 3.0), (5.0, 3.8, 6.0)):
        t = (x - SENSOR[0]) / d[:, 0]
        hit = SENSOR + t[:, None] * d
        ok = (hit[:, 2] >= 0.3) & (hit[:, 2] <= zmax) & (np.abs(hit[:, 1]) <= half)
        out.append(hit[ok])
        d = d[~ok]
    return np.concatenate(out)


def test_cells_just_inside_a_shadow_are_not_seen_through() -> None:
    # lasers 2 degrees apart (a VLP-16's spacing) at odd degrees; a wall 8 m ahead whose top edge lies at
    # 2.5 degrees: the cells between 2 and 2.5 degrees behind it are hidden, yet their centres belong to
    # the 3-degree laser, which passes over the wall
    lasers = np.arange(-15.0, 15.001, 2.0)
    image = ProjectionConfig(elevations_deg=tuple(lasers.tolist()), cols=7200)
    g = _grid()
    world = _cast(lasers, 1.0 + 8.0 * np.tan(np.radians(2.5)))
    v = g.votes(ScanView.of_scan(world - SENSOR, np.zeros(len(world), np.uint8), POSE, image))
    flat, centres = g.cells_inside
    local = centres - SENSOR
    elev = np.degrees(np.arctan2(local[:, 2], np.hypot(local[:, 0], local[:, 1])))
    behind = (local[:, 0] > 8.3) & (np.abs(np.degrees(np.arctan2(local[:, 1], local[:, 0]))) < 15.0)
    hidden = behind & (elev > 2.0) & (elev < 2.5)
    assert hidden.sum() > 20
    assert v.free.reshape(-1)[flat[hidden]].sum() == 0
    # above the laser band over the edge, the far wall is seen through to
    clear = behind & (elev > 4.0) & (elev < 9.0)  # the far wall's top is at 10.6 degrees
    assert v.free.reshape(-1)[flat[clear]].mean() > 0.9


def test_a_cell_holding_a_return_is_never_seen_through_in_that_scan() -> None:
    g = _grid()
    # one return at a corner of cell (20, 15, 3): the cell's centre looks past it onto the far wall
    speck = np.array([[1.19, 0.19, 1.04]])
    v = _votes(g, np.concatenate([speck, _wall(5.0, (-2.0, 2.2), (0.3, 2.0))]), scans=1)
    assert v.hits[20, 15, 3] == 1 and v.free[20, 15, 3] == 0
    assert v.free[21, 15, 3] == 1  # the cell behind it is seen through


def test_a_finer_range_image_gives_the_sight_of_the_evidence_columns() -> None:
    from poleimage.change.evidence import SIGHT_COLS, RangeView
    from poleimage.segmentation.range_image import project

    rng = np.random.default_rng(4)
    pts = rng.uniform(-30.0, 30.0, size=(20000, 3))
    pts[:, 2] = rng.uniform(-2.0, 0.5, size=len(pts))
    lasers = tuple(np.linspace(-24.0, 2.0, 64).tolist())
    fine = ProjectionConfig(elevations_deg=lasers, cols=2 * SIGHT_COLS)
    coarse = ProjectionConfig(elevations_deg=lasers, cols=SIGHT_COLS)
    got = RangeView.of_nearest(fine, project(pts, fine).nearest_range(), 25.0, cols=SIGHT_COLS)
    want = RangeView.of_points(pts, coarse, 25.0)
    assert got.image == want.image
    np.testing.assert_array_equal(got.nearest, want.nearest)


def test_the_sight_takes_the_nearest_of_each_pixel_and_those_above_and_below() -> None:
    from poleimage.change.evidence import RangeView

    inf = np.inf
    a = np.array([[5.0, inf, 9.0, 2.0], [7.0, inf, 1.0, 8.0], [6.0, 4.0, inf, inf], [inf, inf, 3.0, 9.0]])
    nearest = np.concatenate([a, a[:, ::-1]], axis=1).astype(np.float32)  # (4, 8): the grid's fewest columns
    grid = ProjectionConfig(elevations_deg=(-10.0, -5.0, 0.0, 2.0), cols=8)
    # by hand: each pixel and the rows above and below it; the edge rows have one neighbour each
    b = np.array([[5.0, inf, 1.0, 2.0], [5.0, 4.0, 1.0, 2.0], [6.0, 4.0, 1.0, 8.0], [6.0, 4.0, 3.0, 9.0]])
    got = RangeView.of_nearest(grid, nearest, 25.0)
    np.testing.assert_array_equal(got.nearest, np.concatenate([b, b[:, ::-1]], axis=1))
    assert got.nearest.dtype == np.float32 and got.image.cols == 8
    # pairs of columns joined: the nearer of each pair first (5 2 2 5, 7 1 1 7, 4 - - 4, - 3 3 -), then rows
    joined = RangeView.of_nearest(grid, nearest, 25.0, cols=4)
    assert joined.image.cols == 4
    want = [[5.0, 1.0, 1.0, 5.0], [4.0, 1.0, 1.0, 4.0], [4.0, 1.0, 1.0, 4.0], [4.0, 3.0, 3.0, 4.0]]
    np.testing.assert_array_equal(joined.nearest, np.array(want, np.float32))
    # a NaN pixel (from a NaN return) leaves its neighbours as they are; itself takes theirs
    column = np.full((4, 8), np.inf, np.float32)
    column[:, 0] = [3.0, np.nan, 5.0, np.inf]
    first = RangeView.of_nearest(grid, column, 25.0).nearest[:, 0]
    np.testing.assert_array_equal(first, np.array([3.0, 3.0, 5.0, 5.0], np.float32))
