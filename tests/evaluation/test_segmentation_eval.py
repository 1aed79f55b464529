"""The segmenter's scores: IoU per class, of the movable union and per SemanticKITTI class, by hand."""

from __future__ import annotations

import numpy as np
import pytest

from poleimage.evaluation.segmentation import evaluate_segmentation
from poleimage.segmentation import Segmentation, Segmenter
from poleimage.segmentation.classes import from_semantic_kitti
from poleimage.sensors import SensorReading
from poleimage.training.segmenter import LabelledScan


class _Fixed(Segmenter):
    def __init__(self, labels: np.ndarray) -> None:
        self.fixed, self.version = labels, "fixed"

    def segment(
        self, points: np.ndarray, sensor: str | None = None, reading: SensorReading | None = None
    ) -> Segmentation:
        return Segmentation(self.fixed, "HDL-64E", True)


def test_evaluate_segmentation_by_hand() -> None:
    # truth: 4 road, 2 car, 2 truck, 1 person, 2 vegetation, 1 unlabeled
    semantic = np.array([40, 40, 40, 40, 10, 10, 18, 18, 30, 70, 70, 0], np.uint16)
    # predicted: one road as vehicle, one truck as static, the person as vehicle, one leaf as static
    pred = np.array([0, 0, 0, 1, 1, 1, 1, 0, 1, 3, 0, 3], np.uint8)
    scan = LabelledScan(np.zeros((12, 3), np.float32), semantic, from_semantic_kitti(semantic), "HDL-64E", "")
    rep = evaluate_segmentation(_Fixed(pred), [scan])
    # static: tp 3 (roads), union 4 roads + truck + leaf = 6; vehicle: tp 3, union 4 truth + road + person = 6
    assert rep.iou["static"] == pytest.approx(3 / 6)
    assert rep.iou["vehicle"] == pytest.approx(3 / 6)
    assert rep.iou["person"] == 0.0
    assert rep.iou["foliage"] == pytest.approx(1 / 2)
    # movable (vehicle and person as one): tp 4, truth 5, predicted 5 -> 4 / 6
    assert rep.iou["movable"] == pytest.approx(4 / 6)
    # car: 2 of 2 right, against 2 false vehicles (the road and the person) -> 2 / 4; truck 1 / 4
    assert rep.per_kitti["car"] == pytest.approx((2, 1.0, 0.5))
    assert rep.per_kitti["truck"] == pytest.approx((2, 0.5, 0.25))
    # road: 3 of 4 right, against 2 false statics (the truck, the leaf) -> 3 / 6
    assert rep.per_kitti["road"] == pytest.approx((4, 0.75, 0.5))
    assert "unlabeled" not in rep.per_kitti and len(rep.per_kitti) == 5
    assert rep.confusion.sum() == 11 and rep.sensors == {"HDL-64E": 1}
