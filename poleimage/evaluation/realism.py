"""How close simulated scans come to real ones: points per scan, share of ground points, points on a
pole at 5-15 m range, and how cluttered a pole's 3 m are, measured the same way on both.

Surroundings (scans with SemanticKITTI labels only): the Pole-Image of every ground-truth pole at 5-15 m
(its base on the local ground), drawn from every return and from the returns that are not vehicles or
people by their labels; the *static fill* is the share of its cells the latter occupy, the *movable
share* what vehicles and people add to the fill of all returns (1 - static / all, of the medians), and
the *empty* share the poles with nothing static around them.

Points on a pole: returns within ``pole_radius_m`` (horizontally) of the pole's axis and more than
``above_ground_m`` above the local ground, for every ground-truth pole 5-15 m from the sensor. Bollards are
left out of the simulated poles: the real ground truth (SemanticKITTI poles and trunks) has none.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from poleimage.descriptor.image import pole_image
from poleimage.detection.ground import estimate_ground
from poleimage.errors import ScanFormatError
from poleimage.scan import Scan, transform_points
from poleimage.segmentation.classes import from_semantic_kitti, is_movable
from poleimage.sim.dataset import Dataset


@dataclass(frozen=True)
class ScanRealism:
    points: int
    ground_share: float
    pole_points: tuple[int, ...]  # one count per ground-truth pole at 5-15 m
    # per ground-truth pole at 5-15 m, with labels: the Pole-Image fill of the static returns, of all
    static_fill: tuple[float, ...] = ()
    all_fill: tuple[float, ...] = ()


@dataclass(frozen=True)
class RealismSummary:
    """Medians over scans (points, ground share) and over poles (points on a pole at 5-15 m)."""

    scans: int
    points_per_scan: float
    ground_share: float
    poles_5_15m: int
    points_on_pole_5_15m: float
    labelled_poles: int = 0
    static_fill: float = float("nan")
    all_fill: float = float("nan")
    movable_share: float = float("nan")
    empty_share: float = float("nan")

    def to_json(self) -> dict[str, float | int]:
        return asdict(self)


def scan_realism(
    scan: Scan,
    poles_xy: npt.NDArray[np.float64],
    r_min: float = 5.0,
    r_max: float = 15.0,
    pole_radius_m: float = 0.3,
    above_ground_m: float = 0.3,
    classes: npt.NDArray[np.uint8] | None = None,
) -> ScanRealism:
    """Realism figures of one scan with a pose; ``poles_xy`` (P, 2) world-frame axes of the poles;
    ``classes`` (N,): the returns' classes (``from_semantic_kitti``), for the surroundings."""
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
    static_fill, all_fill = [], []
    keep = None if classes is None else ~is_movable(classes)
    to_sensor = np.linalg.inv(scan.pose)
    for pole in poles_xy[(rng_m >= r_min) & (rng_m <= r_max)]:
        d2 = ((world[:, :2] - pole) ** 2).sum(axis=1)
        counts.append(int((high & (d2 < pole_radius_m**2)).sum()))
        if keep is not None:
            x, y, _ = to_sensor[:3, :3] @ np.array([pole[0], pole[1], scan.pose[2, 3]]) + to_sensor[:3, 3]
            base = float(model.height_at(np.array([x]), np.array([y]))[0])
            anchor = _Axis(float(x), float(y), base if np.isfinite(base) else -1.73, 0.15)
            static_fill.append(float(pole_image(pts[keep], anchor).mean()))
            all_fill.append(float(pole_image(pts, anchor).mean()))
    return ScanRealism(
        points=len(scan),
        ground_share=float(ground.mean()),
        pole_points=tuple(counts),
        static_fill=tuple(static_fill),
        all_fill=tuple(all_fill),
    )


@dataclass(frozen=True)
class _Axis:
    x: float
    y: float
    z: float
    radius: float


def dataset_realism(ds: Dataset, every: int = 1, skip_kinds: tuple[str, ...] = ()) -> list[ScanRealism]:
    """Realism figures of every ``every``-th scan of each session, against the session's ground-truth
    poles (those of ``skip_kinds`` left out)."""
    if every < 1:
        raise ValueError("every must be at least 1")
    out = []
    for s in ds.sessions:
        xy = np.array([[p.x, p.y] for p in s.poles if p.kind not in skip_kinds]).reshape(-1, 2)
        labelled = (s.root / "labels").is_dir()
        for i in range(0, len(s), every):
            classes = from_semantic_kitti(s.labels(i)[0]) if labelled else None
            out.append(scan_realism(s.scan(i), xy, classes=classes))
    return out


def summarise(stats: Iterable[ScanRealism]) -> RealismSummary:
    s = list(stats)
    if not s:
        raise ValueError("no scans to summarise")
    counts = [c for st in s for c in st.pole_points]
    static = np.array([f for st in s for f in st.static_fill])
    every = np.array([f for st in s for f in st.all_fill])
    labelled = len(static) > 0
    return RealismSummary(
        scans=len(s),
        points_per_scan=float(np.median([st.points for st in s])),
        ground_share=float(np.median([st.ground_share for st in s])),
        poles_5_15m=len(counts),
        points_on_pole_5_15m=float(np.median(counts)) if counts else float("nan"),
        labelled_poles=len(static),
        static_fill=float(np.median(static)) if labelled else float("nan"),
        all_fill=float(np.median(every)) if labelled else float("nan"),
        movable_share=float(1.0 - np.median(static) / np.median(every)) if labelled else float("nan"),
        empty_share=float((static == 0).mean()) if labelled else float("nan"),
    )


def relative_gaps(sim: RealismSummary, real: RealismSummary) -> dict[str, float]:
    """|sim - real| / real for each figure compared (NaN without labelled scans on a side; inf where the
    real figure is 0 and the simulated one is not)."""
    keys = (
        "points_per_scan",
        "ground_share",
        "points_on_pole_5_15m",
        "static_fill",
        "movable_share",
        "empty_share",
    )
    out = {}
    for k in keys:
        a, b = float(getattr(sim, k)), float(getattr(real, k))
        out[k] = abs(a - b) / b if b != 0 else (0.0 if a == 0 else float("inf"))
    return out
