"""Windows of scans in the service: a sparse sensor's uploads that give their odometry have their poles found
in the scan and the session's scans before it (``app/scans/window.py``), as ``detect_in_window`` finds them;
dense sensors' scans, and scans without odometry, alone."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.scans.window import RecentScans, Taken
from poleimage.descriptor.encoder import Encoder
from poleimage.descriptor.image import pole_images
from poleimage.detection.window import Window, detect_in_window
from poleimage.matching import pose_from_xyyaw
from poleimage.pipeline import PipelineConfig, ScanPipeline
from poleimage.segmentation import image_mask
from poleimage.sim import Dataset
from tests.app.conftest import Service, make_service

ROBOT = "r16"


@pytest.fixture
def service(tmp_path: Path) -> Iterator[Service]:
    """SQLite only: the windows are kept in the web worker's memory, and their answers stored as any other"""
    yield from make_service(f"sqlite:///{tmp_path / 'service.db'}", tmp_path)


def _meta(ds: Dataset, i: int, session: str = "drive", odometry: bool = True, **extra: Any) -> dict[str, Any]:
    pose = ds.sessions[0].poses[i]
    meta: dict[str, Any] = {"robot": ROBOT, "session": session, "frame": i, **extra}
    if odometry:
        meta["odometry"] = pose.tolist()
    return meta


def _upload(service: Service, ds: Dataset, i: int, **kw: Any) -> dict[str, Any]:
    res = service.upload(ds.sessions[0].scan_path(i).read_bytes(), _meta(ds, i, **kw))
    assert res.status_code == 201, res.text
    out: dict[str, Any] = res.json()
    return out


def test_window_size_by_sensor() -> None:
    cfg = PipelineConfig()
    assert cfg.window_size("VLP-16") == 3
    assert {cfg.window_size(s) for s in ("HDL-32E", "VLP-32C", "XT32", "OS1-64", "HDL-64E", "VLS-128")} == {1}
    assert cfg.window_size(None) == 1  # a sensor not told: its scans alone
    assert PipelineConfig(window_max_lasers=32).window_size("HDL-32E") == 3


def test_a_vlp16s_scans_with_odometry_are_detected_in_windows(service: Service, tiny_vlp16: Dataset) -> None:
    s = tiny_vlp16.sessions[0]
    answers = [_upload(service, tiny_vlp16, i) for i in range(4)]
    assert [a["window_scans"] for a in answers] == [1, 2, 3, 3]
    # the poles of the last: the pipeline's given the two scans before it, put where the odometry says
    pipe = ScanPipeline(Encoder.load(None))
    earlier = Window((s.scan(1).points, s.scan(2).points), tuple(s.poses[1:4]))
    want = pipe.process(s.scan(3).points, "VLP-16", earlier)
    assert want.window_scans == 3 and len(want.poles) >= 3
    got = [(d["x"], d["y"]) for d in answers[3]["detections"]]
    np.testing.assert_allclose(got, [(p.x, p.y) for p in want.poles], atol=1e-4)
    # and those of the offline windows the README's figures were measured with
    scans = [s.scan(k).points for k in (1, 2, 3)]
    offline = detect_in_window(scans, list(s.poses[1:4]), within_m=26.5, sensor="VLP-16")
    np.testing.assert_allclose(got, [(p.x, p.y) for p in offline if p.range_m <= 25.0], atol=1e-4)
    alone = pipe.process(s.scan(3).points, "VLP-16")
    assert [(p.x, p.y) for p in alone.poles] != [(p.x, p.y) for p in want.poles]
    # the service keeps the returns each scan's Pole-Images were drawn from (its static ones), and draws a
    # windowed scan's from the window's: denser than its own scan's
    kept = service.client.app.state.service.recent  # type: ignore[attr-defined]
    taken = Taken(ROBOT, "drive", "VLP-16", s.poses[4], 4, None)
    window = kept.window(taken)
    assert window is not None and window.drawn is not None and len(window.drawn) == 2
    drawn = tuple(pipe.process(s.scan(k).points, "VLP-16").drawn for k in (1, 2))
    assert all(m is not None for m in drawn) and alone.drawn is not None
    assert np.array_equal(alone.drawn, image_mask(pipe.segmenter.segment(s.scan(3).points, "VLP-16").labels))
    dense = pipe.process(s.scan(3).points, "VLP-16", Window(earlier.scans, earlier.poses, drawn))  # type: ignore[arg-type]
    assert (dense.images_from, want.images_from, alone.images_from) == (3, 1, 1)
    assert dense.poles == want.poles
    win = Window(earlier.scans, earlier.poses, drawn).drawn_with(s.scan(3).points, alone.drawn, 40.0)  # type: ignore[arg-type]
    np.testing.assert_array_equal(dense.images, pole_images(win, dense.poles))
    assert dense.images.sum() > want.images.sum()  # want: the scan's own returns alone
    np.testing.assert_array_equal(want.images, pole_images(s.scan(3).points[alone.drawn], want.poles))
    # the stored answer says so too
    assert service.get(f"/v1/scans/{answers[3]['id']}").json()["window_scans"] == 3
    # another session of the robot, and scans without odometry: alone
    assert _upload(service, tiny_vlp16, 4, session="other")["window_scans"] == 1
    assert _upload(service, tiny_vlp16, 5, odometry=False)["window_scans"] == 1


