"""Fault injection: the server is SIGKILLed again and again while robots upload, and the database is checked
afterwards against what the robots were told.

Robots upload scans of a session folder (each one a distinct Idempotency-Key); an upload whose answer is lost
(the server died under it) is sent again with the same key after the restart, as ``poleimage upload`` does.
At the end every acknowledged scan must be in the database with all its observations, no scan may be stored
twice, nothing may be half-stored, SQLite's ``PRAGMA integrity_check`` must say ok, and the restarted server
must go on answering.
"""

from __future__ import annotations

import logging
import queue
import random
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import create_engine, text

from harness.server import LocalServer
from poleimage.client import Client, ServiceError
from poleimage.evaluation.priors import EXACT
from poleimage.upload import idempotency_key, session_frames

logger = logging.getLogger(__name__)


@dataclass
class CrashReport:
    kills: int = 0
    uploads_acknowledged: int = 0
    answers_lost: int = 0  # requests cut by a kill, sent again after the restart
    sent_while_down: int = 0  # connections refused while the server was down, sent again
    replayed: int = 0  # of those, the ones the server had stored before it died
    refused: int = 0  # 4xx answers (none expected)
    scans_stored: int = 0
    stored_unacknowledged: int = 0  # stored, the answer cut by a kill, not sent again before the end
    acknowledged_missing: int = 0
    duplicates: int = 0
    half_stored: int = 0
    integrity: str = ""
    seconds: float = 0.0
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def _database_url(srv: LocalServer) -> str:
    url = srv.env.get("POLEIMAGE_DATABASE_URL") or ""
    return url or f"sqlite:///{srv.data_dir / 'poleimage.db'}"


def crash_run(
    srv: LocalServer,
    folder: str | Path,
    kills: int = 20,
    robots: int = 4,
    uptime_s: tuple[float, float] = (0.5, 2.5),
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> CrashReport:
    """Kill ``srv`` (started) ``kills`` times while ``robots`` threads upload the scans of ``folder`` over and
    over (a new session name per round), then check the database. ``srv`` is running again at the end."""
    frames = session_frames(Path(folder))
    rng = random.Random(seed)
    report = CrashReport()
    work: queue.Queue[tuple[str, int]] = queue.Queue()
    acked: dict[str, tuple[int, int]] = {}  # Idempotency-Key -> (scan id, detections)
    cut: set[str] = set()  # keys whose answer was lost
    lock = threading.Lock()
    done = threading.Event()
    content = {f.number: f.path.read_bytes() for f in frames}
    poses = {f.number: f.pose for f in frames}
    rounds = 0
    tag = f"crash-{uuid.uuid4().hex[:8]}"  # this run's sessions, apart from any earlier run's

    def refill() -> None:
        nonlocal rounds
        for f in frames:
            work.put((f"{tag}-{rounds:03d}", f.number))
        rounds += 1

    def robot(k: int) -> None:
        client = Client(srv.url, srv.keys["robot"], timeout_s=60.0, retries=0)
        while not done.is_set():
            try:
                session, frame = work.get(timeout=0.2)
            except queue.Empty:
                continue
            # the key belongs to the scan, whichever robot thread sends it again after a kill
            key = idempotency_key("crash-robot", session, frame, content[frame])
            meta: dict[str, Any] = {"robot": "crash-robot", "session": session}
            pose = poses[frame]
            if pose is not None:
                meta["pose_prior"] = {"matrix": pose.tolist(), **EXACT}
            try:
                res = client.upload_scan(content[frame], f"{frame:06d}.bin", meta, idempotency_key=key)
            except ServiceError as e:
                if e.status == 0 or e.status >= 500:  # the server died under it: send again after restart
                    with lock:
                        if e.detail.startswith("ConnectError"):
                            report.sent_while_down += 1
                        else:
                            report.answers_lost += 1
                            cut.add(key)
                    work.put((session, frame))
                    time.sleep(0.1)
                else:
                    with lock:
                        report.refused += 1
                        report.problems.append(f"{session}/{frame}: refused: {e}")
                continue
            with lock:
                if key in acked and acked[key][0] != res["id"]:
                    report.problems.append(f"{key}: answered scan {acked[key][0]}, then {res['id']}")
                acked[key] = (int(res["id"]), len(res["detections"]))
                report.replayed += bool(res.get("replayed"))
            if work.qsize() < robots:
                with lock:
                    if work.qsize() < robots:
                        refill()

    t0 = time.monotonic()
    refill()
    threads = [threading.Thread(target=robot, args=(k,), daemon=True) for k in range(robots)]
    for t in threads:
        t.start()
    try:
        for n in range(kills):
            time.sleep(rng.uniform(*uptime_s))
            srv.kill()
            report.kills += 1
            srv.start()
            if progress:
                progress(n + 1, kills)
        time.sleep(uptime_s[1])  # the restarted server carries on
    finally:
        done.set()
        for t in threads:
            t.join()
    # what was in the queue or cut by the last kill is not acknowledged; that is allowed (never told stored)
    report.uploads_acknowledged = len(acked)
    report.seconds = time.monotonic() - t0
    _check(srv, tag, acked, cut, report)
    return report


def _check(
    srv: LocalServer, tag: str, acked: dict[str, tuple[int, int]], cut: set[str], report: CrashReport
) -> None:
    url = _database_url(srv)
    eng = create_engine(url)
    try:
        with eng.connect() as db:
            if url.startswith("sqlite"):
                report.integrity = str(db.execute(text("PRAGMA integrity_check")).scalar())
                if report.integrity != "ok":
                    report.problems.append(f"integrity_check: {report.integrity}")
            else:
                report.integrity = "n/a (PostgreSQL)"
            rows = db.execute(
                text(
                    "SELECT s.id, s.idempotency_key, s.detections, "
                    "(SELECT count(*) FROM observations o WHERE o.scan_id = s.id), s.session, s.file_name "
                    "FROM scans s WHERE s.session LIKE :tag"
                ),
                {"tag": f"{tag}-%"},
            ).all()
    finally:
        eng.dispose()
    report.scans_stored = len(rows)
    by_key: dict[str, list[tuple[int, int, int]]] = {}
    by_scan: dict[tuple[str, str], int] = {}  # one scan of one session stored twice, under any key
    for sid, key, det, obs, session, file_name in rows:
        by_key.setdefault(key, []).append((sid, det, obs))
        by_scan[(session, file_name)] = by_scan.get((session, file_name), 0) + 1
        if det != obs:
            report.half_stored += 1
            report.problems.append(f"scan {sid}: {det} detections but {obs} observations")
    report.duplicates = sum(n - 1 for n in by_scan.values())
    if report.duplicates:
        report.problems.append(f"{report.duplicates} scans stored twice")
    for key, (sid, det) in acked.items():
        stored = by_key.get(key)
        if not stored or stored[0][0] != sid:
            report.acknowledged_missing += 1
            report.problems.append(f"{key}: acknowledged as scan {sid}, not in the database")
        elif stored[0][2] != det:
            report.problems.append(f"{key}: told {det} detections, {stored[0][2]} observations stored")
    for key in by_key.keys() - acked.keys():
        report.stored_unacknowledged += 1
        if key not in cut:
            report.problems.append(f"{key}: stored, but never acknowledged nor cut by a kill")
    try:
        Client(srv.url, srv.keys["robot"], retries=2).get("/v1/scans", limit=1)
    except ServiceError as e:
        report.problems.append(f"the restarted server does not answer: {e}")
