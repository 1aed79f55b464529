"""How close simulated scans come to real ones: points per scan, share of ground points, points on a
pole at 5-15 m range, and how cluttered a pole's 3 m are, measured the same way on both.

Surroundings (scans with SemanticKITTI labels only): the Pole-Image of every ground-truth pole at 5-15 m
(its base on the local ground), drawn from every return and from the returns that are not vehicles or
people by their labels; the *static fill* is the share of its cells the latter occupy, the *movable
share* what vehicles and people add to the fill of all returns (1 - static / all, of the medians), and
the *empty* share the poles with nothing static around them.

Texture (scans with labels): on the scan's range image (2048 columns, a row per laser), the pixels whose
nearest return is foliage (or a vehicle): the *holes*, the share of them whose right-hand neighbour holds
no return, and the *jump*, the median relative range difference to a neighbour that holds one. Real
foliage in leaf is as dense as a wall (kitti07: 4.4 % holes, 0.44 % jump); real cars show their windows.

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
from poleimage.segmentation.classes import FOLIAGE, STATIC, VEHICLE, from_semantic_kitti, is_movable
from poleimage.segmentation.range_image import ProjectionConfig, project
from poleimage.sensors import profile, tell_sensor
from poleimage.sim.dataset import Dataset

TEXTURE_COLS = 2048  # about one HDL-64E firing per column


# (pixels, pixels with an empty right neighbour, relative jumps, roughness) of one class on one scan
Texture = tuple[int, int, npt.NDArray[np.float32], npt.NDArray[np.float32]]


@dataclass(frozen=True)
class ScanRealism:
    points: int
    ground_share: float
    pole_points: tuple[int, ...]  # one count per ground-truth pole at 5-15 m
    # per ground-truth pole at 5-15 m, with labels: the Pole-Image fill of the static returns, of all
    static_fill: tuple[float, ...] = ()
    all_fill: tuple[float, ...] = ()
    # per class with labels (static, foliage, vehicle): (pixels, pixels with an empty right neighbour,
    # relative range jumps to a right neighbour with a return, roughness: |r_left + r_right - 2 r| / r where
    # both neighbours hold a return, the measure of the segmenter's roughness channel)
    texture: dict[int, Texture] | None = None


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
    foliage_holes: float = float("nan")
    foliage_jump: float = float("nan")
    vehicle_holes: float = float("nan")
    vehicle_jump: float = float("nan")
    static_rough: float = float("nan")
    foliage_rough: float = float("nan")
    vehicle_rough: float = float("nan")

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
        texture=None if classes is None else texture(pts, classes),
    )


def texture(points: npt.NDArray[np.floating], classes: npt.NDArray[np.uint8]) -> dict[int, Texture] | None:
    """For static returns, foliage and vehicles: (pixels whose nearest return is of the class, of them those
    whose right neighbour holds no return, the relative range jumps to the right neighbours that hold one,
    the roughness where both neighbours hold one), on the range image of the scan's sensor; None when the
    scan fits no known sensor."""
    sensor = tell_sensor(points[:, :3])
    if sensor is None:
        return None
    grid = ProjectionConfig(elevations_deg=profile(sensor).elevations_deg, cols=TEXTURE_COLS)
    proj = project(np.asarray(points[:, :3]), grid)
    rng = proj.nearest_range()
    cls = np.full(rng.shape, 255, np.uint8)
    first = ~proj.behind
    cls[proj.row[first], proj.col[first]] = classes[first]
    right = np.roll(rng, -1, axis=1)  # the image wraps around
    left = np.roll(rng, 1, axis=1)
    out = {}
    for c in (STATIC, FOLIAGE, VEHICLE):
        on = (cls == c) & np.isfinite(rng)
        seen = on & np.isfinite(right)
        jumps = np.abs(right[seen] - rng[seen]) / rng[seen]
        both = seen & np.isfinite(left)
        rough = np.abs(left[both] + right[both] - 2 * rng[both]) / rng[both]
        out[c] = (int(on.sum()), int((on & ~np.isfinite(right)).sum()), jumps, rough)
    return out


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
    tex = [st.texture for st in s if st.texture is not None]

    def holes(c: int) -> float:
        n = sum(t[c][0] for t in tex)
        return sum(t[c][1] for t in tex) / n if n else float("nan")

    def median_of(c: int, k: int) -> float:
        j = np.concatenate([t[c][k] for t in tex]) if tex else np.zeros(0, np.float32)
        return float(np.median(j)) if len(j) else float("nan")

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
        foliage_holes=holes(FOLIAGE),
        foliage_jump=median_of(FOLIAGE, 2),
        vehicle_holes=holes(VEHICLE),
        vehicle_jump=median_of(VEHICLE, 2),
        static_rough=median_of(STATIC, 3),
        foliage_rough=median_of(FOLIAGE, 3),
        vehicle_rough=median_of(VEHICLE, 3),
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
        "foliage_holes",
        "foliage_jump",
        "vehicle_holes",
        "vehicle_jump",
        "static_rough",
        "foliage_rough",
        "vehicle_rough",
    )
    out = {}
    for k in keys:
        a, b = float(getattr(sim, k)), float(getattr(real, k))
        out[k] = abs(a - b) / b if b != 0 else (0.0 if a == 0 else float("inf"))
    return out
