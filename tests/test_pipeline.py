"""The scan pipeline in worker processes gives what it gives here, and outlives the death of a worker."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

import poleimage.segmentation.segmenter as segmenter_module
from poleimage.change.lean import lean_change_deg
from poleimage.descriptor.encoder import Encoder
from poleimage.descriptor.image import PoleImageConfig, pole_images
from poleimage.pipeline import PIPELINE_STAGES, PipelineConfig, PipelinePool, ScanPipeline, _row_per_laser
from poleimage.segmentation import FOLIAGE, PERSON, STATIC, VEHICLE, Segmentation, Segmenter
from poleimage.segmentation.model import SegmenterConfig
from poleimage.segmentation.segmenter import range_grid
from poleimage.sensors import SensorReading, read_sensor
from poleimage.sim import Dataset


@pytest.fixture(scope="module")
def pool() -> Iterator[PipelinePool]:
    p = PipelinePool(Encoder.load(), processes=2)
    p.start()
    yield p
    p.close()


@pytest.fixture
def one_thread() -> Iterator[None]:
    """torch on one thread, as in the pool's workers: another thread count sums the convolutions in another
    order, which may turn the segmenter's choice between two near-equal classes."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_pool_gives_the_same_poles_images_and_descriptors(
    pool: PipelinePool, small_dataset: Dataset, one_thread: None
) -> None:
    here = ScanPipeline(pool.encoder)
    for i in (0, 7, 30):
        pts = small_dataset.sessions[1].scan(i).points
        a, b = here.process(pts), pool.process(pts)
        assert a.poles == b.poles
        assert np.array_equal(a.images, b.images)
        np.testing.assert_array_equal(a.descriptors, b.descriptors)
        assert all(np.array_equal(x, y) for x, y in zip(a.labels, b.labels, strict=True))
        assert a.segmentation == b.segmentation
        assert (
            tuple(b.seconds)
            == PIPELINE_STAGES
            == ("segment", "ground", "detect", "image", "encode", "sight", "plan")
        )


def test_a_reading_of_the_sensor_handed_on_changes_nothing_but_its_cost(
    pool: PipelinePool, small_dataset: Dataset, one_thread: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the service reads each upload's sensor and hands the reading on, through the pool's workers
    here = ScanPipeline(pool.encoder)
    pts = small_dataset.sessions[1].scan(7).points
    reading = read_sensor(pts, None)
    assert reading.name == reading.told == "HDL-64E"
    alone = here.process(pts)
    told: list[int] = []

    def tell(xyz: np.ndarray) -> str:
        told.append(len(xyz))
        return "HDL-64E"

    monkeypatch.setattr(segmenter_module, "tell_sensor", tell)
    handed = here.process(pts, reading.name, None, reading)
    assert told == []  # the segmenter read the reading, and told nothing again
    for got in (handed, pool.process(pts, reading.name, None, reading)):
        assert got.poles == alone.poles and got.segmentation == alone.segmentation
        np.testing.assert_array_equal(got.descriptors, alone.descriptors)
        assert all(np.array_equal(x, y) for x, y in zip(got.labels, alone.labels, strict=True))
    # a reading of another sensor than the one the scan is read as is not taken: the scan is told again
    other = here.process(pts, "HDL-64E", None, SensorReading("VLS-128", "VLS-128"))
    assert told == [len(pts)] and other.segmentation == alone.segmentation


def test_a_killed_worker_is_replaced_and_the_scan_runs(pool: PipelinePool, small_dataset: Dataset) -> None:
    pts = small_dataset.sessions[0].scan(3).points
    before = pool.process(pts)
    executor = pool._executor()
    for pid in list(executor._processes):
        os.kill(pid, signal.SIGKILL)
    after = pool.process(pts)
    assert after.poles == before.poles
    assert pool._executor() is not executor


def test_workers_leave_when_their_web_worker_is_killed(tmp_path: Path) -> None:
    script = tmp_path / "owner.py"
    script.write_text(
        "import sys, time\n"
        "from poleimage.descriptor.encoder import Encoder\n"
        "from poleimage.pipeline import PipelinePool\n"
        "if __name__ == '__main__':\n"
        "    p = PipelinePool(Encoder.load(), processes=2)\n"
        "    p.start()\n"
        "    print(*p._executor()._processes, flush=True)\n"
        "    time.sleep(120)\n"
    )
    owner = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    assert owner.stdout is not None
    pids = [int(p) for p in owner.stdout.readline().split()]
    assert len(pids) == 2
    owner.kill()  # SIGKILL: no shutdown code runs in the owner
    owner.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.2)
    assert not any(_alive(p) for p in pids)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie that nobody reaps is gone for our purpose
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


