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
    assert t.precision >= 0.93 and t.recall >= 0.86 and t.axis_rmse_m <= 0.06, t.to_json()


@pytest.mark.real_data
def test_real_kitti00_floor(real_data: Path) -> None:
    rep = evaluate_detection(load_dataset(real_data / "kitti00"))
    t = rep.overall
    assert t.gt == 116
    assert t.precision >= 0.90 and t.recall >= 0.60, t.to_json()


@pytest.mark.real_data
def test_real_kitti07_floor(real_data: Path) -> None:
    rep = evaluate_detection(load_dataset(real_data / "kitti07"))
    t = rep.overall
    assert t.gt == 40
    assert t.precision >= 0.65 and t.recall >= 0.45, t.to_json()
