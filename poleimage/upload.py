"""Uploading a robot's session folder to the service: several scans in flight, retries, and a journal that
lets an interrupted upload resume without sending anything twice.

A session is a ROS bag (``poleimage.io.rosbag``: one PointCloud2 topic, poses from Odometry or /tf, times
from the headers) or a folder in the KITTI layout: ``velodyne/NNNNNN.<ext>`` (any scan format the service
reads), optionally ``poses.txt`` (one 3x4 sensor-to-world pose per frame, sent as pose priors when asked) and
``times.txt`` (seconds since ``start`` per frame). Each scan goes with an Idempotency-Key made of the
robot, the session, the frame and the file's SHA-256: a scan sent again, after a crash of the robot, of the
network or of the server, gets its first answer back and is never stored twice, even when the journal did
not record it. The journal (one JSON line per acknowledged scan, fsync'ed) only spares the resend; it lives
in the user's state folder (``$XDG_STATE_HOME/poleimage/uploads``, by default ``~/.local/state``), one file
per folder, robot and session, never in the data folder (which may be read-only, or shared) unless asked.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from poleimage.client import Client, ServiceError
from poleimage.errors import PoleImageError
from poleimage.io.formats import SUFFIXES
from poleimage.io.kitti import read_poses
from poleimage.io.rosbag import Bag, is_bag

logger = logging.getLogger(__name__)
# answers after which no other scan would fare better: the key (401, 403), or the server asking to slow
# down beyond the client's retries (408, 429)
STOP_STATUS = {401, 403, 408, 429}
SCAN_EXTENSIONS = set(SUFFIXES)


class UploadError(PoleImageError):
    """The session folder or the journal cannot be used."""


@dataclass(frozen=True)
class Frame:
    """One scan of the session folder (its file at ``path``), or of a bag (``path`` the bag, its points
    in ``data`` as a KITTI .bin once read)."""

    number: int
    path: Path
    pose: npt.NDArray[np.float64] | None = None
    captured_at: datetime | None = None
    data: bytes | None = None

    @property
    def name(self) -> str:
        return self.path.name if self.data is None else f"{self.number:06d}.bin"

    def content(self) -> bytes:
        return self.path.read_bytes() if self.data is None else self.data


def bag_frames(bag: Bag) -> list[Frame]:
    """The scans of a bag, without their points: numbers, poses where the bag has them, header times."""
    return [
        Frame(s.number, bag.path, bag.pose(s.stamp_ns), datetime.fromtimestamp(s.stamp_ns / 1e9, UTC))
        for s in bag.scans
    ]


def _bag_stream(bag: Bag, todo: list[Frame]) -> Iterator[Frame]:
    """``todo``'s frames with their points, read from the bag one at a time, in order."""
    want = {f.number: f for f in todo}
    for k, points in bag.clouds(set(want)):
        yield dataclasses.replace(want[k], data=np.ascontiguousarray(points, "<f4").tobytes())


@dataclass
class UploadReport:
    """What an upload did: ``sent`` acknowledged now, ``skipped`` acknowledged by an earlier run (journal),
    ``replayed`` answered from the server's record of an earlier send, ``failed`` refused by the service
    (frame -> its message), ``aborted`` when the server stayed unreachable and the rest was not sent."""

    frames: int = 0
    sent: int = 0
    skipped: int = 0
    replayed: int = 0
    failed: dict[int, str] = field(default_factory=dict)
    aborted: str | None = None
    poles_detected: int = 0
    poles_identified: int = 0  # detections the service identified as mapped poles
    poles_candidate: int = 0  # ... took for poles it does not map yet (seen before or new)
    changes_proposed: int = 0

    @property
    def complete(self) -> bool:
        return not self.failed and self.aborted is None


