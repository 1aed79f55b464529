"""Identification in a map too large to search whole per scan (a fleet's city or country: 10^6 poles).

``LargeMap`` keeps two indexes, built once per map version: a k-d tree of the poles' positions (scipy) for
the region around a pose prior, and an approximate nearest-neighbour index of their descriptors (FAISS,
HNSW on inner products of the unit descriptors) for scans without a prior. Both hand a small part of the
map to the identification of ``identify``: the poles within reach of the prior, or the neighbourhoods of the
map poles whose descriptors are nearest to the scan's. Without a prior only descriptor hypotheses are made
(pairs of nearest neighbours whose distance matches the detections'); the constellation of pole pairs is
not searched over a whole country.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from poleimage.matching.identify import (
    Identification,
    MapPoles,
    MatchConfig,
    PairIndex,
    identify_with_prior,
    identify_without_prior,
)

logger = logging.getLogger(__name__)
F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
I64 = npt.NDArray[np.int64]


@dataclass(frozen=True)
class AnnConfig:
    """HNSW graph degree ``m``, build effort ``ef_construction``, search effort ``ef_search``."""

    m: int = 48
    ef_construction: int = 80
    ef_search: int = 512


class LargeMap:
    """A map of many poles with its position and descriptor indexes. Poles without a descriptor (NaN rows)
    are found by position only."""

    def __init__(self, poles: MapPoles, ann: AnnConfig | None = None, reach_m: float = 31.0) -> None:
        import faiss

        self.poles = poles
        self.ann_config = ann or AnnConfig()
        self.reach_m = reach_m  # detections within the pipeline's range plus the identification's gate
        self.tree = cKDTree(poles.xy)
        have = ~np.isnan(poles.descriptors).any(axis=1)
        self.described = np.flatnonzero(have).astype(np.int64)
        dim = poles.descriptors.shape[1]
        self.index = faiss.IndexHNSWFlat(dim, self.ann_config.m, faiss.METRIC_INNER_PRODUCT)
        self.index.hnsw.efConstruction = self.ann_config.ef_construction
        self.index.add(np.ascontiguousarray(poles.descriptors[have], np.float32))
        self.index.hnsw.efSearch = self.ann_config.ef_search
        self._empty_pairs = PairIndex(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), 0.0)

    def __len__(self) -> int:
        return len(self.poles)

    def nbytes(self) -> int:
        """Memory the map and its indexes hold: the arrays, the k-d tree and the HNSW graph."""
        import faiss

        p = self.poles
        arrays = p.ids.nbytes + p.xy.nbytes + p.z.nbytes + p.descriptors.nbytes + self.described.nbytes
        tree = self.tree.data.nbytes + self.tree.indices.nbytes + 64 * self.tree.n  # nodes: about 64 B each
        ann = int(faiss.serialize_index(self.index).nbytes)
        return int(arrays + tree + ann)

    def subset(self, rows: I64) -> MapPoles:
        p = self.poles
        surveyed = None if p.surveyed is None else p.surveyed[rows]
        return MapPoles(p.ids[rows], p.xy[rows], p.z[rows], p.descriptors[rows], surveyed)

    def near(self, xy: F64, radius_m: float) -> I64:
        """Rows of the poles within ``radius_m`` of any of the points ``xy`` (K, 2), sorted."""
        pts = np.atleast_2d(np.asarray(xy, np.float64))
        if len(pts) == 0 or len(self.poles) == 0:
            return np.zeros(0, np.int64)
        lists = self.tree.query_ball_point(pts, r=radius_m)
        rows = np.unique(np.concatenate([np.asarray(r, np.int64) for r in lists]))
        return rows.astype(np.int64)

    def neighbours(self, desc: F32, k: int) -> I64:
        """(N, k) rows of the map poles with the nearest descriptors (approximate), -1 where fewer exist."""
        if len(self.described) == 0 or len(desc) == 0:
            return np.full((len(desc), k), -1, np.int64)
        _, found = self.index.search(np.ascontiguousarray(desc, np.float32), k)
        return np.where(found >= 0, self.described[np.clip(found, 0, None)], -1).astype(np.int64)

    def exact_neighbours(self, desc: F32, k: int) -> I64:
        """The same by brute force: what the approximate search is measured against (at most as many as
        there are described poles)."""
        k = min(k, len(self.described))
        if k == 0 or len(desc) == 0:
            return np.zeros((len(desc), k), np.int64)
        sims = np.ascontiguousarray(desc, np.float32) @ self.poles.descriptors[self.described].T
        top = np.argpartition(-sims, k - 1, axis=1)[:, :k]
        order = np.take_along_axis(sims, top, axis=1).argsort(axis=1)[:, ::-1]
        return self.described[np.take_along_axis(top, order, axis=1)].astype(np.int64)

    def identify_with_prior(
        self,
        det_xy: F64,
        det_z: F64,
        desc: F32,
        prior: F64,
        sigma_xy_m: float = 0.5,
        sigma_yaw_deg: float = 2.0,
        config: MatchConfig | None = None,
    ) -> Identification:
        """``identify.identify_with_prior`` against the poles within reach of the prior; ``match`` indexes
        the whole map."""
        cfg = config or MatchConfig()
        rows = self.near(prior[:2, 3], self.reach_m + cfg.prior_sigmas * sigma_xy_m)
        found = identify_with_prior(
            det_xy, det_z, desc, self.subset(rows), prior, sigma_xy_m, sigma_yaw_deg, cfg
        )
        return _whole(found, rows)

    def identify_without_prior(
        self, det_xy: F64, det_z: F64, desc: F32, config: MatchConfig | None = None
    ) -> Identification:
        """Descriptor hypotheses only: the ``top_k`` approximate neighbours of each detection, and the map
        around them (``reach_m`` plus the unseen-pole radius) to verify each transform against."""
        cfg = config or MatchConfig()
        if len(det_xy) < cfg.min_inliers:
            return identify_without_prior(det_xy, det_z, desc, MapPoles.empty(desc.shape[1]), cfg)
        usable = ~np.isnan(desc).any(axis=1)
        top = self.neighbours(desc[usable], cfg.top_k)
        cand = np.unique(top[top >= 0])
        rows = self.near(self.poles.xy[cand], self.reach_m + cfg.expect_m)
        if len(rows) < 2:
            return identify_without_prior(det_xy, det_z, desc, MapPoles.empty(desc.shape[1]), cfg)
        found = identify_without_prior(det_xy, det_z, desc, self.subset(rows), cfg, self._empty_pairs)
        return _whole(found, rows)


def _whole(found: Identification, rows: I64) -> Identification:
    """An identification against a subset of the map, with ``match`` turned into rows of the whole map."""
    match = np.where(found.match >= 0, rows[np.clip(found.match, 0, None)], -1).astype(np.int64)
    return Identification(found.pose, found.source, match, found.residual_m, found.inliers)