class _Everything(Segmenter):
    """Calls every return one class: the pipeline's wiring, with no network in the way."""

    def __init__(self, label: int) -> None:
        self.label, self.version = label, f"all-{label}"

    def segment(
        self, points: np.ndarray, sensor: str | None = None, reading: SensorReading | None = None
    ) -> Segmentation:
        return Segmentation(np.full(len(points), self.label, np.uint8), sensor or "HDL-64E", True)


def test_movable_returns_never_enter_a_pole_image(small_dataset: Dataset) -> None:
    enc = Encoder.load()
    pts = small_dataset.sessions[0].scan(5).points
    static = ScanPipeline(enc, segmenter=_Everything(STATIC)).process(pts)
    assert static.poles, "the scan should hold poles"
    # all static: the images are those of every return, as before segmentation
    assert np.array_equal(static.images, pole_images(pts, static.poles))
    assert static.shares(0) == (0.0, 0.0)
    cars = ScanPipeline(enc, segmenter=_Everything(VEHICLE)).process(pts)
    assert cars.poles == static.poles
    assert cars.images.sum() == 0  # nothing static around any pole
    assert [len(x) for x in cars.local] == [len(x) for x in static.local]  # the returns are kept, labelled
    assert all((lab == VEHICLE).all() for lab in cars.labels)
    assert cars.shares(0) == (1.0, 0.0)
    assert cars.segmentation is not None and cars.segmentation.segmenter == "all-1"


def test_foliage_is_drawn_only_when_asked(small_dataset: Dataset) -> None:
    enc = Encoder.load()
    pts = small_dataset.sessions[0].scan(5).points
    leaves = _Everything(FOLIAGE)
    apart = ScanPipeline(enc, segmenter=leaves).process(pts)
    assert apart.images.sum() == 0 and apart.shares(0) == (0.0, 1.0)
    drawn = ScanPipeline(enc, PipelineConfig(foliage_in_image=True), segmenter=leaves).process(pts)
    assert np.array_equal(drawn.images, pole_images(pts, drawn.poles))


class _PersonAt(Segmenter):
    """Calls a person every return from ``inner_m`` to ``outer_m`` of (x, y), everything else static."""

    version = "person-at"

    def __init__(self, x: float, y: float, inner_m: float, outer_m: float) -> None:
        self.x, self.y, self.inner_m, self.outer_m = x, y, inner_m, outer_m

    def segment(
        self, points: np.ndarray, sensor: str | None = None, reading: SensorReading | None = None
    ) -> Segmentation:
        r = np.hypot(points[:, 0] - self.x, points[:, 1] - self.y)
        near = (r >= self.inner_m) & (r < self.outer_m)
        return Segmentation(np.where(near, PERSON, STATIC).astype(np.uint8), sensor or "HDL-64E", True)


