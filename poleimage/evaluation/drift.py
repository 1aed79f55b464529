"""Does descriptor drift tell changed poles from unchanged ones? ROC AUC over pole-session pairs.

For every surveyed pole tracked in the first session (the map's) and in a later one, the drift is the L2
distance between the descriptors of its two pass images (the OR of a track's single-scan images). A pair
is *changed* when a real change of the simulator (an object added, removed or moved) touches the pole's
3 m neighbourhood in that session or before; the rest are unchanged. The AUC is the chance that a changed
pair drifts more than an unchanged one (ties count half); the recall at a false-alarm rate is the share of
changed pairs beyond the drift that that share of unchanged pairs exceeds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.stats import rankdata

from poleimage.descriptor.encoder import Encoder
from poleimage.sim.sessions import Change
from poleimage.training.tracking import Observations


@dataclass(frozen=True)
class DriftSeparation:
    """pairs: pole-session pairs scored; changed: of them with a real change; auc: ROC AUC of drift;
    recall_at: false-alarm rate -> recall of changed pairs."""

    pairs: int
    changed: int
    auc: float
    recall_at: dict[float, float]


def roc_auc(positive: npt.ArrayLike, negative: npt.ArrayLike) -> float:
    """P(score of a positive > score of a negative), ties counting half (Mann-Whitney U); NaN if either is
    empty."""
    pos, neg = np.asarray(positive, np.float64), np.asarray(negative, np.float64)
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    ranks = rankdata(np.concatenate([pos, neg]))
    u = ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2
    return float(u / (len(pos) * len(neg)))


def precision_at_recall(positive: npt.ArrayLike, negative: npt.ArrayLike, recall: float) -> float:
    """The precision where the threshold first lets ``recall`` of the positives through: the threshold is
    the highest score that keeps at least that share (ties at the threshold all pass). NaN if either is
    empty."""
    pos, neg = np.sort(np.asarray(positive, np.float64))[::-1], np.asarray(negative, np.float64)
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    cut = pos[max(math.ceil(recall * len(pos)) - 1, 0)]
    tp, fp = int(np.sum(pos >= cut)), int(np.sum(neg >= cut))
    return tp / (tp + fp)


def recall_at_precision(positive: npt.ArrayLike, negative: npt.ArrayLike, precision: float) -> float:
    """The highest recall at a threshold whose precision is ``precision`` or more (every score a threshold,
    a score passing when at or above it); 0 where none reaches it, NaN if either is empty."""
    pos, neg = np.asarray(positive, np.float64), np.asarray(negative, np.float64)
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    cuts = np.unique(pos)
    tp = len(pos) - np.searchsorted(np.sort(pos), cuts, side="left")
    fp = len(neg) - np.searchsorted(np.sort(neg), cuts, side="left")
    ok = tp / (tp + fp) >= precision
    return float(tp[ok].max() / len(pos)) if ok.any() else 0.0


def drift_pairs(
    obs: Observations, changes: list[Change]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
    """(M, 2) track pairs (the pole's track in session 0, its track in a later session; the longest of each
    where a pole has several) and (M,) whether a change touched the pole by that session."""
    best: dict[tuple[int, int], int] = {}
    for track in np.flatnonzero(obs.track_gt >= 0).tolist():
        key = (int(obs.track_gt[track]), int(obs.track_session[track]))
        if key not in best or obs.track_count[track] > obs.track_count[best[key]]:
            best[key] = track
    pairs, changed = [], []
    for (pole, session), later in sorted(best.items()):
        if session == 0 or (pole, 0) not in best:
            continue
        pairs.append((best[(pole, 0)], later))
        changed.append(any(0 < c.session <= session and pole in c.poles_within_3m for c in changes))
    return np.array(pairs, np.int64).reshape(-1, 2), np.array(changed, bool)


def drift_separation(
    obs: Observations, changes: list[Change], encoder: Encoder, rates: tuple[float, ...] = (0.01, 0.05)
) -> DriftSeparation:
    """ROC AUC of pass-image descriptor drift, changed against unchanged pole-session pairs."""
    pairs, changed = drift_pairs(obs, changes)
    if len(pairs) == 0:
        return DriftSeparation(0, 0, float("nan"), {r: float("nan") for r in rates})
    z = encoder.encode(obs.track_images[np.unique(pairs)])
    row = {int(t): k for k, t in enumerate(np.unique(pairs))}
    drift = np.array([np.linalg.norm(z[row[int(a)]] - z[row[int(b)]]) for a, b in pairs])
    pos, neg = drift[changed], drift[~changed]
    recall = {
        r: float(np.mean(pos > np.quantile(neg, 1 - r))) if len(pos) and len(neg) else float("nan")
        for r in rates
    }
    return DriftSeparation(len(pairs), int(changed.sum()), roc_auc(pos, neg), recall)
