"""Speed benchmarks of the library's stages, run by ``poleimage bench``."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from poleimage.sim.city import build_city
from poleimage.sim.config import SensorConfig, SimConfig
from poleimage.sim.dataset import Dataset, ground_object
from poleimage.sim.sensor import Lidar
from poleimage.sim.sessions import build_sessions


def bench_sim_scans(
    n_scans: int = 50,
    sensor: str = "HDL-64E",
    nthreads: int = 1,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, float | int | str]:
    """Time ``n_scans`` scans of the first session of the default city; returns milliseconds per scan."""
    cfg = SimConfig(seed=seed, sensor=SensorConfig(model=sensor))
    t0 = time.perf_counter()
    city = build_city(cfg.city, np.random.default_rng([seed, 1]))
    sessions, _ = build_sessions(
        city, cfg.model_copy(update={"changes": cfg.changes.model_copy(update={"per_session": 0})})
    )
    scene = sessions[0].scene(ground_object(city))
    lidar = Lidar(cfg.sensor, scene, nthreads=nthreads)
    build_s = time.perf_counter() - t0
    poses = sessions[0].poses[:n_scans]
    times, points = [], []
    for k, pose in enumerate(poses):
        t = time.perf_counter()
        pts, _, _ = lidar.scan(pose, np.random.default_rng([seed, 9, k]))
        times.append(time.perf_counter() - t)
        points.append(len(pts))
        if progress is not None:
            progress(k + 1, len(poses))
    ms = np.array(times) * 1000
    return {
        "sensor": sensor,
        "threads": nthreads,
        "scans": len(ms),
        "median_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
        "median_points": float(np.median(points)),
        "triangles": scene.mesh.n_triangles,
        "scene_build_s": build_s,
    }


def bench_detect_scans(
    ds: Dataset, n_scans: int = 50, progress: Callable[[int, int], None] | None = None
) -> dict[str, float | int | str]:
    """Time ``detect_poles`` on ``n_scans`` scans of ``ds`` (read once, cycled); returns ms per scan."""
    from poleimage.detection import detect_poles

    jobs = [(s, i) for s in ds.sessions for i in range(len(s))]
    clouds = [s.scan(i).points for s, i in jobs[: min(len(jobs), n_scans)]]
    detect_poles(clouds[0])  # warm-up: first-call costs (imports, caches) are not per-scan costs
    times, points = [], []
    for k in range(n_scans):
        pts = clouds[k % len(clouds)]
        t = time.perf_counter()
        detect_poles(pts)
        times.append(time.perf_counter() - t)
        points.append(len(pts))
        if progress is not None:
            progress(k + 1, n_scans)
    ms = np.array(times) * 1000
    return {
        "data": str(ds.root),
        "scans": n_scans,
        "median_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
        "median_points": float(np.median(points)),
    }