def session_frames(folder: Path, start: datetime | None = None) -> list[Frame]:
    """The scans of a KITTI-layout session folder, with their poses and times where the folder has them."""
    vel = folder / "velodyne"
    if not vel.is_dir():
        raise UploadError(f"{folder}: no velodyne/ folder (a session folder holds velodyne/NNNNNN.bin)")
    paths = sorted(
        (p for p in vel.iterdir() if p.suffix.lower() in SCAN_EXTENSIONS and p.stem.isdigit()),
        key=lambda p: int(p.stem),
    )
    if not paths:
        raise UploadError(f"{vel}: no NNNNNN scan files ({', '.join(sorted(SCAN_EXTENSIONS))})")
    numbers = [int(p.stem) for p in paths]
    if len(set(numbers)) != len(numbers):
        raise UploadError(f"{vel}: two files share a frame number")
    poses = None
    if (folder / "poses.txt").exists():
        poses = read_poses(folder / "poses.txt")
        if max(numbers) >= len(poses):
            raise UploadError(f"{folder}/poses.txt: {len(poses)} poses but frame {max(numbers)} exists")
    times = None
    if start is not None and (folder / "times.txt").exists():
        try:
            times = np.loadtxt(folder / "times.txt", ndmin=1, dtype=np.float64)
        except ValueError as e:
            raise UploadError(f"{folder}/times.txt: not one number per line ({e})") from e
        if max(numbers) >= len(times) or not np.isfinite(times).all():
            raise UploadError(
                f"{folder}/times.txt: {len(times)} finite times needed for frame {max(numbers)}"
            )
    return [
        Frame(
            n,
            p,
            None if poses is None else poses[n],
            None if start is None else start + timedelta(seconds=float(times[n]) if times is not None else 0),
        )
        for n, p in zip(numbers, paths, strict=True)
    ]


def state_dir() -> Path:
    """Where the uploader keeps what it must remember between runs: ``$XDG_STATE_HOME/poleimage``, by
    default ``~/.local/state/poleimage``."""
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "poleimage"


def default_journal(folder: Path, robot: str, session: str) -> Path:
    """The journal of one folder's upload as ``robot``'s ``session``, in ``state_dir()/uploads``: named by
    the robot, the session and a digest of the folder's absolute path, so that two folders never share
    one."""
    digest = hashlib.sha256(str(folder.resolve()).encode()).hexdigest()[:16]
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in f"{robot}-{session}")[:100]
    return state_dir() / "uploads" / f"{safe}-{digest}.jsonl"


def idempotency_key(robot: str, session: str, frame: int, content: bytes) -> str:
    return f"{robot}:{session}:{frame:06d}:{hashlib.sha256(content).hexdigest()[:32]}"


class Journal:
    """Acknowledged frames of one (robot, session), appended and fsync'ed one line at a time."""

    def __init__(self, path: Path, robot: str, session: str) -> None:
        self.path, self.robot, self.session = path, robot, session
        self.done: set[int] = set()
        self._lock = threading.Lock()
        text = path.read_text() if path.exists() else ""
        if text:
            for k, line in enumerate(text.splitlines()):
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    # a line cut by a crash while it was written (ended by the next run)
                    logger.warning("%s line %d is incomplete; that frame will be sent again", path, k + 1)
                    continue
                if row.get("robot") == robot and row.get("session") == session:
                    self.done.add(int(row["frame"]))
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = path.open("a", encoding="utf-8")
            if text and not text.endswith("\n"):
                self._fh.write("\n")  # end the line a crash cut, so that the next record stands alone
        except OSError as e:
            raise UploadError(
                f"journal {path}: cannot write ({e.strerror}); give another with --journal"
            ) from e

    def record(self, frame: int, scan_id: int) -> None:
        line = json.dumps({"robot": self.robot, "session": self.session, "frame": frame, "scan_id": scan_id})
        with self._lock:
            self._fh.write(line + "\n")
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self.done.add(frame)

    def close(self) -> None:
        self._fh.close()


def _metadata(
    frame: Frame, robot: str, session: str, prior: tuple[float, float] | None, odometry: bool = False
) -> dict[str, Any]:
    meta: dict[str, Any] = {"robot": robot, "session": session, "frame": frame.number}
    if odometry and frame.pose is not None:
        meta["odometry"] = frame.pose.tolist()
    if frame.captured_at is not None:
        meta["captured_at"] = frame.captured_at.isoformat()
    if prior is not None and frame.pose is not None:
        meta["pose_prior"] = {
            "matrix": frame.pose.tolist(),
            "sigma_xy_m": prior[0],
            "sigma_yaw_deg": prior[1],
        }
    return meta


