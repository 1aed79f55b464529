"""The Segmenter: which sensor a scan is read as, the stated fallback, checkpoints, and labels on scans
with known classes (simulated, and the real kitti07 frames when ../shared is there)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import poleimage.segmentation.segmenter as segmenter_module
from poleimage.descriptor.encoder import CheckpointError
from poleimage.errors import PoleImageError
from poleimage.evaluation.segmentation import evaluate_segmentation
from poleimage.segmentation import STATIC, Segmentation, Segmenter, load_segmenter, segment
from poleimage.segmentation.classes import PERSON, VEHICLE
from poleimage.segmentation.model import RangeSegNet, SegmenterConfig
from poleimage.segmentation.range_image import azimuths_of, project
from poleimage.segmentation.segmenter import DOUBT_P, range_grid, segmenter_checkpoint, segmenter_rows
from poleimage.sensors import SensorReading, UnknownSensorError, profile, read_sensor
from poleimage.sim import Dataset
from poleimage.training.segmenter import labelled_scans
from tests.conftest import rings


@pytest.fixture(scope="module")
def untrained() -> Segmenter:
    torch.manual_seed(0)
    return Segmenter(RangeSegNet(SegmenterConfig(cols=256, channels=(8, 16))).eval())


def test_segment_falls_back_to_static_and_says_why(untrained: Segmenter) -> None:
    pts = rings(tuple(np.linspace(30.0, -10.0, 40)))  # no sensor's layout
    seg = untrained.segment(pts)
    assert isinstance(seg, Segmentation)
    assert (seg.sensor, seg.judged) == (None, False)
    assert seg.note.startswith("the scan's beam layout fits no known sensor")
    assert seg.note.endswith("every return taken as static")
    assert seg.labels.dtype == np.uint8 and (seg.labels == STATIC).all() and len(seg.labels) == len(pts)
    assert not seg.movable.any() and not seg.foliage.any()
    assert seg.azimuth is None


def test_segment_reads_a_named_sensor_and_refuses_an_unknown_name(untrained: Segmenter) -> None:
    pts = rings(profile("VLP-16").elevations_deg)
    seg = untrained.segment(pts, "VLP-16")
    assert (seg.sensor, seg.judged, seg.note) == ("VLP-16", True, "")
    assert seg.labels.shape == (len(pts),)
    assert sum(seg.counts().values()) == len(pts)
    # the azimuths it projected the returns by, for the detector and the change evidence to read
    assert seg.azimuth is not None
    np.testing.assert_array_equal(seg.azimuth, azimuths_of(pts))
    with pytest.raises(UnknownSensorError, match="no profile for sensor 'HDL-16'"):
        untrained.segment(pts, "HDL-16")


def test_a_reading_of_the_sensor_handed_on_is_not_told_again(
    untrained: Segmenter, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the service reads an upload's sensor (read_sensor) and hands the reading to the segmenter
    pts = rings(profile("OS1-64").elevations_deg)
    reading = read_sensor(pts, None)
    assert reading == SensorReading("OS1-64", "OS1-64")
    alone = untrained.segment(pts)
    monkeypatch.setattr(segmenter_module, "tell_sensor", _never_told)
    given = untrained.segment(pts, reading=reading)
    assert (given.sensor, given.judged, given.note) == (alone.sensor, alone.judged, alone.note)
    np.testing.assert_array_equal(given.labels, alone.labels)
    assert untrained.segment(pts, "OS1-64", reading).sensor == "OS1-64"
    # a named sensor the scan does not contradict, told as another, is said so as without a reading
    near = untrained.segment(pts, reading=SensorReading("OS1-128", "OS1-64"))
    assert near.note == "named OS1-128, but the scan's beam layout looks like OS1-64"
    with pytest.raises(PoleImageError, match="sensor 'VLP-16' given with a reading of the scan as 'OS1-64'"):
        untrained.segment(pts, "VLP-16", reading)


def _never_told(xyz: object) -> str:
    raise AssertionError("the sensor was told again")


def test_segment_of_no_returns(untrained: Segmenter) -> None:
    seg = untrained.segment(np.zeros((0, 4), np.float32), "HDL-64E")
    assert seg.labels.shape == (0,) and seg.judged


def test_checkpoint_round_trip_gives_the_same_labels(untrained: Segmenter, tmp_path: Path) -> None:
    path = tmp_path / "seg.pt"
    torch.manual_seed(3)
    model = RangeSegNet(SegmenterConfig(cols=256, channels=(8, 16)))
    torch.save(segmenter_checkpoint(model, note="test"), path)
    loaded = Segmenter.load(path)
    pts = rings(profile("HDL-32E").elevations_deg)
    assert np.array_equal(loaded.segment(pts).labels, Segmenter(model.eval()).segment(pts).labels)
    assert loaded.meta["note"] == "test"
    assert loaded.version.startswith("seg-")


def test_load_refuses_an_encoder_checkpoint(tmp_path: Path) -> None:
    from poleimage.descriptor.encoder import default_model_path

    with pytest.raises(CheckpointError, match="not a segmenter checkpoint"):
        Segmenter.load(default_model_path())
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        Segmenter.load(tmp_path / "none.pt")


def test_segment_uses_the_bundled_segmenter() -> None:
    pts = rings(profile("HDL-64E").elevations_deg)
    seg = segment(pts)
    assert seg.sensor == "HDL-64E" and seg.judged and seg.labels.shape == (len(pts),)


def test_doubted_returns_are_static_ones_given_a_vehicle_or_a_person_doubt_p_or_more(
    small_dataset: Dataset,
) -> None:
    seg = load_segmenter()
    pts = small_dataset.sessions[0].scan(3).points
    out = seg.segment(pts, "HDL-64E")
    doubted = out.doubted()
    assert doubted.shape == (len(pts),)
    np.testing.assert_array_equal(out.labels, seg.predict(pts[:, :3], seg.projection("HDL-64E")))
    assert (out.labels[doubted] == STATIC).all()
    some = np.arange(0, len(pts), 7)
    np.testing.assert_array_equal(out.doubted(some), doubted[some])  # read for the returns asked alone
    grid = seg.projection("HDL-64E").padded(seg.config.row_multiple)
    proj = project(pts[:, :3], grid)
    slots = seg.model.slots(proj.row, proj.col, proj.behind, (1, proj.rows, proj.cols))
    with torch.inference_mode():
        p = torch.softmax(seg.model(torch.from_numpy(proj.image)[None], torch.from_numpy(slots)), 1).numpy()
    want = (out.labels == STATIC) & (p[:, VEHICLE] + p[:, PERSON] >= DOUBT_P)
    assert (doubted != want).sum() <= 2  # float rounding at the edge
    assert 0 < doubted.sum() < 0.2 * (out.labels == STATIC).sum()
    # a scan it could not judge (no sensor fits a handful of returns): every return static, none doubted
    blind = seg.segment(pts[:50])
    assert not blind.judged and not blind.doubted().any() and len(blind.doubted()) == 50


def test_bundled_segmenter_on_the_small_town(small_dataset: Dataset) -> None:
    rep = evaluate_segmentation(load_segmenter(), labelled_scans([small_dataset.root], 8))
    assert rep.scans == 27 and rep.sensors == {"HDL-64E": 27}
    # measured 2026-12-24 (segmenter-91741f2f13fd, fine-tuned on every sensor): movable 0.856, vehicle 0.877,
    # person 0.452, foliage 0.624, static 0.970; 2026-12-16 (segmenter-341ac5c2d216, four levels, the
    # simulator's 1 cm of range noise): 0.865, 0.885, 0.466, 0.619, 0.971. The one before
    # (segmenter-e109d6a2f21f, three levels, trained at 2 cm) on this town: 0.665, 0.675, 0.370, 0.573, 0.926
    assert rep.iou["movable"] >= 0.84 and rep.iou["vehicle"] >= 0.86 and rep.iou["person"] >= 0.44
    assert rep.iou["foliage"] >= 0.59 and rep.iou["static"] >= 0.96
    # thin static things taken for people or foliage. Measured: poles 0.915, trunks 0.893, furniture 0.850
    # labelled static (segmenter-341ac5c2d216: 0.900, 0.873, 0.842; before it 0.875, 0.856, 0.787)
    assert rep.per_kitti["pole"][1] >= 0.88 and rep.per_kitti["trunk"][1] >= 0.85
    assert rep.per_kitti["other-object"][1] >= 0.82


@pytest.mark.real_data
def test_bundled_segmenter_on_real_kitti07(real_data: Path) -> None:
    rep = evaluate_segmentation(load_segmenter(), labelled_scans([real_data / "kitti07"]))
    assert rep.scans == 4 and rep.sensors == {"HDL-64E": 4}  # the sensor told from the scans
    # measured 2026-12-24 (segmenter-91741f2f13fd): movable 0.573, vehicle 0.568 (car 0.682), person 0.136,
    # foliage 0.376, static 0.863, buildings labelled static 0.907. 2026-12-16 (segmenter-341ac5c2d216, four
    # levels, trained on the simulator's 1 cm of range noise): movable 0.542, vehicle 0.529 (car 0.600, truck
    # found 0.41), person 0.145, foliage 0.396, static 0.859, buildings labelled static 0.89. Before
    # (segmenter-e109d6a2f21f, three levels, 2 cm): 0.421, 0.398 (0.475, 0.19), 0.087, 0.347, 0.834, 0.86;
    # three levels at 1 cm: 0.446, 0.452, 0.129, 0.396, 0.849. Two training runs of the same settings differ
    # by up to 0.06 in vehicles (README "Segmentation"). Far below the targets (0.80, car 0.80,
    # person 0.50, vegetation 0.70): a floor against losing more
    assert rep.iou["movable"] >= 0.51 and rep.iou["vehicle"] >= 0.50 and rep.iou["static"] >= 0.84
    assert rep.iou["person"] >= 0.12 and rep.iou["foliage"] >= 0.37
    assert rep.per_kitti["building"][1] >= 0.87  # a house wall beside the car is no van
    assert rep.per_kitti["road"][1] >= 0.98  # the road is never a car


def test_range_grid_is_like_the_training_sensors_grids() -> None:
    cfg = SegmenterConfig()
    # lasers 0.11 degrees apart share rows of three (0.33 apart, the HDL-64E's finest), at their mean
    assert segmenter_rows((1.0, 0.89, 0.78, 0.67, 0.56, -1.0)) == pytest.approx((0.89, 0.615, -1.0))
    assert segmenter_rows((1.0, 0.89, 0.78, 0.67, 0.56, -1.0), 0.4) == pytest.approx((0.835, 0.56, -1.0))
    # the VLS-128's read coarser (FINEST_ROW_DEG_OF): its 0.11-degree lasers (+2 to -6) by fours, those
    # 0.40 apart below them by twos, the seven above alone; 50 rows, padded to 64
    vls = range_grid(cfg, "VLS-128")
    assert (len(vls.elevations_deg), vls.height, vls.repeat) == (50, 64, 1)
    gaps = -np.diff(vls.elevations_deg)
    assert gaps[7:23] == pytest.approx(np.full(16, 8 * 0.11111 / 2), abs=1e-3)
    assert gaps[25:48] == pytest.approx(np.full(23, 2 * 19 / 48), abs=1e-3)
    # a sensor the segmenter was trained on, and one 0.33 degrees apart, keep a row per laser
    for name in ("HDL-64E", "VLP-32C", "VLP-16"):
        grid = range_grid(cfg, name)
        assert grid.elevations_deg == profile(name).elevations_deg and grid.repeat == 1
        assert grid.cols == cfg.cols
    # an Ouster's 1024 firings a turn fill the 2048 columns two by two
    os1 = range_grid(cfg, "OS1-128")
    assert (os1.cols, os1.repeat, len(os1.elevations_deg)) == (2048, 2, 128)
