"""Does visibility-aware evidence tell changed poles from unchanged ones? Pole-session pairs, simulated.

Every surveyed pole gets a cylinder grid (``poleimage.change.evidence``); the scans of session 0 within
``pass_range_m`` of it vote its reference, the scans of each later session within that range vote that
session's pass, and the pass's score is the volume of its largest added or removed region (the evidence
itself, on the simulator's poles and poses; ``poleimage eval change-scorer`` measures the learned scorer on
passes replayed through detection and identification, ``training.change_scorer``). A pair is
*changed* when a real change of the simulator touches the pole's 3 m neighbourhood in that session or before.
The poses are the simulator's and the poles its ground truth: this measures the evidence itself, not the
detection or the identification in front of it. Labels come from the bundled segmenter (what the service
has) or, for the bound, from the simulator's truth.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from poleimage.change.evidence import ChangeRegion, CylinderGrid, EvidenceConfig, ScanView, Votes, compare
from poleimage.change.scorer import VolumeScorer
from poleimage.evaluation.drift import roc_auc
from poleimage.segmentation import segment
from poleimage.segmentation.classes import STATIC, from_semantic_kitti
from poleimage.sim.dataset import Dataset, SessionData

logger = logging.getLogger(__name__)
LabelSource = Literal["segmenter", "true"]
Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class PassScore:
    """One pole in one later session: the score of its pass against session 0, the share of its cylinder
    both saw, the scans that voted (reference, pass), and the kinds of the real changes that touched it."""

    pole_id: int
    session: int
    score: float
    compared: float
    scans: tuple[int, int]
    changes: tuple[str, ...]
    regions: tuple[ChangeRegion, ...] = ()

    @property
    def changed(self) -> bool:
        return bool(self.changes)


def confirmed(first: PassScore, second: PassScore, match_m: float = 1.0) -> float:
    """The score two passes of one pole agree on: the largest volume that a region of each, of one kind,
    with centres within ``match_m``, both reach (the smaller of the two); 0 where no regions match."""
    best = 0.0
    for a in first.regions:
        for b in second.regions:
            if a.kind == b.kind and np.hypot(a.centre[0] - b.centre[0], a.centre[1] - b.centre[1]) <= match_m:
                best = max(best, min(a.volume_m3, b.volume_m3))
    return best


def roc_points(pos: np.ndarray, neg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(false-alarm rate, recall) at every threshold of the scores: a pair is flagged when its score
    exceeds the threshold (ties with the threshold are not flagged), from the strictest to none."""
    cuts = np.unique(np.concatenate([pos, neg, [-np.inf]]))[::-1]
    fpr = np.array([(neg > c).mean() if len(neg) else 0.0 for c in cuts])
    tpr = np.array([(pos > c).mean() if len(pos) else 0.0 for c in cuts])
    return fpr, tpr


def roc_png(curves: dict[str, tuple[np.ndarray, np.ndarray]], path: str | Path, title: str) -> None:
    """The ROC curves (label -> (scores of changed pairs, scores of unchanged ones)) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.8, 4.2), dpi=100)
    ax = fig.subplots()
    for label, (pos, neg) in curves.items():
        fpr, tpr = roc_points(pos, neg)
        ax.step(fpr, tpr, where="post", label=f"{label} (AUC {roc_auc(pos, neg):.3f})")
    ax.plot([0, 1], [0, 1], color="#bbb", lw=0.8, ls="--")
    ax.axvline(0.01, color="#d33", lw=0.8, ls=":", label="1 % false alarms")
    ax.set_xlabel("false-alarm rate (unchanged pole-session pairs)")
    ax.set_ylabel("recall (changed pairs)")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.01)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, format="png")


@dataclass(frozen=True)
class EvidenceSeparation:
    """pairs: pole-session pairs scored; changed: of them with a real change; auc: ROC AUC of the score;
    recall_at: false-alarm rate -> recall of changed pairs; by_kind: change kind -> (pairs, recall at the
    first rate). confirmed_*: the same for consecutive passes of a pole (sessions s and s + 1) scored by
    ``confirmed``; a pair is changed when the change was there in both, and left out when it came in
    between."""

    pairs: int
    changed: int
    auc: float
    recall_at: dict[float, float]
    by_kind: dict[str, tuple[int, float]]
    labels: LabelSource
    confirmed_pairs: int = 0
    confirmed_changed: int = 0
    confirmed_auc: float = float("nan")
    confirmed_recall_at: dict[float, float] = field(default_factory=dict)
    curves: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)


def _scan_labels(session: SessionData, i: int, source: LabelSource, points: np.ndarray) -> np.ndarray:
    if source == "true":
        sem, _ = session.labels(i)
        lab = from_semantic_kitti(sem)
        lab[lab == 255] = STATIC  # unlabelled returns of the simulator are ground seen from far
        return lab
    return segment(points).labels


def session_votes(
    session: SessionData,
    grids: dict[int, CylinderGrid],
    source: LabelSource,
    pass_range_m: float,
    progress: Progress | None = None,
    max_range_m: float = 25.0,
) -> tuple[dict[int, Votes], dict[int, float]]:
    """The votes of every pole of ``grids`` from the scans of one session within ``pass_range_m``, and the
    nearest of those scans' sensors came to each pole (horizontally, metres)."""
    ids = np.array(sorted(grids), np.int64)
    xy = np.array([grids[k].base[:2] for k in ids]).reshape(-1, 2)
    votes: dict[int, Votes] = {}
    nearest: dict[int, float] = {}
    for i in range(len(session)):
        pose = session.poses[i]
        dist = np.hypot(*(xy - pose[:2, 3]).T)
        within = dist <= pass_range_m
        near = ids[within]
        for pid, d in zip(near.tolist(), dist[within].tolist(), strict=True):
            nearest[pid] = min(nearest.get(pid, np.inf), d)
        if len(near) == 0:
            continue
        scan = session.scan(i)
        labels = _scan_labels(session, i, source, scan.points)
        view = ScanView.of_scan(scan.points, labels, pose, session.sensor, max_range_m)
        for pid in near.tolist():
            v = grids[pid].votes(view)
            if pid in votes:
                votes[pid] += v
            else:
                votes[pid] = v
        if progress is not None:
            progress(i + 1, len(session))
    return votes, nearest


