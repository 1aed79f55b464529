"""Detection scoring on cases computed by hand."""

import math

import numpy as np
import pytest

from poleimage.detection.poles import Pole
from poleimage.evaluation.detection import DetectionReport, score_scan


def _pole(x: float, y: float) -> Pole:
    return Pole(x=x, y=y, z=-1.7, height=2.0, radius=0.1, score=1.0, points=50)


def _report() -> DetectionReport:
    return DetectionReport(data="x", simulated=True, scans=0, match_m=0.5, max_range_m=20.0)


def test_pairs_one_to_one_within_the_match_radius() -> None:
    gt = np.array([[3.0, 0.0], [8.0, 0.0], [15.0, 0.0], [30.0, 0.0]])
    counted = np.array([True, True, True, False])  # the last lies beyond 20 m
    dets = [_pole(3.1, 0.0), _pole(3.2, 0.0), _pole(8.0, 0.3), _pole(12.0, 5.0), _pole(25.0, 0.0)]
    rep = _report()
    score_scan(dets, gt, counted, ["sign", "tree", "tree", "tree"], rep)
    t = rep.overall
    # within 20 m: 4 detections; (3.1, 0) and (8, 0.3) pair, (3.2, 0) is a duplicate, (12, 5) matches nothing
    assert (t.detections, t.correct, t.gt, t.found) == (4, 2, 3, 2)
    assert t.precision == pytest.approx(0.5) and t.recall == pytest.approx(2 / 3)
    assert t.axis_rmse_m == pytest.approx(math.sqrt((0.1**2 + 0.3**2) / 2))
    assert rep.by_range["0-5 m"].gt == 1 and rep.by_range["0-5 m"].found == 1
    assert rep.by_range["5-10 m"].found == 1 and rep.by_range["10-20 m"].found == 0
    assert rep.by_kind["tree"].gt == 2 and rep.by_kind["tree"].found == 1


def test_detection_of_an_uncounted_pole_is_not_a_false_positive() -> None:
    gt = np.array([[6.0, 1.0]])
    rep = _report()
    score_scan([_pole(6.2, 1.0)], gt, np.array([False]), ["bollard"], rep)
    assert rep.overall.correct == 1 and rep.overall.detections == 1 and rep.overall.gt == 0
    assert math.isnan(rep.overall.recall)


def test_farther_than_match_radius_is_a_miss_and_a_false_positive() -> None:
    rep = _report()
    score_scan([_pole(5.0, 0.6)], np.array([[5.0, 0.0]]), np.array([True]), ["sign"], rep)
    assert (rep.overall.correct, rep.overall.found) == (0, 0)
