"""The scans a sparse sensor's next scan is detected with: each robot session's last scans and their odometry,
as this web worker processed them (``poleimage.detection.window``).

They are kept in memory only, and only for the sensors the pipeline finds poles in windows for: after a
restart, or where a robot's uploads reach another web worker, a window holds fewer scans and its poles are
found in fewer. A scan joins the scans of its session once it is stored (a scan of the same frame sent
again replaces it); the window of a scan takes the latest of its session taken before it (by frame, else by
capture time, else by upload order), of its sensor, and within ``max_travel_m`` of it by the odometry (an
odometry that jumped farther is not stacked; one that jumped less, or turned, is taken at its word). A
session keeps a few scans more than a window takes, for the scans an uploader sends at once and that come
out of order; each kept scan only its points within ``crop_m`` of its sensor along x and y (farther ones
lie beyond what a window reads)."""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from datetime import datetime

import numpy as np
import numpy.typing as npt

from poleimage.detection.window import Window, all_drawn

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Taken:
    """A scan as its window is chosen by: its robot's session, its sensor, its odometry (4, 4), and when it
    was taken (its frame, its capture time; None where the upload gave none)."""

    robot: str
    session: str
    sensor: str
    odometry: F64
    frame: int | None
    captured_at: datetime | None


@dataclass(frozen=True)
class _Kept:
    order: int  # upload order within the service process
    scan: Taken
    points: F32
    drawn: npt.NDArray[np.bool_] | None  # the returns its Pole-Images were drawn from (None: not known)


def _before(kept: _Kept, scan: Taken) -> bool:
    """Whether ``kept`` was taken before ``scan`` (a scan kept was uploaded before it: so it was taken
    before where neither says)."""
    if scan.frame is not None and kept.scan.frame is not None:
        return kept.scan.frame < scan.frame
    if scan.captured_at is not None and kept.scan.captured_at is not None:
        return kept.scan.captured_at < scan.captured_at
    return True


def _taken(kept: _Kept) -> tuple[int, float, int]:
    """The order the scans of a session were taken in: by frame, else by capture time, else uploaded."""
    at = -np.inf if kept.scan.captured_at is None else kept.scan.captured_at.timestamp()
    return (-1 if kept.scan.frame is None else kept.scan.frame, at, kept.order)


class RecentScans:
    """The last ``keep + slack`` scans of at most ``max_sessions`` robot sessions (the longest without a new
    scan forgotten first) for windows of ``keep`` earlier scans, thread-safe."""

    def __init__(
        self,
        keep: int,
        max_sessions: int = 64,
        max_travel_m: float = 25.0,
        crop_m: float | None = None,
        slack: int = 4,
    ) -> None:
        self.keep = keep
        self.max_sessions = max_sessions
        self.max_travel_m = max_travel_m
        self.crop_m = crop_m
        self.slack = slack  # the uploader sends four scans at once by default
        self._lock = threading.Lock()
        self._sessions: OrderedDict[tuple[str, str], list[_Kept]] = OrderedDict()
        self._order = 0

    def __len__(self) -> int:
        """How many robot sessions it keeps scans of."""
        with self._lock:
            return len(self._sessions)

    def window(self, scan: Taken) -> Window | None:
        """The window of ``scan``: the ``keep`` latest kept scans of its session taken before it, of its
        sensor, near it by the odometry, oldest first; None where there are none."""
        with self._lock:
            kept = list(self._sessions.get((scan.robot, scan.session), ()))
        near = [
            k
            for k in kept
            if k.scan.sensor == scan.sensor
            and _before(k, scan)
            and float(np.linalg.norm(k.scan.odometry[:3, 3] - scan.odometry[:3, 3])) <= self.max_travel_m
        ]
        near = sorted(near, key=_taken)[-self.keep :] if self.keep else []
        if not near:
            return None
        return Window(
            tuple(k.points for k in near),
            (*(k.scan.odometry for k in near), scan.odometry),
            all_drawn([k.drawn for k in near]),
        )

    def add(self, scan: Taken, points: F32, drawn: npt.NDArray[np.bool_] | None = None) -> None:
        """Keep a stored scan's points (N, 4) for the windows of the scans after it (the session's
        ``keep + slack`` latest taken), with the returns its Pole-Images were drawn from (``drawn``, (N,)
        bool; None: not known, and the windows it is in draw from their own scan alone)."""
        if not self.keep:
            return
        if drawn is not None and drawn.shape != (len(points),):
            raise ValueError(f"{drawn.shape} drawn returns for a scan of {len(points)}")
        if self.crop_m is not None:
            near = (np.abs(points[:, 0]) <= self.crop_m) & (np.abs(points[:, 1]) <= self.crop_m)
            points = np.ascontiguousarray(points[near])
            drawn = None if drawn is None else drawn[near]
        key = (scan.robot, scan.session)
        with self._lock:
            self._order += 1
            item = _Kept(self._order, scan, points, drawn)
            again = scan.frame is not None
            scans = [k for k in self._sessions.pop(key, []) if not (again and k.scan.frame == scan.frame)]
            scans.append(item)
            self._sessions[key] = sorted(scans, key=_taken)[-(self.keep + self.slack) :]
            while len(self._sessions) > self.max_sessions:
                self._sessions.popitem(last=False)
