"""Two drives of the same streets compared without a service: ``poleimage changes REF_DIR OBS_DIR``.

The reference drive makes the map as the service makes it from a map drive: each scan's detections are
identified against the poles found so far by its pose (``identify_with_prior``), a pole's position is the
running mean of its sightings, and a pole seen in ``min_sightings`` scans is mapped, its reference the
summed votes of its sightings; a detection the segmenter calls a person or a vehicle (``ScanPoles.movable``)
is no sighting. The observed drive is then one pass by every pole: after each scan that
detects a mapped pole, the pass so far is judged against the reference by the service's policy
(``tracker.judge_pass``, and its lean by ``tracker.judge_tilt``), and the first judgement beyond the
threshold proposes the change, as the service would while the pass comes in; a tilt first, as the service
judges it first.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from poleimage.change.drift import Thresholds
from poleimage.change.evidence import ChangeRegion, CylinderGrid, Votes
from poleimage.change.lean import Lean, lean_deg
from poleimage.change.tracker import (
    PassJudgement,
    TiltJudgement,
    TrackerConfig,
    judge_pass,
    judge_tilt,
    pole_grid,
    reference_lean,
)
from poleimage.errors import PoleImageError
from poleimage.matching import Identification, MapPoles, identify_with_prior
from poleimage.pipeline import ScanPipeline, ScanPoles
from poleimage.sim.dataset import SessionData

logger = logging.getLogger(__name__)
Progress = Callable[[str, int, int], None]
POSE_SIGMA = (0.1, 0.3)  # the drives' poses are taken as good to 0.1 m and 0.3 degrees


@dataclass
class _Pole:
    x: float
    y: float
    z: float
    sightings: int = 0
    votes: Votes | None = None
    leans: list[Lean | None] = field(default_factory=list)
    radii: list[float] = field(default_factory=list)

    def add(
        self, world: npt.NDArray[np.float64], votes: Votes, lean: Lean | None = None, radius_m: float = 0.0
    ) -> None:
        self.sightings += 1
        self.leans.append(lean)
        self.radii.append(radius_m)
        k = self.sightings
        self.x += (world[0] - self.x) / k
        self.y += (world[1] - self.y) / k
        self.z += (world[2] - self.z) / k
        if self.votes is None:
            self.votes = votes
        else:
            self.votes += votes.aligned(self.votes.origin)


@dataclass
class DriveChange:
    """A proposed change of a pole between the drives: where, and the judgement that proposed it: a region
    (``judged``) or a tilt (``tilt``)."""

    pole: tuple[float, float, float]
    judged: PassJudgement | None = None
    tilt: TiltJudgement | None = None

    @property
    def region(self) -> ChangeRegion | None:
        return None if self.judged is None else self.judged.evidence.regions[0]

    def to_json(self) -> dict[str, Any]:
        where = {"x": self.pole[0], "y": self.pole[1]}
        t = self.tilt
        if t is not None and t.current is not None:
            return {
                "kind": "tilted",
                "pole": where,
                "region": None,
                "tilt": {
                    "reference_deg": lean_deg(t.reference),
                    "pass_deg": lean_deg(t.current),
                    "azimuth_deg": t.azimuth_deg,
                },
                "score": t.change_deg,
                "threshold": t.threshold_deg,
                "passes": 1,
                "scans": t.leans,
                "description": f"the pole leans {t.change_deg:.1f}° off its reference",
            }
        assert self.judged is not None
        r = self.judged.evidence.regions[0]
        return {
            "kind": r.kind,
            "pole": where,
            "region": {
                "x": r.centre[0],
                "y": r.centre[1],
                "z_min": self.pole[2] + r.z_from_m,
                "z_max": self.pole[2] + r.z_to_m,
                "volume_m3": r.volume_m3,
            },
            "score": self.judged.score,
            "threshold": self.judged.threshold,
            "rule": self.judged.rule,
            "passes": 1,
            "scans": self.judged.scans,
            "description": self.judged.evidence.text,
        }


@dataclass
class DriveComparison:
    changes: list[DriveChange]
    poles_mapped: int
    poles_compared: int
    scores: list[float] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {
            "changes": [c.to_json() for c in self.changes],
            "poles_mapped": self.poles_mapped,
            "poles_compared": self.poles_compared,
        }


def _poles_of(poles: list[_Pole], dim: int) -> MapPoles:
    return MapPoles(
        np.arange(len(poles), dtype=np.int64),
        np.array([(p.x, p.y) for p in poles], np.float64).reshape(-1, 2),
        np.array([p.z for p in poles], np.float64),
        np.full((len(poles), dim), np.nan, np.float32),
    )


def _identified(
    result: ScanPoles, poles: list[_Pole], pose: npt.NDArray[np.float64], dim: int
) -> Identification:
    known = _poles_of(poles, dim)
    return identify_with_prior(result.xy, result.z, result.descriptors, known, pose, *POSE_SIGMA)


def drive_scans(session: SessionData) -> Iterator[tuple[npt.NDArray[np.float32], npt.NDArray[np.float64]]]:
    """The (points, pose) of every scan of a drive, read as they are needed."""
    for i in range(len(session)):
        yield session.scan(i).points, session.poses[i]


def compare_drives(
    reference: SessionData,
    observed: SessionData,
    pipeline: ScanPipeline,
    thresholds: Thresholds | None = None,
    config: TrackerConfig | None = None,
    min_sightings: int = 5,
    progress: Progress | None = None,
) -> DriveComparison:
    """The changes of ``observed`` against ``reference`` (both with poses, in one world frame)."""
    if len(reference) == 0 or len(observed) == 0:
        raise PoleImageError("both drives need scans")
    return compare_scans(
        drive_scans(reference),
        drive_scans(observed),
        pipeline,
        thresholds,
        config,
        min_sightings,
        progress,
        (len(reference), len(observed)),
        reference.sensor,
    )


@dataclass(frozen=True)
class MappedPole:
    """A pole the reference drive mapped: its base (x, y, z) world frame, its evidence grid, its reference
    (the summed votes of its sightings) and its lean (their median; None where none measured it)."""

    x: float
    y: float
    z: float
    grid: CylinderGrid
    reference: Votes
    lean: Lean | None = None
    radius: float | None = None  # the median of its sightings'


class Sighting(NamedTuple):
    """A mapped pole one scan identified: its index into the mapped poles (``pole``), the scan's votes in
    its grid, its range from the sensor, and its lean (world frame; None where the scan saw too little of
    the shaft)."""

    pole: int
    votes: Votes
    range_m: float
    lean: Lean | None


def map_drive(
    scans: Iterable[tuple[npt.NDArray[np.float32], npt.NDArray[np.float64]]],
    pipeline: ScanPipeline,
    config: TrackerConfig | None = None,
    min_sightings: int = 5,
    sensor: str | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[MappedPole]:
    """The poles a drive of posed scans (points (N, 4) sensor frame, pose (4, 4) sensor to world) maps, as
    the service maps them from a map drive."""
    cfg = config or TrackerConfig()
    dim = pipeline.encoder.config.dim
    found: list[_Pole] = []
    for i, (points, pose) in enumerate(scans):
        result = pipeline.process(points, sensor)
        ident = _identified(result, found, pose, dim) if found else None
        for k, det in enumerate(result.poles):
            if result.movable(k):
                continue  # a person or a vehicle: no pole, and no sighting of one
            world = pose[:3, :3] @ np.array([det.x, det.y, det.z]) + pose[:3, 3]
            j = int(ident.match[k]) if ident is not None else -1
            if j < 0:
                found.append(_Pole(float(world[0]), float(world[1]), float(world[2])))
                j = len(found) - 1
            p = found[j]
            votes = result.votes(k, pole_grid(p.x, p.y, p.z, cfg), pose)
            p.add(world, votes, result.world_lean_of(k, pose), float(det.radius))
        if progress:
            progress(i + 1)
    out = []
    for p in found:
        if p.sightings >= min_sightings and p.votes is not None:
            grid = pole_grid(p.x, p.y, p.z, cfg)
            lean, radius = reference_lean(p.leans, cfg), float(np.median(p.radii))
            out.append(MappedPole(p.x, p.y, p.z, grid, Votes.total([p.votes], grid), lean, radius))
    return out


def observe(
    result: ScanPoles, mapped: list[MappedPole], pose: npt.NDArray[np.float64], dim: int
) -> Iterator[Sighting]:
    """The mapped poles one processed scan identified by its pose."""
    if not mapped or not result.poles:
        return
    ident = _identified(result, [_Pole(m.x, m.y, m.z) for m in mapped], pose, dim)
    for k, det in enumerate(result.poles):
        j = int(ident.match[k])
        if j >= 0:
            yield Sighting(
                j, result.votes(k, mapped[j].grid, pose), float(det.range_m), result.world_lean_of(k, pose)
            )


def compare_scans(
    reference: Iterable[tuple[npt.NDArray[np.float32], npt.NDArray[np.float64]]],
    observed: Iterable[tuple[npt.NDArray[np.float32], npt.NDArray[np.float64]]],
    pipeline: ScanPipeline,
    thresholds: Thresholds | None = None,
    config: TrackerConfig | None = None,
    min_sightings: int = 5,
    progress: Progress | None = None,
    counts: tuple[int, int] = (0, 0),
    sensor: str | None = None,
) -> DriveComparison:
    """``compare_drives`` on (points (N, 4) sensor frame, pose (4, 4) sensor to world) of each scan;
    ``counts``: how many of each there are, for the progress."""
    cfg = config or TrackerConfig()
    dim = pipeline.encoder.config.dim
    tick = (lambda i: progress("reference", i, counts[0])) if progress else None
    mapped = map_drive(reference, pipeline, cfg, min_sightings, sensor, tick)
    passes = [Votes.total([], m.grid) for m in mapped]
    leans: list[list[Lean | None]] = [[] for _ in mapped]
    nearest = [np.inf] * len(mapped)
    proposed: dict[int, DriveChange] = {}
    last: dict[int, float] = {}
    for i, (points, pose) in enumerate(observed):
        result = pipeline.process(points, sensor)
        for j, votes, range_m, lean in observe(result, mapped, pose, dim):
            passes[j] += votes
            leans[j].append(lean)
            nearest[j] = min(nearest[j], range_m)
            if j in proposed:
                continue
            m = mapped[j]
            if m.lean is not None and lean is not None:
                tilt = judge_tilt(m.lean, leans[j], cfg)
                if tilt.exceeds:
                    proposed[j] = DriveChange((m.x, m.y, m.z), tilt=tilt)
                    continue
            judged = judge_pass(
                m.grid, m.reference, passes[j], nearest[j], thresholds, cfg, radius_m=m.radius
            )
            last[j] = judged.score
            if judged.exceeds:
                proposed[j] = DriveChange((m.x, m.y, m.z), judged)
        if progress:
            progress("observed", i + 1, counts[1])
    changes = [proposed[j] for j in sorted(proposed)]
    logger.info("%d poles mapped, %d compared, %d changes", len(mapped), len(last), len(changes))
    return DriveComparison(changes, len(mapped), len(last), [last[j] for j in sorted(last)])
