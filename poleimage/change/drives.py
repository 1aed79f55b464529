"""Two drives of the same streets compared without a service: ``poleimage changes REF_DIR OBS_DIR``.

The reference drive makes the map as the service makes it from a map drive: each scan's detections are
identified against the poles found so far by its pose (``identify_with_prior``), a pole's position is the
running mean of its sightings, and a pole seen in ``min_sightings`` scans is mapped, its reference the
summed votes of its sightings. The observed drive is then one pass by every pole: after each scan that
detects a mapped pole, the pass so far is judged against the reference by the service's policy
(``tracker.judge_pass``), and the first judgement beyond the threshold proposes the change, as the service
would while the pass comes in.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from poleimage.change.drift import Thresholds
from poleimage.change.evidence import ChangeRegion, Votes
from poleimage.change.tracker import PassJudgement, TrackerConfig, judge_pass, pole_grid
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

    def add(self, world: npt.NDArray[np.float64], votes: Votes) -> None:
        self.sightings += 1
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
    """A proposed change of a pole between the drives: where, the region, its score and threshold."""

    pole: tuple[float, float, float]
    judged: PassJudgement

    @property
    def region(self) -> ChangeRegion:
        return self.judged.evidence.regions[0]

    def to_json(self) -> dict[str, Any]:
        r = self.region
        return {
            "kind": r.kind,
            "pole": {"x": self.pole[0], "y": self.pole[1]},
            "region": {
                "x": r.centre[0],
                "y": r.centre[1],
                "z_min": self.pole[2] + r.z_from_m,
                "z_max": self.pole[2] + r.z_to_m,
                "volume_m3": r.volume_m3,
            },
            "score": self.judged.score,
            "threshold": self.judged.threshold,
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
    found: list[_Pole] = []
    for i, (points, pose) in enumerate(reference):
        result = pipeline.process(points, sensor)
        ident = _identified(result, found, pose, dim) if found else None
        for k, det in enumerate(result.poles):
            world = pose[:3, :3] @ np.array([det.x, det.y, det.z]) + pose[:3, 3]
            j = int(ident.match[k]) if ident is not None else -1
            if j < 0:
                found.append(_Pole(float(world[0]), float(world[1]), float(world[2])))
                j = len(found) - 1
            p = found[j]
            p.add(world, result.votes(k, pole_grid(p.x, p.y, p.z, cfg), pose))
        if progress:
            progress("reference", i + 1, counts[0])
    mapped = [p for p in found if p.sightings >= min_sightings and p.votes is not None]
    grids = [pole_grid(p.x, p.y, p.z, cfg) for p in mapped]
    refs = [Votes.total([p.votes] if p.votes else [], g) for p, g in zip(mapped, grids, strict=True)]
    passes = [Votes.total([], g) for g in grids]
    nearest = [np.inf] * len(mapped)
    proposed: dict[int, DriveChange] = {}
    last: dict[int, float] = {}
    for i, (points, pose) in enumerate(observed):
        result = pipeline.process(points, sensor)
        if mapped and result.poles:
            ident = _identified(result, mapped, pose, dim)
            for k, det in enumerate(result.poles):
                j = int(ident.match[k])
                if j < 0:
                    continue
                passes[j] += result.votes(k, grids[j], pose)
                nearest[j] = min(nearest[j], det.range_m)
                if j in proposed:
                    continue
                judged = judge_pass(grids[j], refs[j], passes[j], nearest[j], thresholds, cfg)
                last[j] = judged.score
                if judged.exceeds:
                    proposed[j] = DriveChange((mapped[j].x, mapped[j].y, mapped[j].z), judged)
        if progress:
            progress("observed", i + 1, counts[1])
    changes = [proposed[j] for j in sorted(proposed)]
    logger.info("%d poles mapped, %d compared, %d changes", len(mapped), len(last), len(changes))
    return DriveComparison(changes, len(mapped), len(last), [last[j] for j in sorted(last)])
