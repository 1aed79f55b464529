"""Load on a running service: robots uploading at once, and optionally an operator deciding, for a while.

``bench_service`` first builds a map from the data set's first session (exact pose priors, every new pole
accepted; not timed), then ``robots`` threads upload scans of the later sessions with pose priors for
``seconds``, each scan a new Idempotency-Key. With ``operator`` on, an operator thread decides the pending
proposals meanwhile (accepting even-numbered ones, rejecting the others). Figures: scans per second,
latency percentiles, answers by status; afterwards every acknowledged scan is looked up (nothing lost).
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from poleimage.client import Client, ServiceError
from poleimage.evaluation.priors import EXACT, prior_json
from poleimage.sim.dataset import Dataset

logger = logging.getLogger(__name__)


@dataclass
class LoadReport:
    robots: int
    seconds: float = 0.0
    uploads: int = 0
    statuses: Counter[int] = field(default_factory=Counter)
    latencies_ms: list[float] = field(default_factory=list)
    decisions: Counter[str] = field(default_factory=Counter)
    lost: int = 0
    map_poles: int = 0

    def summary(self) -> dict[str, Any]:
        lat = np.array(self.latencies_ms) if self.latencies_ms else np.zeros(1)
        ok = sum(n for s, n in self.statuses.items() if 200 <= s < 300)
        return {
            "robots": self.robots,
            "seconds": round(self.seconds, 2),
            "scans_acknowledged": ok,
            "scans_per_s": ok / self.seconds if self.seconds else 0.0,
            "p50_ms": float(np.percentile(lat, 50)),
            "p90_ms": float(np.percentile(lat, 90)),
            "p99_ms": float(np.percentile(lat, 99)),
            "max_ms": float(lat.max()),
            "statuses": {str(k): v for k, v in sorted(self.statuses.items())},
            "server_errors": sum(n for s, n in self.statuses.items() if s >= 500 or s == 0),
            "decisions": dict(self.decisions),
            "lost": self.lost,
            "map_poles": self.map_poles,
        }


def build_map(robot: Client, operator: Client, ds: Dataset, every: int = 1) -> int:
    """Upload session 0 with exact priors and accept every new pole; returns the poles of the map."""
    sess = ds.sessions[0]
    tag = uuid.uuid4().hex[:6]
    for i in range(0, len(sess), every):
        meta = {
            "robot": "map-robot",
            "session": f"map-{tag}",
            "pose_prior": {"matrix": sess.poses[i].tolist(), **EXACT},
        }
        robot.upload_file(sess.scan_path(i), meta, idempotency_key=f"map-{tag}-{i}")
    operator.accept_all("new", note="first map (load benchmark)")
    return len(robot.get("/v1/map")["poles"])


def bench_service(
    url: str,
    keys: dict[str, str],
    ds: Dataset,
    robots: int = 8,
    seconds: float = 30.0,
    operator: bool = False,
    prior: tuple[float, float] = (1.0, 2.0),
    map_every: int = 1,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """See the module's docstring. ``keys``: a robot, an operator and an admin key of the service."""
    if len(ds.sessions) < 2:
        raise ValueError("the load benchmark needs a data set with two sessions or more")
    report = LoadReport(robots)
    setup = Client(url, keys["robot"], timeout_s=120.0)
    report.map_poles = build_map(setup, Client(url, keys["operator"], timeout_s=120.0), ds, map_every)
    jobs = [(s, i) for s in ds.sessions[1:] for i in range(len(s))]
    content = {(s.name, i): s.scan_path(i).read_bytes() for s, i in jobs}
    lock = threading.Lock()
    acked: list[int] = []
    tag = uuid.uuid4().hex[:6]
    start = time.monotonic()
    deadline = start + seconds

    def robot(k: int) -> None:
        client = Client(url, keys["robot"], timeout_s=120.0, retries=0)
        rng = np.random.default_rng([seed, k])
        n = k * (len(jobs) // max(robots, 1))  # robots start at different places of the route
        while time.monotonic() < deadline:
            sess, i = jobs[n % len(jobs)]
            meta: dict[str, Any] = {
                "robot": f"load-{k}",
                "session": f"{tag}-{k}-{n // len(jobs)}",
                "pose_prior": prior_json(sess.poses[i], prior[0], prior[1], rng),
            }
            t0 = time.perf_counter()
            try:
                res = client.upload_scan(
                    content[(sess.name, i)], f"{i:06d}.bin", meta, idempotency_key=f"{tag}-{k}-{n}"
                )
                status = 201
            except ServiceError as e:
                status, res = e.status, None
                logger.warning("robot %d: %s", k, e)
            ms = (time.perf_counter() - t0) * 1000
            with lock:
                report.statuses[status] += 1
                report.latencies_ms.append(ms)
                if res is not None:
                    acked.append(int(res["id"]))
            n += 1

    def decide() -> None:
        client = Client(url, keys["operator"], timeout_s=60.0, retries=0)
        while time.monotonic() < deadline:
            try:
                pending = client.get("/v1/changes", status="pending", limit=20)["data"]
                for ch in pending:
                    if ch["id"] % 2 == 0:
                        client.accept(ch["id"], note="load benchmark")
                        report.decisions["accepted"] += 1
                    else:
                        client.reject(ch["id"], reason="load benchmark")
                        report.decisions["rejected"] += 1
            except ServiceError as e:
                report.decisions[f"error {e.status}"] += 1
            time.sleep(0.5)

    threads = [threading.Thread(target=robot, args=(k,), daemon=True) for k in range(robots)]
    if operator:
        threads.append(threading.Thread(target=decide, daemon=True))
    for t in threads:
        t.start()
    while any(t.is_alive() for t in threads):
        time.sleep(0.5)
        if progress:
            progress(min(int(time.monotonic() - start), int(seconds)), int(seconds))
    report.seconds = time.monotonic() - start
    report.uploads = len(acked)
    # nothing acknowledged is lost: every scan id the robots were given is there
    stored = {int(s["id"]) for s in setup.every("/v1/scans") if str(s["session"]).startswith(tag)}
    report.lost = len(set(acked) - stored)
    return report.summary()