def evidence_scores(
    ds: Dataset,
    source: LabelSource = "segmenter",
    config: EvidenceConfig | None = None,
    pass_range_m: float = 15.0,
    min_scans: int = 2,
    progress: Progress | None = None,
) -> list[PassScore]:
    """Score every surveyed pole's pass in every later session against session 0."""
    cfg = config or EvidenceConfig()
    grids = {p.id: CylinderGrid.around((p.x, p.y, p.z), cfg) for p in ds.sessions[0].poles}
    reference, _ = session_votes(ds.sessions[0], grids, source, pass_range_m, progress)
    out: list[PassScore] = []
    for s in range(1, len(ds.sessions)):
        current, nearest = session_votes(ds.sessions[s], grids, source, pass_range_m, progress)
        for pid, cur in sorted(current.items()):
            ref = reference.get(pid)
            if ref is None or ref.scans < min_scans or cur.scans < min_scans:
                continue
            ev = compare(grids[pid], ref, cur, nearest[pid], VolumeScorer())
            touching = (c.kind for c in ds.changes if 0 < c.session <= s and c.touches(pid))
            kinds = tuple(sorted(set(touching)))
            scans = (ref.scans, cur.scans)
            out.append(PassScore(pid, s, ev.score, ev.compared, scans, kinds, ev.regions[:5]))
        logger.info("session %d: %d poles compared", s, len(current))
    return out


def _recall(of: np.ndarray, neg: np.ndarray, rate: float) -> float:
    """The share of ``of`` above the threshold that at most ``rate`` of the negatives exceed (the order
    statistic, never interpolated, so few negatives do not loosen it)."""
    if len(of) == 0 or len(neg) == 0:
        return float("nan")
    return float(np.mean(of > np.quantile(neg, 1 - rate, method="higher")))


def separation(
    scores: list[PassScore], source: LabelSource, rates: tuple[float, ...] = (0.01, 0.05)
) -> EvidenceSeparation:
    """ROC AUC and recall at false-alarm rates of the scores, changed against unchanged pairs, of single
    passes and of consecutive passes confirmed."""
    if not rates:
        raise ValueError("separation needs at least one false-alarm rate")
    score = np.array([p.score for p in scores])
    changed = np.array([p.changed for p in scores], bool)
    pos, neg = score[changed], score[~changed]
    kinds = sorted({k for p in scores for k in p.changes})
    by_kind = {}
    for k in kinds:
        of = np.array([p.score for p in scores if k in p.changes])
        by_kind[k] = (len(of), _recall(of, neg, rates[0]))
    by_pole = {(p.pole_id, p.session): p for p in scores}
    both, both_changed = [], []
    for (pid, s), first in sorted(by_pole.items()):
        second = by_pole.get((pid, s + 1))
        if second is None or first.changed != second.changed:
            continue
        both.append(confirmed(first, second))
        both_changed.append(first.changed)
    c_score, c_changed = np.array(both, np.float64), np.array(both_changed, bool)
    c_pos, c_neg = c_score[c_changed], c_score[~c_changed]
    return EvidenceSeparation(
        pairs=len(scores),
        changed=int(changed.sum()),
        auc=roc_auc(pos, neg),
        recall_at={r: _recall(pos, neg, r) for r in rates},
        by_kind=by_kind,
        labels=source,
        confirmed_pairs=len(both),
        confirmed_changed=int(c_changed.sum()),
        confirmed_auc=roc_auc(c_pos, c_neg),
        confirmed_recall_at={r: _recall(c_pos, c_neg, r) for r in rates},
        curves={"one pass": (pos, neg), "two passes confirmed": (c_pos, c_neg)},
    )
