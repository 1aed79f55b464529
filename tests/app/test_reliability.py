"""A real server in a child process: the robot uploader (resume, refusals, an unreachable server) and SIGKILLs
during concurrent uploads, on SQLite and PostgreSQL. The long runs (20 kills and more) are
``poleimage eval crash``; their figures are in README.md."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from harness.faults import crash_run
from harness.server import LocalServer
from poleimage.cli import app
from poleimage.client import Client
from poleimage.sim import Dataset
from poleimage.upload import UploadError, default_journal, upload_session
from tests.conftest import ROS_T0

FRAMES = 12


@pytest.fixture(autouse=True)
def state_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The uploader's state folder (its journals) in the test's own folder."""
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    return tmp_path / "state"


@pytest.fixture
def session_folder(small_dataset: Dataset, tmp_path: Path) -> Path:
    """The first 12 scans of the small town's map drive, as a robot's session folder."""
    src = small_dataset.sessions[0]
    dst = tmp_path / "drive"
    (dst / "velodyne").mkdir(parents=True)
    shutil.copy(src.root / "poses.txt", dst / "poses.txt")
    for i in range(FRAMES):
        shutil.copy(src.scan_path(i), dst / "velodyne")
    return dst


@pytest.fixture
def server(database_url: str, tmp_path: Path) -> Iterator[LocalServer]:
    """A server of the test's own: the SIGKILL runs kill it."""
    with LocalServer(tmp_path / "server", database_url) as srv:
        yield srv


@pytest.fixture(scope="module")
def shared(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalServer]:
    """One server (SQLite) for the uploader's tests, each its own robot: a start takes seconds."""
    with LocalServer(tmp_path_factory.mktemp("server")) as srv:
        yield srv


def _scans(srv: LocalServer, robot: str) -> list[dict[str, object]]:
    page = Client(srv.url, srv.keys["admin"]).get("/v1/scans", robot=robot, limit=1000)
    rows: list[dict[str, object]] = page["data"]
    return rows


def test_upload_resumes_without_sending_twice(
    shared: LocalServer, session_folder: Path, state_home: Path
) -> None:
    robot = Client(shared.url, shared.keys["robot"])
    seen: list[tuple[int, int]] = []
    first = upload_session(
        robot, session_folder, "r1", prior=(0.5, 2.0), workers=3, progress=lambda d, t: seen.append((d, t))
    )
    assert (first.sent, first.skipped, first.replayed, first.complete) == (FRAMES, 0, 0, True)
    assert seen[-1] == (FRAMES, FRAMES)
    # an empty map: every pole seen is a candidate, none identified
    assert first.poles_detected > 0 and first.poles_identified == 0
    assert 0 < first.poles_candidate <= first.poles_detected
    # the journal in the state folder, nothing written into the data folder
    book = default_journal(session_folder, "r1", "drive")
    assert book.is_relative_to(state_home)
    assert sorted(p.name for p in session_folder.iterdir()) == ["poses.txt", "velodyne"]
    journal = book.read_text().splitlines()
    assert len(journal) == FRAMES
    again = upload_session(robot, session_folder, "r1", prior=(0.5, 2.0))
    assert (again.sent, again.skipped) == (0, FRAMES)
    # the journal lost (the robot's disk replaced, or a crash before it was written): the server remembers
    book.write_text("\n".join(journal[:5]) + '\n{"robot": "r1", "sess')
    resumed = upload_session(robot, session_folder, "r1", prior=(0.5, 2.0))
    assert (resumed.sent, resumed.skipped, resumed.replayed) == (FRAMES - 5, 5, FRAMES - 5)
    # the cut line was ended before the new records: none of them was glued to it and lost
    assert upload_session(robot, session_folder, "r1", prior=(0.5, 2.0)).skipped == FRAMES
    scans = _scans(shared, "r1")
    assert len(scans) == FRAMES
    assert {s["session"] for s in scans} == {"drive"}


def test_upload_cli_reports_a_refused_scan_and_sends_the_rest(
    shared: LocalServer, session_folder: Path
) -> None:
    (session_folder / "velodyne" / "000003.bin").write_bytes(b"\x00" * 10)  # not a multiple of 16 bytes
    journal = session_folder.parent / "journal.jsonl"
    report = session_folder.parent / "report.json"
    args = ["upload", str(session_folder), "--server", shared.url, "--key", shared.keys["robot"]]
    args += ["--robot", "r2", "--session", "s-1", "--journal", str(journal), "--json", str(report)]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 1, res.output
    assert "frame 3 refused" in res.output
    # poses.txt there but no --prior-sigma-m: said, not silently dropped
    assert "poses.txt is not sent as pose priors" in res.output
    assert " 0 identified as mapped poles" in res.output  # an empty map
    got = json.loads(report.read_text())
    assert (got["sent"], got["complete"]) == (FRAMES - 1, False)
    assert "3" in got["failed"] and "422" in got["failed"]["3"]
    assert len(_scans(shared, "r2")) == FRAMES - 1
    assert journal.exists() and not default_journal(session_folder, "r2", "s-1").exists()
    assert sorted(p.name for p in session_folder.iterdir()) == ["poses.txt", "velodyne"]