def test_windows_of_one_scan_are_every_scan_alone(tmp_path: Path, tiny_vlp16: Dataset) -> None:
    # POLEIMAGE_WINDOW_SCANS=1: the odometry is read, and no scan kept
    for alone in make_service(f"sqlite:///{tmp_path / 'service.db'}", tmp_path, window_scans=1):
        assert [_upload(alone, tiny_vlp16, i)["window_scans"] for i in range(3)] == [1, 1, 1]
        assert len(alone.client.app.state.service.recent) == 0  # type: ignore[attr-defined]


def test_a_window_holds_the_scans_taken_before_whatever_order_they_came_in(
    service: Service, tiny_vlp16: Dataset
) -> None:
    # the uploader sends several scans at once: frame 6 may be stored before frame 5
    assert _upload(service, tiny_vlp16, 6)["window_scans"] == 1
    assert _upload(service, tiny_vlp16, 4)["window_scans"] == 1  # frame 6 was taken after it
    assert _upload(service, tiny_vlp16, 5)["window_scans"] == 2  # frame 4 only
    assert _upload(service, tiny_vlp16, 7)["window_scans"] == 3  # frames 5 and 6


def test_a_dense_sensors_scans_are_detected_alone(service: Service, small_dataset: Dataset) -> None:
    s = small_dataset.sessions[0]
    for i in range(3):
        meta = {"robot": "r64", "session": s.name, "frame": i, "odometry": s.poses[i].tolist()}
        res = service.upload(s.scan_path(i).read_bytes(), meta)
        assert res.status_code == 201, res.text
        assert res.json()["sensor"] == "HDL-64E" and res.json()["window_scans"] == 1


@pytest.mark.parametrize(
    ("odometry", "message"),
    [
        ([[1.0, 0.0, 0.0, 0.0]] * 3, "'odometry' must be 4 rows of 4 numbers"),
        ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]], "4 rows of 4 numbers"),
        ((2.0 * np.eye(4)).tolist(), "the odometry: pose rotation is not orthonormal"),
        ([[float("nan")] * 4] * 4, "the odometry holds NaN or infinite values"),
        (
            [[1.0, 0.0, 0.0, 1e9], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
            "the odometry's position is beyond 1e+07 m",
        ),
    ],
)
def test_bad_odometry_is_refused_and_nothing_stored(
    service: Service, tiny_vlp16: Dataset, odometry: list[list[float]], message: str
) -> None:
    meta = {"robot": ROBOT, "session": "drive", "frame": 0, "odometry": odometry}
    res = service.upload(tiny_vlp16.sessions[0].scan_path(0).read_bytes(), meta)
    assert res.status_code == 422 and message in res.text, res.text
    assert service.get("/v1/scans").json()["data"] == []


def _scan(n: float) -> np.ndarray:
    return np.full((2, 4), n, np.float32)


