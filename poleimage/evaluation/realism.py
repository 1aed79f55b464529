"""How close simulated scans come to real ones: points per scan, share of ground points, and points on a
pole at 5-15 m range, measured the same way on both.

Points on a pole: returns within ``pole_radius_m`` (horizontally) of the pole's axis and more than
``above_ground_m`` above the local ground, for every ground-truth pole 5-15 m from the sensor. Bollards are
left out of the simulated poles: the real ground truth (SemanticKITTI poles and trunks) has none.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from poleimage.detection.ground import estimate_ground
from poleimage.errors import ScanFormatError
from poleimage.scan import Scan, transform_points
from poleimage.sim.dataset import Dataset


@dataclass(frozen=True)
class ScanRealism:
    points: int
    ground_share: float
    pole_points: tuple[int, ...]  # one count per ground-truth pole at 5-15 m


@dataclass(frozen=True)
class RealismSummary:
    """Medians over scans (points, ground share) and over poles (points on a pole at 5-15 m)."""

    scans: int
    points_per_scan: float
    ground_share: float
    poles_5_15m: int
    points_on_pole_5_15m: float

    def to_json(self) -> dict[str, float | int]:
        return asdict(self)


def scan_realism(
    scan: Scan,
    poles_xy: npt.NDArray[np.float64],
    r_min: float = 5.0,
    r_max: float = 15.0,
    pole_radius_m: float = 0.3,
    above_ground_m: float = 0.3,
) -> ScanRealism:
    """Realism figures of one scan with a pose; ``poles_xy`` (P, 2) world-frame axes of the poles."""
    if scan.pose is None:
        raise ScanFormatError("scan_realism needs a scan with a pose")
    model, ground = estimate_ground(scan.points)
    pts = scan.points
    h = model.height_at(pts[:, 0], pts[:, 1])
    high = np.isfinite(h) & (pts[:, 2] - h > above_ground_m)
    world = transform_points(scan.pose, pts[:, :3])
    sensor_xy = scan.pose[:2, 3]
    rng_m = np.linalg.norm(poles_xy - sensor_xy, axis=1) if len(poles_xy) else np.zeros(0)
    counts = []
    for pole in poles_xy[(rng_m >= r_min) & (rng_m <= r_max)]:
        d2 = ((world[:, :2] - pole) ** 2).sum(axis=1)
        counts.append(int((high & (d2 < pole_radius_m**2)).sum()))
    return ScanRealism(points=len(scan), ground_share=float(ground.mean()), pole_points=tuple(counts))


def dataset_realism(ds: Dataset, every: int = 1, skip_kinds: tuple[str, ...] = ()) -> list[ScanRealism]:
    """Realism figures of every ``every``-th scan of each session, against the session's ground-truth
    poles (those of ``skip_kinds`` left out)."""
    if every < 1:
        raise ValueError("every must be at least 1")
    out = []
    for s in ds.sessions:
        xy = np.array([[p.x, p.y] for p in s.poles if p.kind not in skip_kinds]).reshape(-1, 2)
        out += [scan_realism(s.scan(i), xy) for i in range(0, len(s), every)]
    return out


def summarise(stats: Iterable[ScanRealism]) -> RealismSummary:
    s = list(stats)
    if not s:
        raise ValueError("no scans to summarise")
    counts = [c for st in s for c in st.pole_points]
    return RealismSummary(
        scans=len(s),
        points_per_scan=float(np.median([st.points for st in s])),
        ground_share=float(np.median([st.ground_share for st in s])),
        poles_5_15m=len(counts),
        points_on_pole_5_15m=float(np.median(counts)) if counts else float("nan"),
    )


def relative_gaps(sim: RealismSummary, real: RealismSummary) -> dict[str, float]:
    """|sim - real| / real for each figure compared."""
    keys = ("points_per_scan", "ground_share", "points_on_pole_5_15m")
    return {k: abs(getattr(sim, k) - getattr(real, k)) / getattr(real, k) for k in keys}