def upload_session(
    client: Client,
    folder: str | Path,
    robot: str,
    session: str | None = None,
    *,
    prior: tuple[float, float] | None = None,
    odometry: bool = False,
    start: datetime | None = None,
    workers: int = 4,
    journal: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    stop: threading.Event | None = None,
    topic: str | None = None,
) -> UploadReport:
    """Upload every scan of ``folder`` (a KITTI-layout session folder, or a ROS bag: ``topic`` names its
    PointCloud2 topic where it has several) not yet acknowledged, ``workers`` at a time, in frame order.

    ``prior`` = (sigma_xy_m, sigma_yaw_deg) sends the folder's poses as pose priors with that uncertainty;
    ``odometry`` sends them as the robot's odometry (the motion between scans, in any frame: a sparse
    sensor's poles are then found in windows of scans).
    A scan the service refuses (4xx) is reported and the others go on; when the server stays unreachable
    after the client's retries, refuses the key (401, 403) or keeps asking to slow down (408, 429), no more
    scans are sent (``aborted``) and a later call resumes. Setting ``stop`` lets the scans in flight finish
    and sends no more; so does a first Ctrl-C (KeyboardInterrupt is raised once they are recorded).
    """
    root = Path(folder)
    session = session or (root.resolve().stem if root.is_file() else root.resolve().name)
    bag = Bag(root, topic) if is_bag(root) else None
    frames = bag_frames(bag) if bag is not None else session_frames(root, start)
    if not frames:
        raise UploadError(f"{root}: no scans in it")
    if (prior is not None or odometry) and all(f.pose is None for f in frames):
        where = "no Odometry topic nor /tf to the clouds' frame" if bag is not None else "no poses.txt"
        what = "pose priors" if prior is not None else "odometry"
        raise UploadError(f"{root}: {what} asked for but there are no poses ({where})")
    book = Journal(Path(journal) if journal else default_journal(root, robot, session), robot, session)
    report = UploadReport(frames=len(frames))
    todo = [f for f in frames if f.number not in book.done]
    report.skipped = len(frames) - len(todo)
    done = report.skipped
    if progress:
        progress(done, len(frames))

    def send(frame: Frame) -> dict[str, Any]:
        content = frame.content()
        return client.upload_scan(
            content,
            frame.name,
            _metadata(frame, robot, session, prior, odometry),
            idempotency_key=idempotency_key(robot, session, frame.number, content),
        )

    stop = stop or threading.Event()
    interrupted = False
    pool = ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="upload")
    pending: dict[Future[dict[str, Any]], Frame] = {}
    queue: Iterator[Frame] = _bag_stream(bag, todo) if bag is not None else iter(todo)
    try:
        while True:
            while report.aborted is None and len(pending) < workers and not stop.is_set():
                nxt = next(queue, None)
                if nxt is None:
                    break
                pending[pool.submit(send, nxt)] = nxt
            if not pending:
                break
            try:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            except KeyboardInterrupt:
                if interrupted:  # a second Ctrl-C: leave now; what is in flight is replayed next time
                    raise
                # the first: send no more, but record what the server acknowledges of the scans in flight
                interrupted = True
                stop.set()
                logger.warning("interrupted: waiting for the %d uploads in flight", len(pending))
                continue
            for fut in finished:
                frame = pending.pop(fut)
                try:
                    res = fut.result()
                except ServiceError as e:
                    if e.status == 0 or e.status >= 500 or e.status in STOP_STATUS:
                        report.aborted = report.aborted or f"frame {frame.number}: {e}"
                        logger.error("upload stopped at frame %d: %s", frame.number, e)
                    else:
                        report.failed[frame.number] = str(e)
                        logger.warning("frame %d refused: %s", frame.number, e)
                    continue
                except OSError as e:
                    report.failed[frame.number] = f"{frame.path}: {e.strerror or e}"
                    continue
                book.record(frame.number, int(res["id"]))
                report.sent += 1
                report.replayed += bool(res.get("replayed"))
                report.poles_detected += len(res["detections"])
                report.poles_identified += sum(d.get("status") == "identified" for d in res["detections"])
                report.poles_candidate += sum(d.get("status") == "candidate" for d in res["detections"])
                report.changes_proposed += len(res["changes_proposed"])
                done += 1
                if progress:
                    progress(done, len(frames))
    finally:
        pool.shutdown(wait=not interrupted or not pending, cancel_futures=True)
        book.close()
    if interrupted:
        raise KeyboardInterrupt
    return report
