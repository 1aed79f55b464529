"""Scoring pole detection against ground truth, per scan, by range and by kind.

A ground-truth pole *counts* when it lies within ``max_range_m`` of the sensor and (simulated data) has at
least ``min_gt_points`` returns on its shaft in that scan; bollards are left out (too short to serve as
landmarks). Detections and ground truth are paired one-to-one by the Hungarian method within
``match_m``. A detection paired with any ground-truth pole, counted or not, is correct; one paired with none
is a false positive. Recall is over the counted poles; the axis error is over their pairs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from poleimage.detection.poles import DetectionConfig, Pole
from poleimage.detection.window import ScanWindow, detect_in_window
from poleimage.matching.identify import assign_within, pose_from_xyyaw
from poleimage.scan import transform_points
from poleimage.sensors import tell_sensor
from poleimage.sim.dataset import Dataset, GTPole, SessionData

RANGE_BINS = ((0.0, 5.0), (5.0, 10.0), (10.0, 20.0))
RANGE_KEYS = tuple(f"{lo:.0f}-{hi:.0f} m" for lo, hi in RANGE_BINS)
EXCLUDED_KINDS = ("bollard",)


@dataclass
class Tally:
    """Counts of one group of scans or poles."""

    gt: int = 0
    found: int = 0
    detections: int = 0
    correct: int = 0
    errors_m: list[float] = field(default_factory=list)

    @property
    def precision(self) -> float:
        return self.correct / self.detections if self.detections else float("nan")

    @property
    def recall(self) -> float:
        return self.found / self.gt if self.gt else float("nan")

    @property
    def axis_rmse_m(self) -> float:
        return float(np.sqrt(np.mean(np.square(self.errors_m)))) if self.errors_m else float("nan")

    def to_json(self) -> dict[str, float | int]:
        return {
            "gt_poles": self.gt,
            "found": self.found,
            "detections": self.detections,
            "correct": self.correct,
            "precision": round(self.precision, 4),
            "recall": round(self.recall, 4),
            "axis_rmse_m": round(self.axis_rmse_m, 4),
        }


@dataclass
class DetectionReport:
    """Precision, recall and axis error overall, by range bin and (simulated data) by pole kind."""

    data: str
    simulated: bool
    scans: int
    match_m: float
    max_range_m: float
    overall: Tally = field(default_factory=Tally)
    by_range: dict[str, Tally] = field(default_factory=dict)
    by_kind: dict[str, Tally] = field(default_factory=dict)
    median_ms: float = float("nan")
    # how each scan's poles were found: in a window of this many scans, their poses off by (m, degrees),
    # registered or not (``evaluate_detection``)
    window: int = 1
    pose_noise: tuple[float, float] = (0.0, 0.0)
    registered: bool = False

    def to_json(self) -> dict[str, object]:
        return {
            "data": self.data,
            "simulated": self.simulated,
            "scans": self.scans,
            "match_m": self.match_m,
            "max_range_m": self.max_range_m,
            "window": {
                "scans": self.window,
                "pose_noise_m": self.pose_noise[0],
                "pose_noise_deg": self.pose_noise[1],
                "registered": self.registered,
            },
            "median_ms_per_scan": round(self.median_ms, 2),
            "overall": self.overall.to_json(),
            "by_range": {k: t.to_json() for k, t in self.by_range.items()},
            "by_kind": {k: t.to_json() for k, t in self.by_kind.items()},
        }


def _range_key(r: float) -> str | None:
    for (lo, hi), key in zip(RANGE_BINS, RANGE_KEYS, strict=True):
        if lo <= r < hi:
            return key
    return None


def score_scan(
    detections: list[Pole],
    gt_xy: npt.NDArray[np.float64],
    counted: npt.NDArray[np.bool_],
    kinds: list[str],
    report: DetectionReport,
) -> None:
    """Add one scan to ``report``. gt_xy: (P, 2) ground-truth axes in the sensor frame; counted: (P,)."""
    dxy = np.array([[d.x, d.y] for d in detections]).reshape(-1, 2)
    d_in = np.flatnonzero(np.hypot(dxy[:, 0], dxy[:, 1]) < report.max_range_m)
    g_rng = np.hypot(gt_xy[:, 0], gt_xy[:, 1]) if len(gt_xy) else np.zeros(0)
    g_in = np.flatnonzero(g_rng < report.max_range_m + report.match_m)
    pairs: dict[int, int] = {}
    if len(d_in) and len(g_in):
        cost = np.linalg.norm(dxy[d_in][:, None, :] - gt_xy[g_in][None, :, :], axis=2)
        # as many pairs within the match radius as can be made (a far pair's length never counts)
        rows, cols = assign_within(cost, cost < report.match_m)
        pairs = {int(g_in[c]): int(d_in[r]) for r, c in zip(rows, cols, strict=True)}
    matched = set(pairs.values())
    for k in d_in:
        rk = _range_key(float(np.hypot(*dxy[k])))
        tallies = [report.overall] + ([report.by_range.setdefault(rk, Tally())] if rk else [])
        for t in tallies:
            t.detections += 1
            t.correct += int(k in matched)
    for g in np.flatnonzero(counted):
        rk = _range_key(float(g_rng[g]))
        tallies = [report.overall, report.by_kind.setdefault(kinds[g], Tally())]
        if rk:
            tallies.append(report.by_range.setdefault(rk, Tally()))
        for t in tallies:
            t.gt += 1
            if int(g) in pairs:
                t.found += 1
                t.errors_m.append(float(np.linalg.norm(dxy[pairs[int(g)]] - gt_xy[g])))


def _gt_in_sensor_frame(s: SessionData, i: int) -> tuple[list[GTPole], npt.NDArray[np.float64]]:
    poles = list(s.poles)
    if not poles:
        return poles, np.zeros((0, 2))
    world = np.array([[p.x, p.y, 0.0 if np.isnan(p.z) else p.z] for p in poles])
    return poles, transform_points(np.linalg.inv(s.poses[i]), world)[:, :2]


def _noise(rng: np.random.Generator, sigma_m: float, sigma_deg: float) -> npt.NDArray[np.float64]:
    """A random planar pose error (4, 4): x, y ~ N(0, sigma_m), yaw ~ N(0, sigma_deg)."""
    if sigma_m == 0.0 and sigma_deg == 0.0:
        return np.eye(4)
    dx, dy = rng.normal(0.0, sigma_m, 2)
    return pose_from_xyyaw(float(dx), float(dy), 0.0, math.radians(float(rng.normal(0.0, sigma_deg))))


def evaluate_detection(
    ds: Dataset,
    config: DetectionConfig | None = None,
    every: int = 1,
    max_range_m: float = 20.0,
    match_m: float | None = None,
    min_gt_points: int = 15,
    progress: Callable[[int, int], None] | None = None,
    sensor: str | None = None,
    window: int = 1,
    pose_noise: tuple[float, float] = (0.0, 0.0),
    register: bool = False,
    seed: int = 0,
) -> DetectionReport:
    """Run the detector over every ``every``-th scan of ``ds`` and score it (see the module docstring).

    sensor: the sensor the scans are read as (the data set's own where it names one, else told from each
    scan; ``poleimage.sensors``). window: each scan's poles are found in it and the ``window - 1`` scans
    before it in its session, moved by the data set's poses (``poleimage.detection.window``; the odometry a
    robot would give); a pole then counts where the window's scans together saw it with
    ``min_gt_points`` returns. The time is per window. pose_noise: (metres, degrees) of Gaussian error put
    on each of the window's poses (drawn from ``seed``), as a pose prior's would be; register: refine them
    by ICP first, each scan against the one before it (``ScanWindow``).

    match_m defaults to 0.5 m on simulated data and 0.7 m on real data (whose pole map is aligned to the
    scans to about 0.2 m only).
    """
    if every < 1 or window < 1:
        raise ValueError("every and window must be at least 1")
    match = match_m if match_m is not None else (0.5 if ds.simulated else 0.7)
    report = DetectionReport(
        str(ds.root),
        ds.simulated,
        0,
        match,
        max_range_m,
        window=window,
        pose_noise=pose_noise,
        registered=register,
    )
    jobs = [(k, s, i) for k, s in enumerate(ds.sessions) for i in range(0, len(s), every)]
    noise_rng = np.random.default_rng(seed)
    streams: dict[int, tuple[ScanWindow, int]] = {}  # per session: its window and the last frame in it
    times = []
    for n, (k_s, s, i) in enumerate(jobs):
        scan = s.scan(i)
        frames = range(max(0, i - window + 1), i + 1)
        stream, pushed = streams.get(k_s, (ScanWindow(window, register), -1))
        if pushed < frames[0] - 1:  # a gap (every > 1): the window starts again
            stream = ScanWindow(window, register)
        earlier = [(s.scan(k).points, s.poses[k]) for k in frames[:-1] if k > pushed]
        t0 = time.perf_counter()
        read_as = sensor or scan.sensor or tell_sensor(scan.points)
        for pts, pose in earlier:
            stream.push(pts, pose @ _noise(noise_rng, *pose_noise))
        scans, poses = stream.push(scan.points, s.poses[i] @ _noise(noise_rng, *pose_noise))
        streams[k_s] = (stream, i)
        dets = detect_in_window(scans, poses, config, sensor=read_as)  # one scan: detect_poles on it
        times.append(time.perf_counter() - t0)
        poles, gxy = _gt_in_sensor_frame(s, i)
        rng = np.hypot(gxy[:, 0], gxy[:, 1]) if len(gxy) else np.zeros(0)
        if ds.simulated:
            seen: dict[int, int] = {}
            for k in frames:
                for v in s.visibility[k]:
                    seen[v.pole_id] = seen.get(v.pole_id, 0) + v.points
            counted = np.array(
                [seen.get(p.id, 0) >= min_gt_points and p.kind not in EXCLUDED_KINDS for p in poles], bool
            )
        else:
            counted = np.ones(len(poles), bool)
        counted &= rng < max_range_m
        score_scan(dets, gxy, counted, [p.kind for p in poles], report)
        report.scans += 1
        if progress is not None:
            progress(n + 1, len(jobs))
    report.median_ms = float(np.median(times) * 1000) if times else float("nan")
    return report
