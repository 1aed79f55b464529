"""Training and measuring the change scorer on a simulated city: the service's map and passes replayed.

Session 0 is the map drive, mapped as the service maps one (``drives.map_drive``: the pipeline's
detections identified by pose, a pole mapped after five sightings, its reference the votes of its
sightings). Every later session is one pass by each mapped pole it identifies: the votes of all its scans
that identified the pole, compared with the reference (``evidence.compare``). A region is a real change when
a change of the simulator present by that session lies within ``match_m`` of its centre (the new place of
an object added or moved, the old place of one removed or moved); a pass is changed when a change touches
its pole's 3 m (the simulator's ground-truth pole within 1 m of the mapped one), unchanged when none does.

    passes = replay(load_dataset("/tmp/city21"), ScanPipeline(Encoder.load(None)))
    scorer = fit_scorer(passes)
    held_out = replay(load_dataset("/tmp/city7"), pipeline)
    table = measure(held_out, {"learned": scorer, "volume": VolumeScorer()})
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from poleimage.change.drives import drive_scans, map_drive, observe
from poleimage.change.evidence import ChangeRegion, CylinderGrid, Evidence, Votes, compare
from poleimage.change.scorer import FEATURES, TRAINED_FEATURES, RegionScorer, Scorer, VolumeScorer
from poleimage.change.tracker import TrackerConfig
from poleimage.errors import PoleImageError
from poleimage.evaluation.drift import precision_at_recall, recall_at_precision, roc_auc
from poleimage.pipeline import ScanPipeline
from poleimage.sim.dataset import Dataset
from poleimage.sim.sessions import Change

logger = logging.getLogger(__name__)
Truth = Literal["changed", "unchanged", "unknown"]
Judged = Literal["each_scan", "last"]
Progress = Callable[[str, int, int], None]
MATCH_M = 2.0  # a region this near a real change (its centre, horizontally) is that change
POLE_MATCH_M = 1.0  # a mapped pole this near a ground-truth pole is that pole


@dataclass(frozen=True)
class ReplayedPass:
    """One mapped pole's pass in one session: its regions (features computed) and whether each is a real
    change, the pole's truth, its scans and nearest range, the votes compared (the pole's grid, its
    reference and the pass), from which other evidence settings can be tried, and ``judged``: the regions
    of the pass as the service judges it, after each of its scans from the ``min_pass_scans``-th on (the
    last of them ``regions``), each as (features (R, F), volumes (R,))."""

    session: int
    pole: int
    truth: Truth
    kinds: tuple[str, ...]
    scans: int
    nearest_m: float
    regions: tuple[ChangeRegion, ...]
    real: tuple[bool, ...]
    grid: CylinderGrid = field(repr=False)
    reference: Votes = field(repr=False)
    current: Votes = field(repr=False)
    judged: tuple[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]], ...] = field(repr=False)


def _places(change: Change) -> list[tuple[float, float]]:
    out = [(change.position[0], change.position[1])]
    if change.from_position is not None:
        out.append((change.from_position[0], change.from_position[1]))
    return out


def replay(
    ds: Dataset,
    pipeline: ScanPipeline,
    config: TrackerConfig | None = None,
    min_sightings: int = 5,
    progress: Progress | None = None,
) -> list[ReplayedPass]:
    """Every mapped pole's pass in every session after the map drive (session 0) of a simulated city."""
    if not ds.simulated or len(ds.sessions) < 2:
        raise PoleImageError(f"{ds.root}: the change scorer needs a simulated city of two or more sessions")
    cfg = config or TrackerConfig()
    dim = pipeline.encoder.config.dim
    map_session = ds.sessions[0]
    n0 = len(map_session)
    tick = (lambda i: progress("map drive", i, n0)) if progress else None
    mapped = map_drive(drive_scans(map_session), pipeline, cfg, min_sightings, map_session.sensor, tick)
    gt = map_session.poles
    gt_xy = np.array([(p.x, p.y) for p in gt], np.float64).reshape(-1, 2)
    truth_pole: list[int | None] = []
    for m in mapped:
        d = np.hypot(*(gt_xy - [m.x, m.y]).T) if len(gt_xy) else np.zeros(0)
        truth_pole.append(gt[int(d.argmin())].id if len(d) and d.min() <= POLE_MATCH_M else None)
    volume = VolumeScorer()
    out: list[ReplayedPass] = []
    for s in range(1, len(ds.sessions)):
        session = ds.sessions[s]
        passes = [Votes.total([], m.grid) for m in mapped]
        nearest = [np.inf] * len(mapped)
        judged: list[list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]]] = [[] for _ in mapped]
        last: list[Evidence | None] = [None] * len(mapped)  # the whole pass: its last judgement
        for i, (points, pose) in enumerate(drive_scans(session)):
            result = pipeline.process(points, session.sensor)
            for j, votes, range_m, _ in observe(result, mapped, pose, dim):
                passes[j] += votes
                nearest[j] = min(nearest[j], range_m)
                if passes[j].scans >= cfg.min_pass_scans:
                    # the service judges the pass so far after each scan: what a threshold must hold
                    so_far = compare(mapped[j].grid, mapped[j].reference, passes[j], nearest[j], volume)
                    judged[j].append(_table(so_far.regions))
                    last[j] = so_far
            if progress:
                progress(f"session {s}", i + 1, len(session))
        present = [c for c in ds.changes if 0 < c.session <= s]
        places = np.array([xy for c in present for xy in _places(c)], np.float64).reshape(-1, 2)
        for j, m in enumerate(mapped):
            ev = last[j]
            if ev is None:  # fewer than ``min_pass_scans`` scans: a pass that cannot propose
                continue
            real = tuple(
                bool(len(places)) and bool(np.hypot(*(places - r.centre[:2]).T).min() <= MATCH_M)
                for r in ev.regions
            )
            pid = truth_pole[j]
            kinds = () if pid is None else tuple(sorted({c.kind for c in present if c.touches(pid)}))
            truth: Truth = "unknown" if pid is None else ("changed" if kinds else "unchanged")
            out.append(
                ReplayedPass(
                    s,
                    j,
                    truth,
                    kinds,
                    passes[j].scans,
                    nearest[j],
                    ev.regions,
                    real,
                    m.grid,
                    m.reference,
                    passes[j],
                    tuple(judged[j]),
                )
            )
        logger.info("session %d: %d passes", s, sum(p.session == s for p in out))
    return out


