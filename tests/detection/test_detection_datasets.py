"""Detection on the two kinds of data at reduced size.

These are regression floors a few points below what the detector reaches today (README, "Pole detection"),
not the targets of the detection issue, which it does not meet yet: raise them as the detector improves.
"""

from pathlib import Path

import pytest

from poleimage.evaluation.detection import evaluate_detection
from poleimage.sim import Dataset, load_dataset


def test_simulated_small_town_floor(small_dataset: Dataset) -> None:
    rep = evaluate_detection(small_dataset, every=4)
    t = rep.overall
    assert t.gt > 150
    # measured 2026-12-16: precision 0.928 (244 of 263), recall 0.875 (239 of 273), axis RMSE 0.061 m; 0.93
    # and up, and within 0.06 m, before the simulator's foliage became as dense as real foliage and its
    # cars got windows (the town's scans changed; why detection lost a point is not yet looked into)
    assert t.precision >= 0.92 and t.recall >= 0.86 and t.axis_rmse_m <= 0.065, t.to_json()


@pytest.mark.real_data
@pytest.mark.parametrize(
    ("folder", "gt", "precision", "recall"), [("kitti00", 116, 0.90, 0.60), ("kitti07", 40, 0.65, 0.45)]
)
def test_real_floor(real_data: Path, folder: str, gt: int, precision: float, recall: float) -> None:
    t = evaluate_detection(load_dataset(real_data / folder)).overall
    assert t.gt == gt
    assert t.precision >= precision and t.recall >= recall, t.to_json()
