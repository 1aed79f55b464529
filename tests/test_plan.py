"""The plan view's arithmetic (poleimage.plan): a scan's cells, the pixels they count in, the pictures."""

from __future__ import annotations

import numpy as np
import pytest

from poleimage.plan import (
    GROUND,
    KINDS,
    MAX_COUNT,
    STRUCTURE,
    TILE_PX,
    TREE,
    PlanError,
    PlanPoints,
    accumulate,
    cell_m,
    empty_tile,
    pack_tile,
    render,
    scan_plan,
    tile_bounds,
    tile_m,
    unpack_tile,
)
from poleimage.segmentation import FOLIAGE, PERSON, STATIC, VEHICLE


def test_scan_plan_keeps_one_cell_per_kind_and_drops_movers_and_the_far() -> None:
    pts = np.array(
        [
            [0.05, 0.05, -1.7, 0],  # ground, cell (0, 0)
            [0.20, 0.10, -1.7, 0],  # ground, the same cell
            [0.20, 0.10, 1.0, 0],  # a wall's return above it: the same cell, another kind
            [-0.30, 1.10, 2.0, 0],  # a tree's, cell (-2, 4)
            [3.00, 0.00, 0.5, 0],  # on a car: left out
            [0.00, 3.00, 0.5, 0],  # on a person: left out
            [9.00, 0.00, 0.5, 0],  # beyond the range
            [1e6, -1e6, 0.5, 0],  # far beyond: no cell, no overflow
        ],
        np.float32,
    )
    ground = np.array([1, 1, 0, 0, 0, 0, 0, 0], bool)
    labels = np.array([STATIC, STATIC, STATIC, FOLIAGE, VEHICLE, PERSON, STATIC, STATIC], np.uint8)
    plan = scan_plan(pts, ground, labels, max_range_m=5.0)
    got = sorted(zip(plan.kind.tolist(), plan.xy.tolist(), strict=True))
    assert got == [(GROUND, [0.125, 0.125]), (STRUCTURE, [0.125, 0.125]), (TREE, [-0.375, 1.125])]


def test_scan_plan_refuses_flags_of_another_length() -> None:
    with pytest.raises(PlanError, match="3 points, 2 ground flags and 3 labels"):
        scan_plan(np.zeros((3, 4), np.float32), np.zeros(2, bool), np.zeros(3, np.uint8), 5.0)


def test_to_world_turns_and_moves_the_cells() -> None:
    pose = np.eye(4)
    pose[:2, :2] = [[0.0, -1.0], [1.0, 0.0]]  # heading +90 degrees
    pose[:2, 3] = [10.0, 20.0]
    plan = PlanPoints(np.array([[1.0, 0.0], [0.0, 2.0]], np.float32), np.array([GROUND, TREE], np.uint8))
    assert plan.to_world(pose).tolist() == [[10.0, 21.0], [8.0, 20.0]]


def test_levels_and_tiles() -> None:
    assert [cell_m(k) for k in range(3)] == [0.5, 4.0, 32.0]
    assert [tile_m(k) for k in range(3)] == [128.0, 1024.0, 8192.0]
    assert tile_bounds(1, -1, 2) == (-1024.0, 2048.0, 0.0, 3072.0)
    with pytest.raises(PlanError, match="plan level 3 does not exist"):
        cell_m(3)


def test_accumulate_counts_a_pixel_once_per_scan_and_kind() -> None:
    tiles: dict[tuple[int, int], np.ndarray] = {}
    xy = np.array([[0.1, 0.1], [0.3, 0.2], [0.3, 0.2], [-0.1, 0.0], [1.2, 127.9]])
    kind = np.array([GROUND, GROUND, STRUCTURE, GROUND, TREE], np.uint8)
    assert accumulate(tiles, xy, kind, 0) == {(0, 0), (-1, 0)}
    a, b = tiles[(0, 0)], tiles[(-1, 0)]
    # y grows up the tile: row 0 is its top
    assert a[GROUND, TILE_PX - 1, 0] == 1 and a[STRUCTURE, TILE_PX - 1, 0] == 1 and a[TREE, 0, 2] == 1
    assert int(a.sum()) == 3
    assert b[GROUND, TILE_PX - 1, TILE_PX - 1] == 1 and int(b.sum()) == 1
    accumulate(tiles, xy[:1], kind[:1], 0)  # a second scan
    assert a[GROUND, TILE_PX - 1, 0] == 2
    coarse: dict[tuple[int, int], np.ndarray] = {}
    accumulate(coarse, np.array([[5.0, 0.0], [7.9, 3.9]]), np.array([GROUND, GROUND], np.uint8), 1)
    assert coarse[(0, 0)][GROUND, TILE_PX - 1, 1] == 1 and int(coarse[(0, 0)].sum()) == 1


def test_accumulate_saturates_instead_of_wrapping() -> None:
    full = empty_tile()
    full[GROUND, TILE_PX - 1, 0] = MAX_COUNT
    tiles = {(0, 0): full}
    accumulate(tiles, np.array([[0.1, 0.1]]), np.array([GROUND], np.uint8), 0)
    assert full[GROUND, TILE_PX - 1, 0] == MAX_COUNT


def test_pack_and_unpack_give_the_counts_back() -> None:
    counts = empty_tile()
    counts[TREE, 3, 4] = 7
    counts[GROUND, 255, 0] = 255
    back = unpack_tile(pack_tile(counts))
    assert back.dtype == np.uint8 and np.array_equal(back, counts)
    assert len(pack_tile(counts)) < 2000  # an almost empty tile is small
    with pytest.raises(PlanError, match="a plan tile of 6 bytes"):
        import zlib

        unpack_tile(zlib.compress(b"\0" * 6))


def test_render_draws_ground_pale_structure_dark_and_the_unseen_clear() -> None:
    counts = empty_tile()
    counts[GROUND, 0, 0] = 1  # the ground once
    counts[STRUCTURE, 0, 1] = 7  # a wall seven scans saw: full ink
    counts[TREE, 0, 2] = 1  # a tree once: a third of the way from nothing
    img = render(counts)
    assert img.shape == (TILE_PX, TILE_PX, 4) and img.dtype == np.uint8
    assert img[0, 0].tolist() == [222, 222, 218, 200]
    assert img[0, 1].tolist() == [70, 74, 82, 255]
    # a seen pixel's pale grey blended a third of the way to green (96, 160, 96)
    assert img[0, 2].tolist() == [222 - 42, round(222 - 62 / 3), round(218 - 122 / 3), 255]
    assert img[5, 5].tolist()[3] == 0
    with pytest.raises(PlanError, match="plan counts of shape"):
        render(np.zeros((KINDS, 4, 4), np.uint8))