def test_upload_stops_when_the_server_is_gone(session_folder: Path, tmp_path: Path) -> None:
    robot = Client("http://127.0.0.1:9", "pik_00000000_x", retries=1)  # a port nothing listens on
    report = upload_session(robot, session_folder, "r3", workers=2, journal=tmp_path / "j.jsonl")
    assert report.aborted is not None and "ConnectError" in report.aborted
    assert report.sent == 0 and not report.complete
    assert (tmp_path / "j.jsonl").read_text() == ""


def test_upload_stops_at_a_key_the_server_refuses(shared: LocalServer, session_folder: Path) -> None:
    report = upload_session(Client(shared.url, "pik_00000000_wrong"), session_folder, "r4", workers=2)
    assert report.aborted is not None and "401" in report.aborted
    assert report.sent == 0 and not report.failed  # not one refusal per frame: the key is wrong for all


def test_upload_with_odometry_has_a_sparse_sensors_poles_found_in_windows(
    shared: LocalServer, tiny_vlp16: Dataset, tmp_path: Path
) -> None:
    src = tiny_vlp16.sessions[0]
    folder = tmp_path / "drive16"
    (folder / "velodyne").mkdir(parents=True)
    for i in range(5):
        shutil.copy(src.scan_path(i), folder / "velodyne")
    robot = Client(shared.url, shared.keys["robot"])
    with pytest.raises(UploadError, match="odometry asked for but there are no poses"):
        upload_session(robot, folder, "r5", odometry=True)
    shutil.copy(src.root / "poses.txt", folder / "poses.txt")
    # one scan at a time, each stored before the next is sent: the web worker keeps the session's last two
    # and hands them to its pipeline processes with the next
    report = upload_session(robot, folder, "r5", odometry=True, workers=1)
    assert (report.sent, report.complete) == (5, True)
    answers = [robot.get(f"/v1/scans/{s['id']}") for s in _scans(shared, "r5")]
    answers.sort(key=lambda a: a["frame"])
    assert [(a["frame"], a["window_scans"]) for a in answers] == [(0, 1), (1, 2), (2, 3), (3, 3), (4, 3)]


def test_upload_refuses_a_folder_without_scans(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["upload", str(tmp_path), "--key", "k"])
    assert res.exit_code == 2
    assert "no velodyne/ folder" in res.output


@pytest.mark.slow
def test_sigkill_during_uploads_loses_nothing(server: LocalServer, session_folder: Path) -> None:
    report = crash_run(server, session_folder, kills=4, robots=4, uptime_s=(0.5, 2.0), seed=1)
    assert report.problems == []
    assert report.kills == 4
    assert report.uploads_acknowledged >= 10
    # stored and not acknowledged: only uploads whose answer a kill cut (the robot sends those again)
    assert report.scans_stored == report.uploads_acknowledged + report.stored_unacknowledged
    assert report.stored_unacknowledged <= report.answers_lost
    assert (report.acknowledged_missing, report.duplicates, report.half_stored) == (0, 0, 0)
    if server.env["POLEIMAGE_DATABASE_URL"].startswith("sqlite"):
        assert report.integrity == "ok"


def test_a_ros2_bag_is_uploaded_with_its_poses_times_and_frame_numbers(
    shared: LocalServer,
    small_dataset: Dataset,
    tmp_path: Path,
    write_ros_bag: Callable[..., None],
) -> None:
    drive = small_dataset.sessions[0]
    bag = tmp_path / "drive-2026-12-18"
    write_ros_bag(bag, [(drive.scan(i).points, drive.poses[i]) for i in range(5)])
    robot = Client(shared.url, shared.keys["robot"])
    report = upload_session(robot, bag, "r9", prior=(0.5, 2.0), workers=2)
    assert (report.frames, report.sent, report.complete) == (5, 5, True)
    scans = sorted(_scans(shared, "r9"), key=lambda s: int(str(s["id"])))
    assert [s["session"] for s in scans] == ["drive-2026-12-18"] * 5
    answers = [Client(shared.url, shared.keys["robot"]).get(f"/v1/scans/{s['id']}") for s in scans]
    answers.sort(key=lambda a: int(a["frame"]))  # two in flight: stored in either order
    assert [a["frame"] for a in answers] == [0, 1, 2, 3, 4]
    stamps = [datetime.fromisoformat(a["captured_at"]) for a in answers]
    assert [round((t - stamps[0]).total_seconds(), 6) for t in stamps] == [0.0, 0.1, 0.2, 0.3, 0.4]
    assert stamps[0] == datetime.fromtimestamp(ROS_T0 / 1e9, UTC)
    # the odometry sent as priors: every scan posed near where it was taken
    for a, i in zip(answers, range(5), strict=True):
        assert a["pose"]["source"] in ("prior", "refined")
        est = np.array(a["pose"]["matrix"]).reshape(4, 4)
        assert np.hypot(*(est[:2, 3] - drive.poses[i][:2, 3])) < 0.5
    # and again: the journal (by the bag's path) sends nothing twice
    assert upload_session(robot, bag, "r9", prior=(0.5, 2.0)).skipped == 5