def test_the_returns_to_draw_from_are_kept_with_each_scan_and_cropped_alike() -> None:
    at = [pose_from_xyyaw(float(k), 0.0, 0.0, 0.0) for k in range(4)]
    recent = RecentScans(keep=2, crop_m=10.0)
    far = np.array([[1.0, 0.0, 0.0, 0.0], [50.0, 0.0, 0.0, 0.0], [2.0, 1.0, 0.0, 0.0]], np.float32)
    recent.add(Taken("r", "s", "VLP-16", at[0], 0, None), far, np.array([True, True, False]))
    recent.add(Taken("r", "s", "VLP-16", at[1], 1, None), _scan(1), np.array([False, True]))
    window = recent.window(Taken("r", "s", "VLP-16", at[2], 2, None))
    assert window is not None and window.drawn is not None
    assert [m.tolist() for m in window.drawn] == [[True, False], [False, True]]  # the far return cropped
    # a scan kept without them: its windows draw from their own scan alone
    recent.add(Taken("r", "s", "VLP-16", at[2], 2, None), _scan(2))
    later = recent.window(Taken("r", "s", "VLP-16", at[3], 3, None))
    assert later is not None and later.drawn is None and len(later.scans) == 2
    with pytest.raises(ValueError, match=r"\(1,\) drawn returns for a scan of 2"):
        recent.add(Taken("r", "s", "VLP-16", at[3], 3, None), _scan(3), np.array([True]))


def test_recent_scans_keep_a_sessions_latest_of_its_sensor_near_by_the_odometry() -> None:
    recent = RecentScans(keep=2, max_sessions=2, max_travel_m=25.0)
    at = [pose_from_xyyaw(10.0 * k, 0.0, 0.0, 0.0) for k in range(6)]
    assert recent.window(Taken("r", "s", "VLP-16", at[0], 0, None)) is None
    for k in range(4):
        recent.add(Taken("r", "s", "VLP-16", at[k], k, None), _scan(k))
    w = recent.window(Taken("r", "s", "VLP-16", at[4], 4, None))
    assert w is not None and [float(x[0, 0]) for x in w.scans] == [2.0, 3.0]
    np.testing.assert_array_equal(np.stack(w.poses), np.stack([at[2], at[3], at[4]]))
    # 30 m back by the odometry (a reset, a jump): left out; another sensor's scans too
    far = recent.window(Taken("r", "s", "VLP-16", pose_from_xyyaw(50.0, 0.0, 0.0, 0.0), 6, None))
    assert far is not None and [float(x[0, 0]) for x in far.scans] == [3.0]
    assert recent.window(Taken("r", "s", "HDL-32E", at[4], 4, None)) is None
    # by capture time where the scans have no frame numbers
    t0 = datetime(2026, 12, 24, tzinfo=UTC)
    recent.add(Taken("r", "t", "VLP-16", at[1], None, t0 + timedelta(seconds=1)), _scan(11))
    recent.add(Taken("r", "t", "VLP-16", at[0], None, t0), _scan(10))
    w = recent.window(Taken("r", "t", "VLP-16", at[1], None, t0 + timedelta(seconds=0.5)))
    assert w is not None and [float(x[0, 0]) for x in w.scans] == [10.0]
    # a few more than a window takes are kept, for the scans that come out of order (the uploader sends four
    # at once): frame 3 and 4 in, then 6 and 7, then 5: its window holds 3 and 4
    late = RecentScans(keep=2, slack=4)
    for k in (3, 4, 6, 7):
        late.add(Taken("r", "s", "VLP-16", at[0], k, None), _scan(k))
    w = late.window(Taken("r", "s", "VLP-16", at[0], 5, None))
    assert w is not None and [float(x[0, 0]) for x in w.scans] == [3.0, 4.0]
    # a frame sent again replaces the one kept; the points kept are those within crop_m of the sensor
    cropped = RecentScans(keep=2, crop_m=10.0)
    cropped.add(Taken("r", "s", "VLP-16", at[0], 1, None), _scan(1))
    cropped.add(
        Taken("r", "s", "VLP-16", at[0], 1, None), np.array([[1.0, 2.0, 0, 0], [30.0, 0, 0, 0]], np.float32)
    )
    w = cropped.window(Taken("r", "s", "VLP-16", at[0], 2, None))
    assert w is not None and len(w.scans) == 1
    np.testing.assert_array_equal(w.scans[0], [[1.0, 2.0, 0, 0]])
    # at most two sessions: the longest unused is forgotten
    recent.add(Taken("r", "u", "VLP-16", at[0], 0, None), _scan(20))
    assert recent.window(Taken("r", "s", "VLP-16", at[4], 4, None)) is None
    assert recent.window(Taken("r", "t", "VLP-16", at[2], None, t0 + timedelta(seconds=2))) is not None
