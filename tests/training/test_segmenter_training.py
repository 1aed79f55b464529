"""The segmenter's training parts: IoU and class weights by hand, randomised scans keep their labels, and
a training run gives the same weights bit for bit when run again."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch

from poleimage.segmentation.classes import IGNORE, from_semantic_kitti
from poleimage.segmentation.model import RangeSegNet, SegmenterConfig
from poleimage.segmentation.range_image import ProjectionConfig, pixel_of
from poleimage.sensors import profile
from poleimage.sim import Dataset
from poleimage.training.segmenter import (
    Instance,
    LabelledScan,
    SegmenterTrainConfig,
    SegmenterTrainingError,
    _loss,
    _with_pasted,
    augment,
    class_weights,
    iou,
    labelled_scans,
    object_bank,
    paste,
    train_segmenter,
)


def test_training_twice_gives_the_same_weights_bit_for_bit(small_dataset: Dataset, tmp_path: Path) -> None:
    scans = labelled_scans([small_dataset.root], every=24)  # 9 scans, people pasted from one another
    cfg = SegmenterTrainConfig(epochs=1, batch=2, paste_people=4, threads=2)
    small = SegmenterConfig(channels=(8, 16))
    deterministic: list[bool] = []

    def progress(done: int, total: int) -> None:
        deterministic.append(torch.are_deterministic_algorithms_enabled())

    runs = [train_segmenter(scans, scans[:2], tmp_path / f"r{k}", cfg, small, progress) for k in (0, 1)]
    weights = [r["state_dict"] for r in runs]
    torch.manual_seed(cfg.seed)  # the weights the trainer starts from
    init = RangeSegNet(small).state_dict()
    assert weights[0].keys() == weights[1].keys() == init.keys()
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    assert not torch.equal(weights[0]["stem.0.weight"], init["stem.0.weight"])  # it did train
    # what makes it so under any load: the gradients of the returns that read one pixel are summed in a
    # fixed order (test_reproducible.py), on for every step
    assert deterministic and all(deterministic)
    # the trainer leaves PyTorch's settings as it found them
    assert not torch.are_deterministic_algorithms_enabled()


def test_fine_tuning_starts_from_the_given_weights_and_leaves_them_be(
    small_dataset: Dataset, tmp_path: Path
) -> None:
    scans = labelled_scans([small_dataset.root], every=48)
    cfg = SegmenterTrainConfig(epochs=1, batch=2, paste_people=0, threads=2, lr=1e-4)
    small = SegmenterConfig(channels=(8, 16))
    torch.manual_seed(5)  # weights the trainer of seed 0 would not draw
    start = RangeSegNet(small)
    before = {k: v.clone() for k, v in start.state_dict().items()}
    tuned = train_segmenter(scans, [], tmp_path / "ft", cfg, small, init=start)["state_dict"]
    assert all(torch.equal(before[k], v) for k, v in start.state_dict().items())  # the given net untouched
    fresh = train_segmenter(scans, [], tmp_path / "fresh", cfg, small)["state_dict"]
    # it started from ``start``: a small learning rate over one epoch leaves it nearer there than a run
    # from the trainer's own start (where an ignored ``init`` would have left it too)
    w = "stem.0.weight"
    assert (tuned[w] - before[w]).abs().max() < (fresh[w] - before[w]).abs().max()
    assert not torch.equal(tuned[w], before[w])
    with pytest.raises(SegmenterTrainingError, match="configured"):
        train_segmenter(scans, [], tmp_path / "bad", cfg, SegmenterConfig(channels=(8, 16, 32)), init=start)
    folded = copy.deepcopy(start).eval().fuse_for_inference()  # what a Segmenter holds
    with pytest.raises(SegmenterTrainingError, match="folded"):
        train_segmenter(scans, [], tmp_path / "folded", cfg, small, init=folded)


def test_iou_by_hand() -> None:
    conf = np.array([[5, 1, 0, 0], [2, 2, 0, 0], [0, 0, 0, 0], [0, 0, 0, 3]])
    # static: 5 / (5 + 1 + 2); vehicle: 2 / (2 + 2 + 1); person absent; foliage 3 / 3
    got = iou(conf)
    assert got[0] == pytest.approx(0.625) and got[1] == pytest.approx(0.4) and got[3] == 1.0
    assert np.isnan(got[2])


def test_class_weights_by_hand() -> None:
    classes = np.array([0] * 64 + [1] * 16 + [2] * 4 + [IGNORE] * 50, np.uint8)
    scan = LabelledScan(
        np.zeros((len(classes), 3), np.float32), classes.astype(np.uint16), classes, "HDL-64E", ""
    )
    # shares 64/84, 16/84, 4/84 (foliage absent: floored at 1e-6); weights (share / static share) ** -0.5
    w = class_weights([scan], power=0.5)
    assert w[:3] == pytest.approx([1.0, 2.0, 4.0])
    assert w[3] == pytest.approx((1e-6 / (64 / 84)) ** -0.5, rel=1e-4)
    # the default: the fourth root, (share / static share) ** -0.25
    assert class_weights([scan])[:3] == pytest.approx([1.0, 2.0**0.5, 2.0])


def test_augment_keeps_the_returns_it_says_and_their_ranges() -> None:
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-20, 20, size=(5000, 3)).astype(np.float32)
    cfg = SegmenterTrainConfig(scale=0.0, z_shift_m=0.0, range_noise_m=0.0, drop=0.5)
    out, idx = augment(xyz, "HDL-64E", cfg, np.random.default_rng(1))
    assert 2500 <= len(idx) < 5000 and np.all(np.diff(idx) > 0)
    # heading, mirror image: rigid, so every kept return keeps its range
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), np.linalg.norm(xyz[idx], axis=1), rtol=1e-5)
    # and its height: only the tilt and the laser offsets (off by default) would move it
    np.testing.assert_allclose(out[:, 2], xyz[idx, 2], atol=1e-4)


def test_augment_draws_each_scans_range_noise_within_the_bound() -> None:
    # a fleet's sensors are noisier or quieter than the simulator's: each draw its own 1-sigma in [0, 4 cm]
    xyz = _ring(10.0)
    cfg = SegmenterTrainConfig(
        yaw=False, mirror=False, scale=0.0, z_shift_m=0.0, range_noise_m=0.04, drop=0.0
    )
    rng = np.random.default_rng(4)
    sigmas = [
        float(np.std(np.linalg.norm(augment(xyz, "HDL-64E", cfg, rng)[0], axis=1) - 10.0)) for _ in range(40)
    ]
    assert max(sigmas) < 0.04 * 1.05
    assert min(sigmas) < 0.008
    assert np.mean(sigmas) == pytest.approx(0.02, rel=0.25)


def test_augment_laser_offsets_move_elevations_not_ranges() -> None:
    rng = np.random.default_rng(2)
    xyz = rng.uniform(-20, 20, size=(2000, 3)).astype(np.float32)
    xyz[:, 2] = rng.uniform(-3, 0.5, size=2000)
    cfg = SegmenterTrainConfig(
        yaw=False, mirror=False, scale=0.0, z_shift_m=0.0, range_noise_m=0.0, drop=0.0, laser_jitter_deg=0.2
    )
    out, idx = augment(xyz, "HDL-64E", cfg, np.random.default_rng(3))
    assert len(idx) == 2000
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), np.linalg.norm(xyz, axis=1), rtol=1e-5)
    az_in, az_out = np.arctan2(xyz[:, 1], xyz[:, 0]), np.arctan2(out[:, 1], out[:, 0])
    np.testing.assert_allclose(az_out, az_in, atol=1e-5)
    # one offset per laser: every return of a laser turns by the same angle, and the lasers differ
    grid = ProjectionConfig(elevations_deg=profile("HDL-64E").elevations_deg)

    def elev(p: np.ndarray) -> np.ndarray:
        out: np.ndarray = np.arcsin(p[:, 2] / np.linalg.norm(p, axis=1))
        return out

    laser = np.searchsorted(grid.band_edges(), elev(xyz.astype(np.float64)))
    turn = elev(out.astype(np.float64)) - elev(xyz.astype(np.float64))
    per_laser = [turn[laser == k] for k in np.unique(laser) if (laser == k).sum() > 5]
    assert max(float(np.ptp(t)) for t in per_laser) < 1e-5
    assert np.std([t[0] for t in per_laser]) == pytest.approx(np.deg2rad(0.2), rel=0.5)


def _ring(radius: float, n: int = 4096) -> np.ndarray:
    """Returns on a wall all around the sensor, ``radius`` metres away, at the height of the sensor."""
    a = -np.pi + (np.arange(n) + 0.5) * (2 * np.pi / n)  # off the column edges: 4 returns per column
    return np.stack([radius * np.cos(a), radius * np.sin(a), np.zeros(n)], axis=1).astype(np.float32)


def test_person_bank_cuts_out_whole_people_by_sensor() -> None:
    xyz = np.zeros((40, 3), np.float32)
    # instance 7: a cyclist (20 bicyclist returns and its bicycle's 5); instance 8: a person of 5 returns
    semantic = np.array([31] * 20 + [11] * 5 + [30] * 5 + [50] * 10, np.uint16)
    instance = np.array([7] * 25 + [8] * 5 + [0] * 10, np.uint16)
    scan = LabelledScan(xyz, semantic, from_semantic_kitti(semantic), "HDL-32E", "", instance)
    bank = object_bank([scan], "person", min_points=15)
    assert list(bank) == ["HDL-32E"] and len(bank["HDL-32E"]) == 1
    assert sorted(bank["HDL-32E"][0].semantic.tolist()) == [11] * 5 + [31] * 20


def test_paste_hides_what_lies_behind_and_keeps_ranges() -> None:
    grid = ProjectionConfig(elevations_deg=(-1.0, 0.0, 1.0), cols=1024)
    wall = _ring(10.0)
    semantic = np.full(len(wall), 50, np.uint16)  # building
    # a person 5 m away, in front of the wall (a few returns across 2 degrees of azimuth)
    a = np.deg2rad(np.linspace(0.0, 2.0, 12))
    near = np.stack([5 * np.cos(a), 5 * np.sin(a), np.zeros(12)], axis=1).astype(np.float32)
    person = Instance(near, np.full(12, 30, np.uint16))
    out, out_semantic = paste(wall, semantic, [person], grid, np.random.default_rng(0))
    pasted = out_semantic == 30  # SemanticKITTI's person
    assert pasted.sum() == 12
    # turned about the sensor's axis: the same ranges and heights
    np.testing.assert_allclose(np.sort(np.linalg.norm(out[pasted], axis=1)), 5.0, rtol=1e-5)
    np.testing.assert_allclose(out[pasted, 2], 0.0, atol=1e-6)
    # the wall behind the person is gone, pixel for pixel, and the rest of it is kept
    row, col, _ = pixel_of(out, grid)
    person_px = set((row[pasted] * 1024 + col[pasted]).tolist())
    wall_px = set((row[~pasted] * 1024 + col[~pasted]).tolist())
    assert not person_px & wall_px
    assert (~pasted).sum() == len(wall) - 4 * len(person_px)
    # a person behind the wall is hidden by it: nothing pasted, nothing of the wall lost
    far = Instance(near * 3.0, np.full(12, 30, np.uint16))
    out, out_semantic = paste(wall, semantic, [far], grid, np.random.default_rng(0))
    assert len(out) == len(wall) and not (out_semantic == 30).any()


def test_object_bank_tells_parked_two_wheelers_and_furniture_from_people() -> None:
    rng = np.random.default_rng(0)

    def blob(n: int, across: float) -> np.ndarray:
        return (rng.uniform(0.0, across / 1.5, (n, 3)) + [8.0, 0.0, -1.0]).astype(np.float32)

    parts = [
        (np.full(20, 11), 1, blob(20, 1.5)),  # a parked bicycle
        (np.array([31] * 10 + [11] * 10), 2, blob(20, 1.5)),  # a cyclist on its bicycle
        (np.full(20, 99), 3, blob(20, 1.8)),  # a bench
        (np.array([99] * 12 + [70] * 8), 4, blob(20, 1.0)),  # a planter: its box and its shrub
        (np.full(20, 99), 5, blob(20, 6.0)),  # something 6 m across is no furniture
        (np.full(20, 10), 6, blob(20, 4.0)),  # a car
        (np.full(8, 99), 7, blob(8, 0.5)),  # too few returns
        (np.array([11] * 10 + [20] * 10), 8, blob(20, 2.0)),  # bicycles on a carrier: no parked two-wheeler
    ]
    semantic = np.concatenate([p[0] for p in parts]).astype(np.uint16)
    instance = np.concatenate([np.full(len(p[0]), p[1]) for p in parts]).astype(np.uint16)
    xyz = np.concatenate([p[2] for p in parts])
    scan = LabelledScan(xyz, semantic, from_semantic_kitti(semantic), "HDL-64E", "", instance)

    def ids(kind: str) -> list[int]:
        bank = object_bank([scan], kind, min_points=15)
        return sorted(
            int(instance[np.flatnonzero((xyz == i.xyz[0]).all(axis=1))[0]]) for i in bank.get("HDL-64E", [])
        )

    assert ids("person") == [2]
    assert ids("two-wheeler") == [1]
    assert ids("furniture") == [3, 4]
    with pytest.raises(ValueError, match="unknown kind"):
        object_bank([scan], "tree")


def test_thin_weight_counts_thin_static_returns_more() -> None:
    logits = torch.tensor([[2.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 3.0]])
    semantic = np.array([80, 50, 0], np.uint16)  # a pole, a building, an unlabelled return
    weights = torch.tensor([1.0, 2.0, 3.0, 4.0])
    ce = -torch.log_softmax(logits, dim=1)[:2, 0]  # both static
    plain = _loss(logits, semantic, weights, SegmenterTrainConfig())
    torch.testing.assert_close(plain, ce.mean())
    heavy = _loss(logits, semantic, weights, SegmenterTrainConfig(thin_weight=3.0))
    torch.testing.assert_close(heavy, (3 * ce[0] + ce[1]) / 4)


def test_each_bank_pastes_as_many_as_asked() -> None:
    grid_cfg = SegmenterConfig()
    wall = _ring(20.0)
    scan = LabelledScan(wall, np.full(len(wall), 50, np.uint16), np.zeros(len(wall), np.uint8), "HDL-64E", "")
    a = np.deg2rad(np.linspace(0.0, 1.0, 12))
    near = np.stack([5 * np.cos(a), 5 * np.sin(a), np.zeros(12)], axis=1).astype(np.float32)
    people = {"HDL-64E": [Instance(near, np.full(12, 30, np.uint16))]}
    benches = {"HDL-64E": [Instance(near, np.full(12, 99, np.uint16))]}
    _, semantic = _with_pasted(scan, [(people, 2), (benches, 3), ({}, 4)], grid_cfg, np.random.default_rng(0))
    assert (semantic == 30).sum() == 2 * 12 and (semantic == 99).sum() == 3 * 12
    same, _ = _with_pasted(scan, [(people, 0), (benches, 0)], grid_cfg, np.random.default_rng(0))
    assert same is scan.xyz  # nothing asked: the scan as it was