def _table(regions: tuple[ChangeRegion, ...]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    feats = np.array([r.features for r in regions], np.float64).reshape(-1, len(FEATURES))
    return feats, np.array([r.volume_m3 for r in regions], np.float64)


def region_table(passes: list[ReplayedPass]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """The features (M, F) of every region of the passes and whether each is a real change (M,)."""
    rows = [r.features for p in passes for r in p.regions]
    real = [x for p in passes for x in p.real]
    return np.array(rows, np.float64).reshape(-1, len(FEATURES)), np.array(real, bool)


def pass_scores(
    passes: list[ReplayedPass], scorer: Scorer, judged: Judged = "each_scan"
) -> npt.NDArray[np.float64]:
    """Each pass's score under ``scorer``: its best region's, 0 without regions. ``judged``: "each_scan"
    the highest over the judgements after each of its scans (what the service proposes by: the first
    beyond the threshold), "last" the whole pass's."""
    out = np.zeros(len(passes))
    for k, p in enumerate(passes):
        tables = p.judged if judged == "each_scan" else (_table(p.regions),)
        out[k] = max((float(scorer.score(f, v).max()) for f, v in tables if len(v)), default=0.0)
    return out


def fit_scorer(
    passes: list[ReplayedPass],
    l2: float = 1e-3,
    false_alarm_rate: float = 0.01,
    trained_on: str = "",
    features: tuple[str, ...] = TRAINED_FEATURES,
) -> RegionScorer:
    """The logistic regression of the regions' truth on their ``features`` (the whole passes' regions), its
    default threshold the score ``false_alarm_rate`` of the unchanged passes exceed at any of their
    judgements (the service proposes at the first beyond it)."""
    x, y = region_table(passes)
    scorer = RegionScorer.fit(x, y, l2, features, trained_on=trained_on)
    quiet = [p for p in passes if p.truth == "unchanged"]
    if not quiet:
        raise PoleImageError("no unchanged passes to set the default threshold on")
    neg = pass_scores(quiet, scorer)
    return scorer.with_threshold(float(np.quantile(neg, 1 - false_alarm_rate, method="higher")))


@dataclass(frozen=True)
class ScorerMeasure:
    """A scorer on replayed passes: changed and unchanged passes, ROC AUC, recall at false-alarm rates
    (at the threshold that rate of unchanged passes exceed, set on these passes: ``threshold_at``), and at
    its own default threshold the recall and the false-alarm rate; the headline operating points, precision at
    recall 0.9 and recall at precision 0.8, over these passes (so at their share of changed ones)."""

    changed: int
    unchanged: int
    auc: float
    recall_at: dict[float, float]
    threshold_at: dict[float, float]  # the threshold of each rate: a ``POLEIMAGE_CHANGE_THRESHOLD`` to use
    default_threshold: float
    recall_at_default: float
    false_alarms_at_default: float
    precision_at_recall_90: float  # the headline operating points, over these passes
    recall_at_precision_80: float
    scores: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] = field(
        default_factory=lambda: (np.zeros(0), np.zeros(0)), repr=False
    )  # of the changed passes, of the unchanged ones: for ``evaluation.evidence.roc_png``

    def to_json(self) -> dict[str, object]:
        return {
            "changed": self.changed,
            "unchanged": self.unchanged,
            "auc": self.auc,
            "recall_at": {str(k): v for k, v in self.recall_at.items()},
            "threshold_at": {str(k): v for k, v in self.threshold_at.items()},
            "default_threshold": self.default_threshold,
            "recall_at_default": self.recall_at_default,
            "false_alarms_at_default": self.false_alarms_at_default,
            "precision_at_recall_0.9": self.precision_at_recall_90,
            "recall_at_precision_0.8": self.recall_at_precision_80,
        }


def measure(
    passes: list[ReplayedPass], scorers: Mapping[str, Scorer], rates: tuple[float, ...] = (0.01, 0.05, 0.1)
) -> dict[str, ScorerMeasure]:
    """Each scorer's separation of changed from unchanged passes (passes of unknown poles left out), a
    pass scored as the service judges it: its highest score after any of its scans."""
    changed = np.array([p.truth == "changed" for p in passes])
    unchanged = np.array([p.truth == "unchanged" for p in passes])
    if not changed.any() or not unchanged.any():
        raise PoleImageError("measuring a scorer needs changed and unchanged passes")
    out = {}
    for name, scorer in scorers.items():
        score = pass_scores(passes, scorer)
        pos, neg = score[changed], score[unchanged]
        cut = {r: float(np.quantile(neg, 1 - r, method="higher")) for r in rates}
        th = scorer.default_threshold
        out[name] = ScorerMeasure(
            int(changed.sum()),
            int(unchanged.sum()),
            roc_auc(pos, neg),
            {r: float(np.mean(pos > c)) for r, c in cut.items()},
            cut,
            th,
            float(np.mean(pos > th)),
            float(np.mean(neg > th)),
            precision_at_recall(pos, neg, 0.9),
            recall_at_precision(pos, neg, 0.8),
            (pos, neg),
        )
    return out
