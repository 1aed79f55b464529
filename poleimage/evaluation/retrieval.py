"""Identification by retrieval: which known pole is this observation? Recall@k and MRR, by method.

Cross-session protocol (simulated data): the database holds one entry per ground-truth pole seen in the
database session, the queries are the observations of the other sessions whose pole is in the database.
Three pairings of views:

- ``scan``: a single-scan image against single-scan images (each pole's database entry is the observation
  nearest ``db_range_m`` from the sensor); queries by range bin.
- ``scan-pass``: a single-scan image against the pass images of the map (what the service does); by range.
- ``pass``: a pass image against pass images.

Within-session protocol (real KITTI samples, one drive): the database holds the first observation of each
pole, the queries are its later observations taken ``min_travel_m`` or more further on.

Learned descriptors are ranked by L2 distance; the handcrafted IRIS baseline by its own distance. Entries
exactly as near as the true one rank before it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.spatial.distance import cdist

from poleimage.descriptor.encoder import Encoder
from poleimage.descriptor.iris import iris_codes, iris_distances
from poleimage.evaluation.detection import RANGE_BINS, RANGE_KEYS
from poleimage.training.tracking import Observations

Protocol = Literal["scan", "scan-pass", "pass"]
Method = Encoder | Literal["iris"]


@dataclass
class Ranks:
    """Ranks (1 = first) of the true database entry, one per query."""

    ranks: list[int] = field(default_factory=list)

    def recall(self, k: int) -> float:
        return float(np.mean(np.array(self.ranks) <= k)) if self.ranks else float("nan")

    @property
    def mrr(self) -> float:
        return float(np.mean(1.0 / np.array(self.ranks))) if self.ranks else float("nan")

    def to_json(self) -> dict[str, float | int]:
        return {
            "queries": len(self.ranks),
            "recall@1": round(self.recall(1), 4),
            "recall@5": round(self.recall(5), 4),
            "recall@10": round(self.recall(10), 4),
            "mrr": round(self.mrr, 4),
        }


@dataclass
class RetrievalSet:
    """Images and labels (ground-truth pole ids) of a database and its queries; query ranges in metres
    (NaN for pass images)."""

    protocol: str
    db_images: npt.NDArray[np.uint8]
    db_labels: npt.NDArray[np.int64]
    q_images: npt.NDArray[np.uint8]
    q_labels: npt.NDArray[np.int64]
    q_range: npt.NDArray[np.float32]


@dataclass
class RetrievalReport:
    data: str
    protocol: str
    database: int
    queries: int
    overall: dict[str, Ranks] = field(default_factory=dict)
    by_range: dict[str, dict[str, Ranks]] = field(default_factory=dict)

    def to_json(self) -> dict[str, object]:
        return {
            "data": self.data,
            "protocol": self.protocol,
            "database_poles": self.database,
            "queries": self.queries,
            "overall": {m: r.to_json() for m, r in self.overall.items()},
            "by_range": {m: {k: r.to_json() for k, r in v.items()} for m, v in self.by_range.items()},
        }


def cross_session_set(
    obs: Observations,
    protocol: Protocol = "scan-pass",
    db_session: int = 0,
    per_pole_bin: int = 2,
    db_range_m: float = 8.0,
    seed: int = 0,
) -> RetrievalSet:
    """The database and queries of the cross-session protocol (see the module docstring).

    per_pole_bin: single-scan queries kept per pole, session and range bin (drawn at random), so that poles
    seen in many scans do not dominate.
    """
    rng = np.random.default_rng(seed)
    of = obs.by_track
    # per (session, pole): its longest track
    best: dict[tuple[int, int], int] = {}
    for t in range(obs.n_tracks):
        g = int(obs.track_gt[t])
        if g < 0:
            continue
        key = (int(obs.track_session[t]), g)
        if key not in best or obs.track_count[t] > obs.track_count[best[key]]:
            best[key] = t
    db_tracks = {g: t for (s, g), t in best.items() if s == db_session}
    poles = sorted(db_tracks)
    if protocol == "scan":
        pick = [
            of[db_tracks[g]][np.argmin(np.abs(obs.obs_range[of[db_tracks[g]]] - db_range_m))] for g in poles
        ]
        db_images = obs.obs_images[pick]
    else:
        db_images = obs.track_images[[db_tracks[g] for g in poles]]
    q_img: list[npt.NDArray[np.uint8]] = []
    q_lab: list[int] = []
    q_rng: list[float] = []
    for (s, g), t in sorted(best.items()):
        if s == db_session or g not in db_tracks:
            continue
        if protocol == "pass":
            q_img.append(obs.track_images[t])
            q_lab.append(g)
            q_rng.append(float("nan"))
            continue
        # every observation of this pole in this session (all its tracks), per range bin
        o_all = np.concatenate(
            [of[int(u)] for u in np.flatnonzero((obs.track_session == s) & (obs.track_gt == g))]
        )
        for lo, hi in RANGE_BINS:
            o = o_all[(obs.obs_range[o_all] >= lo) & (obs.obs_range[o_all] < hi)]
            for k in rng.permutation(o)[:per_pole_bin]:
                q_img.append(obs.obs_images[k])
                q_lab.append(g)
                q_rng.append(float(obs.obs_range[k]))
    rows, cols = obs.obs_images.shape[1:]
    return RetrievalSet(
        protocol,
        db_images,
        np.array(poles, np.int64),
        np.array(q_img, np.uint8).reshape(-1, rows, cols),
        np.array(q_lab, np.int64),
        np.array(q_rng, np.float32),
    )


def within_session_set(
    obs: Observations, poses: npt.NDArray[np.float64], min_travel_m: float = 3.0
) -> RetrievalSet:
    """The real-data protocol: first observation of each pole against its later ones ``min_travel_m`` on.

    poses: (S, 4, 4) of the session's scans, indexed by ``obs.obs_scan``.
    """
    labels = obs.track_gt[obs.obs_track]
    db_idx: list[int] = []
    q_idx: list[int] = []
    for g in sorted(set(labels[labels >= 0].tolist())):
        o = np.flatnonzero(labels == g)
        o = o[np.argsort(obs.obs_scan[o], kind="stable")]
        first = o[0]
        travel = np.linalg.norm(poses[obs.obs_scan[o], :2, 3] - poses[obs.obs_scan[first], :2, 3], axis=1)
        later = o[travel >= min_travel_m]
        db_idx.append(int(first))
        q_idx.extend(int(k) for k in later)
    return RetrievalSet(
        "within-session",
        obs.obs_images[db_idx],
        labels[db_idx],
        obs.obs_images[q_idx],
        labels[q_idx],
        obs.obs_range[q_idx],
    )


def distances(
    method: Method, queries: npt.NDArray[np.uint8], db: npt.NDArray[np.uint8]
) -> npt.NDArray[np.float64]:
    """(Q, D) distances of a method: L2 between descriptors, or the IRIS distance."""
    if isinstance(method, str):
        return iris_distances(iris_codes(queries), iris_codes(db))
    return np.asarray(cdist(method.encode(queries), method.encode(db)), np.float64)


def evaluate_retrieval(
    rs: RetrievalSet,
    methods: dict[str, Method],
    data: str = "",
    progress: Callable[[str], None] | None = None,
) -> RetrievalReport:
    """Rank the database for every query with every method."""
    rep = RetrievalReport(data, rs.protocol, len(rs.db_labels), len(rs.q_labels))
    col = {int(g): k for k, g in enumerate(rs.db_labels)}
    true = np.array([col[int(g)] for g in rs.q_labels], np.int64)
    for name, method in methods.items():
        if progress is not None:
            progress(name)
        d = distances(method, rs.q_images, rs.db_images) if len(true) else np.zeros((0, len(col)))
        d_true = d[np.arange(len(true)), true]
        # ties count against the query: an entry as near as the true one ranks before it (two empty images
        # have the same descriptor, and must not count as found)
        ranks = (d <= d_true[:, None]).sum(axis=1)
        rep.overall[name] = Ranks([int(r) for r in ranks])
        if np.isfinite(rs.q_range).any():
            rep.by_range[name] = {}
            for (lo, hi), key in zip(RANGE_BINS, RANGE_KEYS, strict=True):
                m = (rs.q_range >= lo) & (rs.q_range < hi)
                rep.by_range[name][key] = Ranks([int(r) for r in ranks[m]])
    return rep
