"""A large map: the prior's region and the descriptor search find the same poles as a search of the whole
map, and the matches index the whole map."""

from __future__ import annotations

import numpy as np
import pytest

from poleimage.matching import MapPoles, pose_from_xyyaw
from poleimage.matching.large import LargeMap


@pytest.fixture(scope="module")
def big() -> LargeMap:
    rng = np.random.default_rng(3)
    n = 20_000
    xy = rng.uniform(0, 3000, (n, 2))
    desc = rng.normal(size=(n, 128)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    desc[::50] = np.nan  # some poles have no descriptor yet
    return LargeMap(MapPoles(np.arange(n, dtype=np.int64) + 1000, xy, np.zeros(n), desc))


def _scan(lm: LargeMap, x: float, y: float, yaw: float, seed: int) -> tuple[np.ndarray, ...]:
    """Detections of the map poles within 25 m of (x, y), sensor frame, a little noise."""
    rng = np.random.default_rng(seed)
    pose = pose_from_xyyaw(x, y, 0.0, yaw)
    rows = np.flatnonzero(np.hypot(*(lm.poles.xy - (x, y)).T) < 25.0)
    rows = rows[~np.isnan(lm.poles.descriptors[rows]).any(axis=1)]
    world = lm.poles.xy[rows] + rng.normal(0, 0.03, (len(rows), 2))
    local = (world - pose[:2, 3]) @ pose[:2, :2]
    desc = lm.poles.descriptors[rows] + rng.normal(0, 0.02, (len(rows), 128)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    return pose, rows, local, np.zeros(len(rows)), desc.astype(np.float32)


def test_with_a_prior_the_region_around_it_is_searched(big: LargeMap) -> None:
    pose, rows, xy, z, desc = _scan(big, 1500.0, 1200.0, 0.7, 1)
    assert len(rows) >= 3
    prior = pose.copy()
    prior[:2, 3] += (0.8, -0.5)
    found = big.identify_with_prior(xy, z, desc, prior, 1.0, 2.0)
    assert np.array_equal(found.match, rows)  # rows of the whole map
    assert found.pose is not None
    assert np.hypot(*(found.pose[:2, 3] - pose[:2, 3])) < 0.1


def test_without_a_prior_descriptor_neighbours_find_the_place(big: LargeMap) -> None:
    for k, (x, y) in enumerate([(400.0, 2600.0), (2200.0, 900.0)]):
        pose, rows, xy, z, desc = _scan(big, x, y, -2.0, 10 + k)
        if len(rows) < 3:
            continue
        found = big.identify_without_prior(xy, z, desc)
        assert found.source == "estimated"
        assert np.array_equal(found.match, rows)
        assert found.pose is not None
        assert np.hypot(*(found.pose[:2, 3] - pose[:2, 3])) < 0.1


def test_approximate_neighbours_agree_with_the_exact_ones(big: LargeMap) -> None:
    rows = np.arange(1, 4000, 37)
    rows = rows[~np.isnan(big.poles.descriptors[rows]).any(axis=1)]
    approx, exact = (
        big.neighbours(big.poles.descriptors[rows], 25),
        big.exact_neighbours(big.poles.descriptors[rows], 25),
    )
    assert np.array_equal(approx[:, 0], rows) and np.array_equal(exact[:, 0], rows)
    # unstructured random vectors are the hardest case of a graph search (``bench map`` measures the real)
    recall = np.mean([len(set(a) & set(e)) / 25 for a, e in zip(approx, exact, strict=True)])
    assert recall >= 0.95
    assert big.nbytes() > big.poles.descriptors.nbytes


def test_a_map_without_descriptors_or_queries_without_them_find_nothing_by_descriptor() -> None:
    rng = np.random.default_rng(4)
    xy = rng.uniform(0, 500, (300, 2))
    bare = LargeMap(
        MapPoles(np.arange(300, dtype=np.int64), xy, np.zeros(300), np.full((300, 128), np.nan, np.float32))
    )
    desc = rng.normal(size=(5, 128)).astype(np.float32)
    assert (bare.neighbours(desc, 25) == -1).all()
    assert bare.exact_neighbours(desc, 25).shape == (5, 0)
    found = bare.identify_without_prior(
        xy[:5] - xy[0], np.zeros(5), desc / np.linalg.norm(desc, axis=1)[:, None]
    )
    assert found.pose is None and (found.match == -1).all()
    assert len(bare.near(np.zeros((0, 2)), 10.0)) == 0


def test_queries_without_usable_descriptors_claim_no_place(big: LargeMap) -> None:
    _pose, _rows, xy, z, desc = _scan(big, 1500.0, 1200.0, 0.7, 1)
    desc[:] = np.nan
    found = big.identify_without_prior(xy, z, desc)
    assert found.pose is None and (found.match == -1).all()
