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


def bench_encode_scans(
    ds: Dataset,
    model: str | None = None,
    n_scans: int = 50,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, float | int | str]:
    """Time the Pole-Images and the encoding of every pole detected in each of ``n_scans`` scans, on one
    thread (``model``: a checkpoint, or the bundled default); returns milliseconds per scan."""
    import torch

    from poleimage.descriptor.encoder import Encoder
    from poleimage.descriptor.image import pole_images
    from poleimage.detection import detect_poles

    torch.set_num_threads(1)
    enc = Encoder.load(model)
    jobs = [(s, i) for s in ds.sessions for i in range(len(s))]
    step = max(1, len(jobs) // n_scans)
    clouds = [jobs[k][0].scan(jobs[k][1]).points for k in range(0, len(jobs), step)][:n_scans]
    dets = [detect_poles(c) for c in clouds]
    # warm-up: one encoding per batch size, as a running service has done after its first minutes (oneDNN
    # prepares its kernels once per input shape)
    for n in sorted({len(d) for d in dets} - {0}):
        enc.encode(np.zeros((n, enc.config.rows, enc.config.cols), np.uint8))
    t_img, t_enc, counts = [], [], []
    for k, (pts, poles) in enumerate(zip(clouds, dets, strict=True)):
        t0 = time.perf_counter()
        images = pole_images(pts, list(poles))
        t1 = time.perf_counter()
        if len(images):
            enc.encode(images)
        t2 = time.perf_counter()
        t_img.append(t1 - t0)
        t_enc.append(t2 - t1)
        counts.append(len(poles))
        if progress is not None:
            progress(k + 1, len(clouds))
    return {
        "data": str(ds.root),
        "model": enc.version,
        "scans": len(clouds),
        "median_poles": float(np.median(counts)),
        "max_poles": int(max(counts)),
        "image_median_ms": float(np.median(t_img) * 1000),
        "encode_median_ms": float(np.median(t_enc) * 1000),
        "encode_p90_ms": float(np.percentile(t_enc, 90) * 1000),
        "parameters": enc.model.n_params(),
    }
