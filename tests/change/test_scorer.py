"""The change scorer: the features it reads of a region, its fit, its file, and the shipped one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from poleimage.change.evidence import CylinderGrid, Votes, compare
from poleimage.change.scorer import (
    FEATURES,
    TRAINED_FEATURES,
    RegionScorer,
    ScorerError,
    VolumeScorer,
    region_features,
)
from poleimage.errors import PoleImageError

GRID = CylinderGrid.around((0.0, 0.0, 0.0))  # 30 x 30 x 18 cells of 0.2 m
BOX = (slice(20, 23), slice(14, 17), slice(2, 5))  # 27 cells, 1.3 m from the axis, 0.65-1.25 m up


def _seen_free(scans: int) -> Votes:
    v = Votes.empty(GRID.shape)
    v.free[GRID.inside] = scans
    v.scans = scans
    return v


def _with_box(scans: int) -> Votes:
    v = _seen_free(scans)
    v.free[BOX] = 0
    v.hits[BOX] = scans
    return v


def test_the_features_of_an_added_box() -> None:
    ref, cur = _seen_free(4), _with_box(2)
    cur.movable[20, 12, 3] = 2  # a vehicle vote two cells beside the box: near it
    cur.movable[20, 10, 3] = 5  # four cells away: not near
    (region,) = compare(GRID, ref, cur, 6.0, VolumeScorer()).regions
    f = dict(zip(FEATURES, region.features, strict=True))
    assert f["log_cells"] == pytest.approx(np.log(27)) and f["added"] == 1.0
    assert (f["z_from_m"], f["z_to_m"]) == pytest.approx((0.65, 1.25))
    assert f["distance_m"] == pytest.approx(np.hypot(1.3, 0.1))
    assert (f["extent_x_m"], f["extent_y_m"], f["extent_z_m"]) == pytest.approx((0.6, 0.6, 0.6))
    assert f["hit_share"] == 1.0 and f["hits_per_scan"] == 1.0  # every scan of the pass hit every cell
    assert f["free_per_scan"] == 1.0  # every scan of the reference saw through every cell
    assert f["movable_near_occupied"] == pytest.approx(np.log1p(2 / 2))
    assert f["movable_near_free"] == 0.0
    assert (f["log_scans_occupied"], f["log_scans_free"]) == pytest.approx((np.log1p(2), np.log1p(4)))
    assert f["log_nearest_m"] == pytest.approx(np.log1p(6.0))
    # the same votes the other way round: removed, read from the side that holds it (now the reference)
    # and the side that saw it free (now the pass), every feature but the kind the same
    (back,) = compare(GRID, cur, ref, 6.0, VolumeScorer()).regions
    b = dict(zip(FEATURES, back.features, strict=True))
    assert back.kind == "removed" and b["added"] == 0.0
    assert {k: v for k, v in b.items() if k != "added"} == {k: v for k, v in f.items() if k != "added"}


def test_region_features_need_cells() -> None:
    with pytest.raises(ScorerError, match="needs cells"):
        region_features(np.zeros((0, 3), np.intp), True, 0.2, 0, 1, 1, _seen_free(1), _seen_free(1), 5.0)


def test_the_volume_scorer_scores_the_volume_and_regions_are_ordered_by_score() -> None:
    ev = compare(GRID, _seen_free(3), _with_box(3), 6.0, VolumeScorer())
    assert ev.score == pytest.approx(27 * 0.008) and ev.scorer == "volume"
    assert ev.regions[0].score == ev.score
    with pytest.raises(PoleImageError, match="nearest range must be a distance"):
        compare(GRID, _seen_free(3), _with_box(3), float("inf"))


def _separable(n: int = 400, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, len(FEATURES)))
    y = (x[:, 0] - 0.5 * x[:, 11] + 0.1 * rng.normal(size=n)) > 0
    return x * 2.0 + 1.0, y  # not standardised: the fit standardises


def test_the_fit_learns_which_features_tell() -> None:
    x, y = _separable()
    s = RegionScorer.fit(x, y)
    w = dict(s.explain())
    assert w["log_cells"] > 1.0 and w["movable_near_occupied"] < -0.5
    assert max(abs(w[n]) for n in s.features if n not in ("log_cells", "movable_near_occupied")) < 0.5
    p = s.score(x, np.zeros(len(x)))
    assert ((p > 0.5) == y).mean() > 0.9 and np.all((p > 0) & (p < 1))
    # by default it fits all features but the doubted share, and reads only those of the table it is given
    assert s.features == TRAINED_FEATURES and "doubted_share" not in s.features
    k = FEATURES.index("doubted_share")
    shuffled = x.copy()
    shuffled[:, k] = np.random.default_rng(1).permutation(shuffled[:, k]) * 100.0
    assert np.array_equal(s.score(shuffled, np.zeros(len(x))), p)
    every = RegionScorer.fit(x, y, features=FEATURES)
    assert every.features == FEATURES and "doubted_share" in dict(every.explain())
    assert not np.array_equal(every.score(shuffled, np.zeros(len(x))), every.score(x, np.zeros(len(x))))
    with pytest.raises(ScorerError, match="this version computes"):
        RegionScorer.fit(x, y, features=("log_cells", "size"))
    with pytest.raises(ScorerError, match="in the order"):
        RegionScorer.fit(x, y, features=("added", "log_cells"))
    with pytest.raises(ScorerError, match="both labels"):
        RegionScorer.fit(x, np.zeros(len(x), bool))
    with pytest.raises(ScorerError, match="do not fit"):
        RegionScorer.fit(x[:, :3], y)


def test_a_scorer_file_round_trips_and_a_foreign_one_is_refused(tmp_path: Path) -> None:
    x, y = _separable()
    s = RegionScorer.fit(x, y).with_threshold(0.7)
    path = tmp_path / "scorer.json"
    s.save(path)
    back = RegionScorer.load(path)
    assert back.version == s.version and back.default_threshold == 0.7
    # the fit keeps the numbers as stored: the loaded scorer scores exactly as the fitted one, so that a
    # threshold set on the fitted one's scores (the default) holds for the file
    assert np.array_equal(back.score(x, np.zeros(len(x))), s.score(x, np.zeros(len(x))))
    assert RegionScorer.fit(x, ~y).version != s.version  # the version names the numbers
    doc = json.loads(path.read_text())
    path.write_text(json.dumps({**doc, "features": [*doc["features"][:-1], "colour"]}))
    with pytest.raises(ScorerError, match="this version computes"):
        RegionScorer.load(path)
    path.write_text(json.dumps({**doc, "weights": doc["weights"][:-1]}))
    with pytest.raises(ScorerError, match="one finite mean"):
        RegionScorer.load(path)
    path.write_text(json.dumps({**doc, "std": [0.0] * len(doc["std"])}))
    with pytest.raises(ScorerError, match="positive spreads"):
        RegionScorer.load(path)
    path.write_text("{")
    with pytest.raises(ScorerError, match=r"scorer\.json"):
        RegionScorer.load(path)


def test_the_shipped_scorer_loads_and_learnt_what_the_segmenter_says() -> None:
    s = RegionScorer.default()
    assert s.version.startswith("region-logreg-") and 0.0 < s.default_threshold < 1.0
    assert s.trained_on  # says what it was fitted on
    w = dict(s.explain())
    # larger regions are likelier changes; vehicle or person votes beside a region make it less likely
    assert w["log_cells"] > 0 and w["movable_near_occupied"] < 0
    # what it reads: the features fitted by default (not the doubted share: see poleimage.change.scorer)
    assert s.features == TRAINED_FEATURES
