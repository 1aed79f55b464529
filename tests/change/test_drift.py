"""Calibration, persistence and change explanation on values computed by hand."""

from __future__ import annotations

import numpy as np
import pytest

from poleimage.change import (
    CalibrationConfig,
    CalibrationError,
    Thresholds,
    calibrate,
    drift,
    explain,
    persists,
)
from poleimage.errors import PoleImageError


def test_drift_is_the_l2_distance() -> None:
    np.testing.assert_allclose(drift([[3.0, 4.0], [0.0, 0.0]], [0.0, 0.0]), [5.0, 0.0])


def test_thresholds_are_quantiles_overall_per_band_and_per_pole() -> None:
    # 100 observations at 2 m with drifts 0.01..1.00, 100 at 7 m with drifts 1.01..2.00
    d = np.concatenate([np.arange(1, 101) / 100, 1 + np.arange(1, 101) / 100])
    r = np.concatenate([np.full(100, 2.0), np.full(100, 7.0)])
    ids = np.concatenate([np.zeros(100, int), np.ones(100, int)])
    cfg = CalibrationConfig(false_alarm_rate=0.1, min_per_band=50, per_pole_min=200)
    th = calibrate(d, r, ids, cfg)
    assert th.overall == pytest.approx(np.quantile(d, 0.9))
    assert th.by_range[0] == pytest.approx(0.901) and th.by_range[1] == pytest.approx(1.901)
    assert th.by_range[2] is None  # no observations at 10-20 m: the overall threshold serves there
    assert th.threshold(None, 15.0) == th.overall and th.threshold(None, 6.0) == pytest.approx(1.901)
    assert th.per_pole == {}
    per = calibrate(d, r, ids, CalibrationConfig(false_alarm_rate=0.1, per_pole_min=100))
    z = 1.2815515655446004  # normal quantile of 0.9
    sel = d[:100]
    assert per.per_pole[0] == pytest.approx(sel.mean() + z * sel.std(ddof=1))
    # a pole's own threshold raises its band's, never lowers it
    band, own = per.by_range[0], per.per_pole[0]
    assert band is not None and own is not None
    assert per.threshold(0, 2.0) == pytest.approx(max(band, own))
    assert per.threshold(0, 7.0) == pytest.approx(1.901)  # its own (0.88) is under the 5-10 m band's
    assert per.threshold(1, 2.0) == per.per_pole[1]  # its own (1.88) is over the 0-5 m band's (0.90)
    assert Thresholds.from_json(per.to_json()) == per


def test_calibration_needs_enough_observations() -> None:
    with pytest.raises(CalibrationError, match="at least 50"):
        calibrate(np.ones(10), np.ones(10))


def test_persistence_counts_the_last_n() -> None:
    assert persists([True, True, False, True], 3, 4)
    assert not persists([True, True, False, False, True], 3, 4)
    assert not persists([True, True], 3, 4)


def test_explain_finds_added_and_removed_regions_in_the_seen_half() -> None:
    ref = np.zeros((80, 360), np.uint8)
    ref[10:30, 100:120] = 1  # something at bearing 100-120 deg
    ref[10:30, 280:300] = 1  # behind the pole, as the sensor sees it: never judged
    obs = np.zeros_like(ref)
    obs[40:50, 350:360] = 1
    obs[40:50, 0:5] = 1  # a new object across 0 deg
    ex = explain(ref, obs[None], [90.0])
    kinds = sorted((r.kind, r.bearing_from_deg, r.bearing_to_deg) for r in ex.regions)
    assert kinds == [("added", 350.0, 365.0), ("removed", 100.0, 120.0)]
    removed = next(r for r in ex.regions if r.kind == "removed")
    assert removed.cells == 400
    assert removed.z_from_m == pytest.approx(0.2 + 10 * 0.05) and removed.z_to_m == pytest.approx(
        0.2 + 30 * 0.05
    )
    assert "removed at bearing 100-120 deg, 0.7-1.7 m above the base (400 cells)" in ex.text


def test_line_of_sight_tells_present_occluded_seen_through_and_unknown() -> None:
    from poleimage.change import line_of_sight

    def column(x: float, y: float) -> np.ndarray:
        z = np.linspace(-1.2, 0.8, 20)  # 0.5-2.5 m above a base at -1.7 m (sensor frame)
        return np.stack([np.full(20, x), np.full(20, y), z], axis=1)

    wall_behind = column(15.0, 0.0)  # behind a target at (10, 0)
    box_in_front = column(0.0, 6.0)  # in front of a target at (0, 12)
    pole_there = column(-8.0, 0.05)  # at a target at (-8, 0)
    pts = np.concatenate([wall_behind, box_in_front, pole_there])
    targets = np.array([[10.0, 0.0, -1.7], [0.0, 12.0, -1.7], [-8.0, 0.0, -1.7], [0.0, -9.0, -1.7]])
    assert line_of_sight(pts, targets) == ["seen_through", "occluded", "present", "unknown"]


def test_rays_over_a_car_that_crossed_the_place_see_it_empty() -> None:
    from poleimage.change import line_of_sight

    def column(x: float, y: float, z0: float, z1: float) -> np.ndarray:
        z = np.linspace(z0, z1, 20)
        return np.stack([np.full(20, x), np.full(20, y), z], axis=1)

    car = column(0.0, -4.0, -1.2, -0.2)  # 0.5-1.5 m above the ground (sensor 1.7 m up), in front of the place
    target = np.array([[0.0, -12.0, -1.7]])
    # a wall 20 m away: the rays that reach it cross the place (12 m) 0.68-2.3 m above the ground
    wall = column(0.0, -20.0, -1.7, 1.0)
    assert line_of_sight(np.concatenate([car, wall]), target) == ["seen_through"]
    # only the wall's top, whose rays crossed the place above 2.5 m: the car hides the place
    top = column(0.0, -20.0, 2.0, 3.0)
    assert line_of_sight(np.concatenate([car, top]), target) == ["occluded"]
    # returns at the place win over rays that passed beside them
    there = column(0.05, -12.0, -1.2, 0.8)
    assert line_of_sight(np.concatenate([car, wall, there]), target) == ["present"]
    # a pole seen no higher than 0.6 m (a bollard): the rays that crossed its place above that passed over it
    assert line_of_sight(np.concatenate([car, wall]), target, tops_m=[0.6]) == ["occluded"]
    assert line_of_sight(np.concatenate([car, wall]), target, tops_m=[2.5]) == ["seen_through"]
    with pytest.raises(PoleImageError, match="1 targets but 2 tops"):
        line_of_sight(wall, target, tops_m=[1.0, 2.0])
