"""Semi-real change cases on real scans: a box of street-furniture size ray-cast into the real scans of a
later pass near a real pole (every return whose ray meets the box stops on it), then the pass compared with
a reference pass of the same street by the change policy (``poleimage.change.drives``). The same passes
without a box say how many proposals unchanged real scans raise.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from poleimage.change.drift import Thresholds
from poleimage.change.drives import DriveComparison, compare_scans
from poleimage.change.tracker import TrackerConfig
from poleimage.pipeline import ScanPipeline

logger = logging.getLogger(__name__)
Scans = Sequence[tuple[npt.NDArray[np.float32], npt.NDArray[np.float64]]]
F64 = npt.NDArray[np.float64]
BOXES = {  # name -> (length, width, height), metres: a bin, a cabinet, a planter
    "bin 0.5x0.5x1.0": (0.5, 0.5, 1.0),
    "cabinet 0.8x0.4x1.2": (0.8, 0.4, 1.2),
    "planter 0.4x0.4x0.6": (0.4, 0.4, 0.6),
}
FOUND_M = 1.0  # a proposed region's centre this near the box's is the box found


def insert_box(
    points: npt.NDArray[np.float32], pose: F64, centre: F64, size: tuple[float, float, float], yaw: float
) -> npt.NDArray[np.float32]:
    """points (N, 4) sensor frame with a box standing at ``centre`` (x, y and the height of its bottom,
    world frame), ``size`` (length along ``yaw``, width, height) metres: each return whose ray from the
    sensor meets the box before it ends moves to where the ray enters the box (slab test)."""
    rot, t = pose[:3, :3], pose[:3, 3]
    c, s = math.cos(yaw), math.sin(yaw)
    # the box's frame: x along yaw, y across, z up from its bottom; world -> box is Rz(-yaw) (q - centre)
    to_box = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    base = np.asarray(centre, np.float64)
    origin = to_box @ (t - base)
    ends = (points[:, :3].astype(np.float64) @ rot.T + t - base) @ to_box.T
    d = ends - origin  # the rays, box frame, from the sensor (t = 0) to the return (t = 1)
    lo = np.array([-size[0] / 2, -size[1] / 2, 0.0])
    hi = np.array([size[0] / 2, size[1] / 2, size[2]])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - origin) / d, (hi - origin) / d
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (t_near <= t_far) & (t_near > 0.0) & (t_near < 1.0)
    out = points.copy()
    sensor_pts = points[hit, :3].astype(np.float64)
    out[hit, :3] = (sensor_pts * t_near[hit, None]).astype(np.float32)
    return out


@dataclass
class SemiRealReport:
    """cases: boxes put in; found: of them proposed within ``FOUND_M``; by_box: name -> (cases, found);
    unchanged_proposals: proposals of the passes without a box; poles_compared: of the reference's
    poles, how many the later pass saw again."""

    cases: int
    found: int
    by_box: dict[str, tuple[int, int]] = field(default_factory=dict)
    unchanged_proposals: int = 0
    poles_compared: int = 0
    false_with_box: int = 0


def semireal_cases(
    reference: Scans,
    observed: Scans,
    pipeline: ScanPipeline,
    poles_xy: F64,
    thresholds: Thresholds | None = None,
    config: TrackerConfig | None = None,
    distance_m: float = 1.5,
    max_range_m: float = 15.0,
    progress: Callable[[int, int], None] | None = None,
    boxes: dict[str, tuple[float, float, float]] | None = None,
) -> SemiRealReport:
    """Boxes of ``BOXES`` put ``distance_m`` from each real pole (``poles_xy``, world frame: the ground
    truth) within ``max_range_m`` of the later pass, on the side its first scan sees, one case per pole
    and box; each case's pass compared with the reference."""
    cfg = config or TrackerConfig()
    shapes = BOXES if boxes is None else boxes

    def compare(obs: Scans) -> DriveComparison:
        return compare_scans(reference, obs, pipeline, thresholds, cfg, min_sightings=2)

    plain = compare(observed)
    sensor0 = observed[0][1][:3, 3]
    near = [p for p in np.asarray(poles_xy, np.float64) if math.hypot(*(p - sensor0[:2])) <= max_range_m]
    report = SemiRealReport(0, 0, {}, len(plain.changes), plain.poles_compared)
    total = len(near) * len(shapes)
    for k, (x, y) in enumerate(near):
        toward = math.atan2(sensor0[1] - y, sensor0[0] - x)
        for j, (name, size) in enumerate(shapes.items()):
            # beside the pole, toward the sensor and off to one side (not hiding the pole itself)
            side = toward + (0.6 if (k + j) % 2 else -0.6)
            bx, by = x + distance_m * math.cos(side), y + distance_m * math.sin(side)
            ground = _ground_height(observed, bx, by)
            box = np.array([bx, by, ground])
            obs = [(insert_box(p, pose, box, size, side), pose) for p, pose in observed]
            res = compare(obs)
            hits = [
                c
                for c in res.changes
                if c.region is not None
                and math.hypot(c.region.centre[0] - bx, c.region.centre[1] - by) <= FOUND_M
            ]
            n, f = report.by_box.get(name, (0, 0))
            report.by_box[name] = (n + 1, f + int(bool(hits)))
            report.cases += 1
            report.found += int(bool(hits))
            report.false_with_box += len(res.changes) - len(hits)
            if progress:
                progress(k * len(shapes) + j + 1, total)
    return report


def _ground_height(scans: Scans, x: float, y: float, radius_m: float = 1.5) -> float:
    """The ground's height at (x, y), world frame: a low quantile of the returns' heights around it."""
    zs = []
    for p, pose in scans:
        w = p[:, :3].astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
        sel = np.hypot(w[:, 0] - x, w[:, 1] - y) <= radius_m
        zs.append(w[sel, 2])
    z = np.concatenate(zs) if zs else np.zeros(0)
    return float(np.quantile(z, 0.05)) if len(z) else float(scans[0][1][2, 3] - 1.73)
