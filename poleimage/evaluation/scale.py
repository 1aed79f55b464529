"""Identification in a map of a million poles (``poleimage bench map``).

The map: the simulated city's surveyed poles (session 0's), each with the descriptor of a detection of it in
session 0, plus distractor cities around it until the map holds ``poles``: copies of the city's layout,
turned and moved onto a grid, whose poles take descriptors of other detections (sessions 0 and 2, with a
little noise): look-alike poles at look-alike spacings, the hard case for a search without a prior. The
queries: scans of session 1, with a pose prior (1 m, 2 deg) and without. Figures: time per scan (median,
p90), identification against the ground truth, recall of the approximate descriptor search against the
exact one, and the memory of the map and its indexes.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from poleimage.evaluation.priors import noisy_pose
from poleimage.evaluation.speed import descriptors_of_nearest, world_xy
from poleimage.matching import MapPoles, MatchConfig
from poleimage.matching.large import AnnConfig, LargeMap
from poleimage.sim.dataset import Dataset


def _rss_bytes() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    return 0


def _detections(ds: Dataset, session: int, every: int, pipe: Any) -> list[tuple[Any, Any]]:
    sess = ds.sessions[session]
    return [(pipe.process(sess.scan(i).points), sess.poses[i]) for i in range(0, len(sess), every)]


def bench_map_scale(
    ds: Dataset,
    poles: int = 1_000_000,
    queries: int = 200,
    every: int = 2,
    ann: AnnConfig | None = None,
    ef_searches: tuple[int, ...] = (64, 128, 256),
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    import torch

    from poleimage.descriptor.encoder import Encoder
    from poleimage.pipeline import ScanPipeline

    if not ds.simulated or len(ds.sessions) < 3:
        raise ValueError("the map-scale benchmark needs a simulated data set with three sessions")
    torch.set_num_threads(1)
    say = progress or (lambda _m: None)
    rng = np.random.default_rng(seed)
    pipe = ScanPipeline(Encoder.load())
    say("detecting poles in sessions 0 and 2 (map and distractor descriptors)")
    map_runs = _detections(ds, 0, every, pipe)
    pool = np.concatenate([r.descriptors for r, _ in map_runs + _detections(ds, 2, every, pipe)])
    gt = ds.sessions[0].poles
    city = np.array([(p.x, p.y) for p in gt])
    city_z = np.array([p.z for p in gt])
    desc = descriptors_of_nearest(city, map_runs, pool.shape[1])
    tree = cKDTree(city)
    # distractor cities on a grid around the real one, each turned about its centre
    centre = city.mean(axis=0)
    extent = float(np.ptp(city, axis=0).max()) + 200.0
    copies = math.ceil(max(poles - len(city), 0) / len(city))
    side = math.ceil(math.sqrt(copies + 1))
    cells = [(i, j) for i in range(side) for j in range(side) if (i, j) != (0, 0)][:copies]
    xy_parts, z_parts = [city], [city_z]
    for i, j in cells:
        a = rng.uniform(0, 2 * np.pi)
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        xy_parts.append((city - centre) @ rot.T + centre + np.array([i, j]) * extent)
        z_parts.append(city_z)
    xy = np.concatenate(xy_parts)[:poles]
    z = np.concatenate(z_parts)[:poles]
    n_fake = len(xy) - len(city)
    fake = pool[rng.integers(0, len(pool), n_fake)] + rng.normal(0, 0.05, (n_fake, pool.shape[1]))
    fake /= np.linalg.norm(fake, axis=1, keepdims=True)
    all_desc = np.concatenate([desc, fake.astype(np.float32)])
    big = MapPoles(np.arange(len(xy), dtype=np.int64), xy, z.astype(np.float64), all_desc)
    say(f"building the indexes of {len(big)} poles")
    rss0 = _rss_bytes()
    t0 = time.perf_counter()
    lm = LargeMap(big, ann)
    build_s = time.perf_counter() - t0
    rss_index = _rss_bytes() - rss0
    say("identifying session 1")
    sess = ds.sessions[1]
    step = max(1, len(sess) // queries)
    cfg = MatchConfig()
    scans = []
    for i in range(0, len(sess), step)[:queries]:
        res = pipe.process(sess.scan(i).points)
        if len(res.poles):
            d, j = tree.query(world_xy(res, sess.poses[i]))
            scans.append((res, sess.poses[i], np.where(d < 0.5, j, -1)))  # the real city's rows come first
    rows_prior, t_prior = [], []
    for res, pose, truth in scans:
        noisy = noisy_pose(pose, 1.0, 2.0, rng)
        t = time.perf_counter()
        with_prior = lm.identify_with_prior(res.xy, res.z, res.descriptors, noisy, 1.0, 2.0, cfg)
        t_prior.append(time.perf_counter() - t)
        rows_prior.append((truth, with_prior.match))
    exact = [lm.exact_neighbours(res.descriptors, cfg.top_k) for res, _, _ in scans]
    by_ef: dict[int, dict[str, Any]] = {}
    for ef in sorted({*ef_searches, lm.ann_config.ef_search}):
        lm.index.hnsw.efSearch = ef
        rows_none, t_none, recalls = [], [], []
        pose_err: list[float] = []
        for (res, pose, truth), ex in zip(scans, exact, strict=True):
            t = time.perf_counter()
            found = lm.identify_without_prior(res.xy, res.z, res.descriptors, cfg)
            t_none.append(time.perf_counter() - t)
            rows_none.append((truth, found.match))
            if found.pose is not None:
                pose_err.append(float(np.hypot(*(found.pose[:2, 3] - pose[:2, 3]))))
            approx = lm.neighbours(res.descriptors, cfg.top_k)
            recalls += [len(set(a) & set(e)) / cfg.top_k for a, e in zip(approx, ex, strict=True)]
        by_ef[ef] = {"t": np.array(t_none) * 1000, "rows": rows_none, "pose_err": pose_err, "recall": recalls}
    lm.index.hnsw.efSearch = lm.ann_config.ef_search

    def score(pairs: list[tuple[Any, Any]]) -> dict[str, float]:
        truth = np.concatenate([t for t, _ in pairs])
        match = np.concatenate([m for _, m in pairs])
        known = truth >= 0
        return {
            "identified_correctly": float((match[known] == truth[known]).mean()) if known.any() else 0.0,
            "identifications_right": float((match[match >= 0] == truth[match >= 0]).mean())
            if (match >= 0).any()
            else 0.0,
        }

    def without(ef: int) -> dict[str, Any]:
        r = by_ef[ef]
        return {
            "median_ms": float(np.median(r["t"])),
            "p90_ms": float(np.percentile(r["t"], 90)),
            **score(r["rows"]),
            "scans_posed": len(r["pose_err"]),
            "pose_error_median_m": float(np.median(r["pose_err"])) if r["pose_err"] else None,
            "ann_recall_at_k": float(np.mean(r["recall"])),
        }

    ms_p = np.array(t_prior) * 1000
    return {
        "data": str(ds.root),
        "map_poles": len(big),
        "real_city_poles": len(city),
        "distractor_cities": len(cells),
        "scans": len(scans),
        "detections": int(sum(len(t) for t, _ in rows_prior)),
        "build_s": build_s,
        "index_bytes": lm.nbytes(),
        "rss_growth_bytes": rss_index,
        "ann": dataclasses.asdict(lm.ann_config),
        "with_prior": {
            "median_ms": float(np.median(ms_p)),
            "p90_ms": float(np.percentile(ms_p, 90)),
            **score(rows_prior),
        },
        "without_prior": without(lm.ann_config.ef_search),
        "without_prior_by_ef_search": {str(ef): without(ef) for ef in sorted(by_ef)},
        "k": cfg.top_k,
    }
