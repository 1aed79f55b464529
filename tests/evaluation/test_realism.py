"""A simulated HDL-64E scan and the real KITTI scans agree within 30 % on the realism figures."""

from pathlib import Path

import numpy as np
import pytest

from poleimage.evaluation.realism import (
    ScanRealism,
    Texture,
    dataset_realism,
    relative_gaps,
    scan_realism,
    summarise,
)
from poleimage.scan import Scan
from poleimage.segmentation.classes import FOLIAGE, STATIC, VEHICLE
from poleimage.sim import Dataset, load_dataset


@pytest.mark.real_data
def test_simulated_scans_match_real_kitti_within_30_percent(small_dataset: Dataset, real_data: Path) -> None:
    real = summarise(
        dataset_realism(load_dataset(real_data / "kitti00"))
        + dataset_realism(load_dataset(real_data / "kitti07"))
    )
    sim = summarise(dataset_realism(small_dataset, every=3, skip_kinds=("bollard",)))
    gaps = relative_gaps(sim, real)
    assert real.poles_5_15m > 50 and sim.poles_5_15m > 50
    assert gaps["points_per_scan"] <= 0.30, (sim, real)
    assert gaps["ground_share"] <= 0.30, (sim, real)
    assert gaps["points_on_pole_5_15m"] <= 0.30, (sim, real)
    # a canopy in leaf is as dense as a wall, with a few centimetres of depth: the segmenter learns foliage
    # from what real foliage looks like, not from holes (the simulator once lost a third of its returns:
    # 0.36 holes against the real 0.044)
    assert real.foliage_holes == pytest.approx(0.044, abs=0.002)
    assert gaps["foliage_holes"] <= 0.30, (sim, real)
    assert gaps["foliage_jump"] <= 0.30, (sim, real)
    # the roughness the segmenter reads (range against the line through its neighbours): at 2 cm of
    # HDL-64E range noise the simulator's walls and cars were rougher than the real ones (static 0.0037
    # against 0.0022, vehicles 0.0054 against 0.0028) and its foliage stood out half as much; at 1 cm all
    # three agree
    for rough in ("static_rough", "foliage_rough", "vehicle_rough"):
        assert gaps[rough] <= 0.30, (rough, sim, real)


def test_scan_realism_counts_points_near_axis_above_ground() -> None:
    g = np.arange(-12.0, 12.0, 0.2)
    x, y = np.meshgrid(g, g, indexing="ij")
    ground = np.stack([x.ravel(), y.ravel(), np.full(x.size, -1.7), np.zeros(x.size)], axis=1)
    z = np.linspace(-1.2, 2.0, 30)  # 30 points on a pole at (8, 0), all > 0.3 m above the ground
    pole = np.stack([np.full(30, 8.1), np.zeros(30), z, np.zeros(30)], axis=1)
    far_pole = np.array([[2.0, 0.0, 0.0, 0.0]])  # at 2 m: outside the 5-15 m ring
    pts = np.concatenate([ground, pole, far_pole]).astype(np.float32)
    pose = np.eye(4)
    pose[:3, 3] = [100.0, 50.0, 1.7]
    r = scan_realism(Scan(pts, pose=pose), np.array([[108.0, 50.0], [102.0, 50.0]]))
    assert r.points == len(pts)
    assert r.pole_points == (30,)
    assert r.ground_share == pytest.approx(len(ground) / len(pts))


def test_surroundings_fill_without_and_with_vehicles() -> None:
    from poleimage.segmentation.classes import STATIC, VEHICLE

    g = np.arange(-12.0, 12.0, 0.2)
    x, y = np.meshgrid(g, g, indexing="ij")
    ground = np.stack([x.ravel(), y.ravel(), np.full(x.size, -1.7), np.zeros(x.size)], axis=1)
    # a pole at (8, 0), a board 1.5 m from it (static) and a car side 2 m from it (vehicle)
    zs = np.arange(-1.2, 0.3, 0.05)
    board = np.stack([np.full(zs.size, 8.0), np.full(zs.size, 1.5), zs, np.zeros(zs.size)], axis=1)
    car = np.stack([np.full(zs.size, 8.0), np.full(zs.size, -2.0), zs, np.zeros(zs.size)], axis=1)
    pts = np.concatenate([ground, board, car]).astype(np.float32)
    classes = np.r_[np.full(len(ground) + len(board), STATIC), np.full(len(car), VEHICLE)].astype(np.uint8)
    pose = np.eye(4)
    pose[:3, 3] = [100.0, 50.0, 1.7]
    r = scan_realism(Scan(pts, pose=pose), np.array([[108.0, 50.0]]), classes=classes)
    # each is one column of the 360 and 30 of the 80 bands above the base
    (static,), (every,) = r.static_fill, r.all_fill
    assert static == pytest.approx(30 / (80 * 360), rel=0.2) and every == pytest.approx(2 * static, rel=0.1)
    s = summarise([r])
    assert s.labelled_poles == 1 and s.movable_share == pytest.approx(0.5, abs=0.05) and s.empty_share == 0.0
    assert scan_realism(Scan(pts, pose=pose), np.array([[108.0, 50.0]])).static_fill == ()


def test_summary_roughness_is_the_median_over_every_scans_pixels() -> None:
    def tex(rough: list[float]) -> dict[int, Texture]:
        r = np.array(rough, np.float32)
        none = (0, 0, np.zeros(0, np.float32), np.zeros(0, np.float32))
        return {STATIC: (len(r), 1, r, r), FOLIAGE: none, VEHICLE: none}

    a = ScanRealism(points=10, ground_share=0.3, pole_points=(), texture=tex([0.001, 0.004]))
    b = ScanRealism(points=10, ground_share=0.3, pole_points=(), texture=tex([0.002]))
    s = summarise([a, b])
    # the median of (0.001, 0.004, 0.002), not the median of the two scans' medians (0.0025, 0.002)
    assert s.static_rough == pytest.approx(0.002) and np.isnan(s.foliage_rough)