def test_a_detection_whose_own_returns_are_a_persons_is_movable(small_dataset: Dataset) -> None:
    enc = Encoder.load()
    pts = small_dataset.sessions[0].scan(5).points
    static = ScanPipeline(enc, segmenter=_Everything(STATIC)).process(pts)
    assert len(static.poles) >= 2
    assert static.own_movable == [0.0] * len(static.poles) and not any(map(static.movable, range(2)))
    p = static.poles[0]
    own = PoleImageConfig().own_margin_m
    person = ScanPipeline(enc, segmenter=_PersonAt(p.x, p.y, 0.0, p.radius + own)).process(pts)
    assert person.poles == static.poles
    assert person.own_movable[0] == 1.0 and person.movable(0)
    # the pole's own returns are not its surroundings: those stay static
    assert person.shares(0) == (0.0, 0.0)
    others = [
        k
        for k in range(1, len(person.poles))
        if math.hypot(person.poles[k].x - p.x, person.poles[k].y - p.y) > 3.5
    ]
    assert others and all(person.own_movable[k] == 0.0 and not person.movable(k) for k in others)
    # people around the pole, not on it: the pole stays a pole
    beside = ScanPipeline(enc, segmenter=_PersonAt(p.x, p.y, p.radius + own, 3.0)).process(pts)
    assert beside.own_movable[0] == 0.0 and not beside.movable(0) and beside.shares(0)[0] == 1.0


def test_each_detection_carries_its_shaft_s_lean_and_a_tilted_shaft_reads_tilted(
    small_dataset: Dataset,
) -> None:
    enc = Encoder.load()
    pts = small_dataset.sessions[0].scan(5).points
    pipe = ScanPipeline(enc, segmenter=_Everything(STATIC))
    res = pipe.process(pts)
    leans = [res.lean_of(k) for k in range(len(res.poles))]
    seen = [k for k, v in enumerate(leans) if v is not None]
    assert seen, "no shaft seen well enough to read its lean"
    upright = [math.degrees(math.atan(math.hypot(*lean))) for lean in leans if lean is not None]
    assert np.median(upright) < 2.0  # the simulated poles stand upright
    # lean the best-seen pole by 8 degrees toward +x about its base: its shaft's returns turned
    k = seen[int(np.argmin(upright))]
    p = res.poles[k]
    rel = pts[:, :3] - np.array([p.x, p.y, p.z], np.float32)
    shaft = (np.hypot(rel[:, 0], rel[:, 1]) < p.radius + 0.2) & (rel[:, 2] > 0.1) & (rel[:, 2] < 4.5)
    a = math.radians(8.0)
    turned = pts.copy()
    x, z = rel[shaft, 0], rel[shaft, 2]
    turned[shaft, 0] = p.x + x * math.cos(a) + z * math.sin(a)
    turned[shaft, 2] = p.z - x * math.sin(a) + z * math.cos(a)
    again = pipe.process(turned)
    near = [j for j, q in enumerate(again.poles) if math.hypot(q.x - p.x, q.y - p.y) < 0.5]
    assert near, "the tilted pole is still detected"
    lean = again.lean_of(near[0])
    assert lean is not None
    # the shaft leant 1.1 degrees before: what was added is the 8 degrees, toward +x, read to within a
    # degree (measured 8.5: the fit runs through the surface the sensor sees, a radius off the axis)
    before = leans[k]
    assert before is not None
    assert lean_change_deg(before, lean) == pytest.approx(8.0, abs=1.0)
    dx, dy = lean[0] - before[0], lean[1] - before[1]
    assert dx > 0.0 and abs(dy) < 0.1 * dx


def test_the_change_evidence_reads_the_segmenters_image_only_where_it_has_a_row_per_laser() -> None:
    # the evidence's thresholds were calibrated on a row per laser; the segmenter's VLS-128 image joins its
    # lasers 0.11 degrees apart into 50 rows, so the pipeline projects that scan for the evidence anew
    def seg(sensor: str) -> Segmentation:
        return Segmentation(np.zeros(0, np.uint8), sensor, True, grid=range_grid(SegmenterConfig(), sensor))

    assert not _row_per_laser(seg("VLS-128"))
    assert all(_row_per_laser(seg(s)) for s in ("HDL-64E", "HDL-32E", "VLP-16", "OS1-64", "OS1-128", "XT32"))
    assert not _row_per_laser(Segmentation(np.zeros(0, np.uint8), None, False))
