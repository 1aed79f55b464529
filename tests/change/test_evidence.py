"""Visibility-aware evidence: hits, rays through free space, and added/removed only where both saw."""

from __future__ import annotations

import numpy as np
import pytest

from poleimage.change.evidence import CylinderGrid, EvidenceConfig, Votes, cell_states, compare
from poleimage.errors import PoleImageError
from poleimage.segmentation.classes import FOLIAGE, STATIC, VEHICLE

SENSOR = np.array([-10.0, 0.1, 1.0])


def _grid() -> CylinderGrid:
    # base at the origin: cells of 0.2 m, x and y from -3 to 3 (30 each), z from 0.25 to 3.85 (18)
    return CylinderGrid.around((0.0, 0.0, 0.0))


def _wall(x: float, y: tuple[float, float], z: tuple[float, float], step: float = 0.02) -> np.ndarray:
    ys, zs = np.meshgrid(np.arange(*y, step), np.arange(*z, step))
    return np.stack([np.full(ys.size, x), ys.ravel(), zs.ravel()], axis=1)


def _panel(x_cell: int, n: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A board one cell thick facing the sensor: its returns (the centres of its n x n cells in column
    ``x_cell``, rows and layers around y = 0.1, z = 1.0) and its box (lower, upper corner)."""
    g = _grid()
    iy, iz = np.meshgrid(np.arange(n) + 15 - n // 2, np.arange(n) + 3 - n // 2, indexing="ij")
    cells = np.stack([np.full(iy.size, x_cell), iy.ravel(), iz.ravel()], axis=1)
    lo = g.lower + cells.min(axis=0) * 0.2
    return g.cell_centres(cells), lo, lo + np.array([1, n, n]) * 0.2


def _behind(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Which of the points a box hides from the sensor (their rays cross it)."""
    d = points - SENSOR
    t0, t1 = (lo - SENSOR) / d, (hi - SENSOR) / d
    return np.minimum(t0, t1).max(axis=1) < np.minimum(np.maximum(t0, t1).min(axis=1), 1.0)


def _scene(*panels: int) -> np.ndarray:
    """The far wall beyond the cylinder and boards in the given columns, as the sensor sees them."""
    far = _wall(5.0, (-1.5, 1.5), (0.3, 2.0))
    parts = []
    for col in panels:
        pts, lo, hi = _panel(col)
        far = far[~_behind(far, lo, hi)]
        parts.append(pts)
    return np.concatenate([*parts, far])


def _votes(grid: CylinderGrid, pts: np.ndarray, labels: np.ndarray | int = STATIC, scans: int = 2) -> Votes:
    lab = np.full(len(pts), labels, np.uint8) if isinstance(labels, int) else labels
    v = Votes.empty(grid.shape)
    for _ in range(scans):
        v += grid.votes(pts, lab, SENSOR)
    return v


def test_grid_shape_and_cylinder_follow_the_config() -> None:
    g = _grid()
    assert g.shape == (30, 30, 18)
    np.testing.assert_allclose(g.lower, [-3.0, -3.0, 0.25])
    np.testing.assert_allclose(g.upper, [3.0, 3.0, 3.85])
    assert g.inside[15, 15, 0] and not g.inside[0, 0, 0]  # the corner lies 4.1 m from the axis


def test_ray_through_the_cylinder_marks_every_cell_it_crosses_free_once() -> None:
    g = _grid()
    v = g.votes(np.array([[10.0, 0.1, 1.0]]), np.array([STATIC], np.uint8), SENSOR)
    # y = 0.1 is row 15, z = 1.0 is layer 3; the ray crosses x from -3 to 3: 30 cells, each once
    assert v.free.sum() == 30 and v.free.max() == 1
    assert v.free[:, 15, 3].sum() == 30
    assert v.hits.sum() == 0 and v.scans == 1


def test_ray_stops_short_of_its_return_which_is_a_hit() -> None:
    g = _grid()
    v = g.votes(np.array([[1.0, 0.1, 1.0]]), np.array([STATIC], np.uint8), SENSOR)
    assert v.hits[20, 15, 3] == 1 and v.hits.sum() == 1  # x = 1.0 is column 20
    assert v.free[:20, 15, 3].tolist() == [1] * 20 and v.free[20:, 15, 3].sum() == 0


def test_vehicle_returns_free_the_space_before_them_but_are_no_hits() -> None:
    g = _grid()
    v = g.votes(np.array([[1.0, 0.1, 1.0]]), np.array([VEHICLE], np.uint8), SENSOR)
    assert v.hits.sum() == 0 and v.foliage.sum() == 0 and v.free.sum() == 20


def test_returns_beyond_range_do_not_vote() -> None:
    g = CylinderGrid.around((0.0, 0.0, 0.0), EvidenceConfig(max_range_m=10.0))
    v = g.votes(np.array([[1.0, 0.1, 1.0]]), np.array([STATIC], np.uint8), SENSOR)  # 11 m away
    assert v.hits.sum() == 0 and v.free.sum() == 0


def test_labels_must_match_points() -> None:
    with pytest.raises(PoleImageError, match="2 labels for 1 points"):
        _grid().votes(np.zeros((1, 3)), np.zeros(2, np.uint8), SENSOR)


def test_object_in_space_the_reference_saw_free_is_added_with_its_volume() -> None:
    g = _grid()
    ref, cur = _votes(g, _scene()), _votes(g, _scene(20))  # a board 1.0-1.2 m ahead of the axis
    ev = compare(g, ref, cur)
    assert [r.kind for r in ev.regions] == ["added"]
    r = ev.regions[0]
    assert r.cells == 9
    assert r.volume_m3 == pytest.approx(9 * 0.008)
    assert ev.score == pytest.approx(0.072)
    assert (r.z_from_m, r.z_to_m) == pytest.approx((0.65, 1.25))
    assert r.distance_m == pytest.approx(np.hypot(1.1, 0.1))
    assert r.bearing_deg == pytest.approx(np.degrees(np.arctan2(0.1, 1.1)))
    # and the other way round it is removed
    back = compare(g, cur, ref)
    assert [x.kind for x in back.regions] == ["removed"] and back.regions[0].cells == 9


def test_space_hidden_behind_the_object_is_unknown_not_evidence() -> None:
    g = _grid()
    states = cell_states(_votes(g, _scene(20)), g)
    assert states.occupied[20, 14:17, 2:5].all()
    # behind the board no ray of the pass arrives: unknown, neither free nor occupied
    assert not states.seen[21:, 15, 3].any() and states.free[:20, 15, 3].all()


def test_nothing_is_said_where_the_pass_saw_nothing() -> None:
    g = _grid()
    ref = _votes(g, _scene(20))
    # a van parked between the sensor and the cylinder hides it: no ray of the pass enters
    van = _votes(g, _wall(-4.0, (-2.0, 2.0), (0.3, 2.2)), VEHICLE)
    ev = compare(g, ref, van)
    assert ev.regions == () and ev.score == 0.0
    assert ev.compared == 0.0 and ev.unknown == 1.0


def test_unchanged_pass_raises_nothing() -> None:
    g = _grid()
    ev = compare(g, _votes(g, _scene(20)), _votes(g, _scene(20)))
    assert ev.regions == () and ev.score == 0.0 and ev.compared > 0.0


def test_foliage_is_never_added_but_counted_apart() -> None:
    g = _grid()
    scene = _scene(20)
    labels = np.full(len(scene), STATIC, np.uint8)
    labels[:9] = FOLIAGE  # the board is a bush
    cur = _votes(g, scene, labels)
    ev = compare(g, _votes(g, _scene()), cur)
    assert ev.regions == ()
    assert ev.foliage_changed_m3 == pytest.approx(9 * 0.008)
    states = cell_states(cur, g)
    assert states.foliage.sum() == 9 and not (states.foliage & states.occupied).any()


def test_a_surface_seen_a_cell_off_is_no_evidence() -> None:
    g = _grid()
    assert compare(g, _votes(g, _scene(20)), _votes(g, _scene(21))).regions == ()


def test_a_small_region_is_dropped() -> None:
    g = CylinderGrid.around((0.0, 0.0, 0.0), EvidenceConfig(min_region_cells=10))
    assert compare(g, _votes(g, _scene()), _votes(g, _scene(20))).regions == ()


def test_votes_of_other_grids_do_not_add() -> None:
    v = Votes.empty((2, 2, 2))
    with pytest.raises(PoleImageError, match="do not add"):
        v += Votes.empty((3, 2, 2))
