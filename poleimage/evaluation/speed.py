"""Speed benchmarks of the library's stages, run by ``poleimage bench``."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel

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


def bench_evidence_scans(
    ds: Dataset, n_scans: int = 50, progress: Callable[[int, int], None] | None = None
) -> dict[str, float | int | str]:
    """Time the change evidence of one scan on one thread: its range-image view (with its pose) and the
    votes in the cylinder of every pole detected in it (labels taken as static: the segmenter is timed by
    ``bench pipeline``); returns milliseconds per scan and per pole."""
    import torch

    from poleimage.change.evidence import CylinderGrid, ScanView
    from poleimage.detection import detect_poles

    torch.set_num_threads(1)
    jobs = [(s, i) for s in ds.sessions for i in range(len(s))][: max(1, n_scans)]
    work = []
    for s, i in jobs:
        scan = s.scan(i)
        pose = np.eye(4) if scan.pose is None else scan.pose
        bases = [pose[:3, :3] @ np.array([p.x, p.y, p.z]) + pose[:3, 3] for p in detect_poles(scan.points)]
        work.append((scan.points, pose, [CylinderGrid.around(b) for b in bases], s.sensor))
    view_ms, pole_ms, per_scan, poles = [], [], [], []
    for k in range(n_scans):
        pts, pose, grids, sensor = work[k % len(work)]
        for g in grids:
            g.cells_inside  # noqa: B018 - built once per pole of the map, not per scan
        t0 = time.perf_counter()
        view = ScanView.of_scan(pts, np.zeros(len(pts), np.uint8), pose, sensor)
        t1 = time.perf_counter()
        for g in grids:
            g.votes(view)
        t2 = time.perf_counter()
        view_ms.append((t1 - t0) * 1000)
        per_scan.append((t2 - t0) * 1000)
        if grids:
            pole_ms.append((t2 - t1) * 1000 / len(grids))
        poles.append(len(grids))
        if progress is not None:
            progress(k + 1, n_scans)
    return {
        "data": str(ds.root),
        "scans": n_scans,
        "median_ms": float(np.median(per_scan)),
        "view_median_ms": float(np.median(view_ms)),
        "per_pole_median_ms": float(np.median(pole_ms)) if pole_ms else float("nan"),
        "median_poles": float(np.median(poles)),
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


def bench_pipeline(
    ds: Dataset,
    model: str | None = None,
    n_scans: int = 50,
    prior: tuple[float, float] = (1.0, 2.0),
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
    window: int = 1,
    outputs: Path | None = None,
) -> dict[str, Any]:
    """Time every stage of one scan on one thread, as the service runs it: read (the file's bytes to points),
    segment, ground, detect, image, encode, and identify (against a map of the data set's surveyed poles,
    each with the descriptor of a detection of it, from a pose prior of ``prior`` = (sigma_xy_m,
    sigma_yaw_deg)).
    ``n_scans`` spread over all sessions. ``window``: each scan is given the ``window - 1`` scans before it
    in its session with the data set's poses as the odometry, as the service gives a sparse sensor's scans
    (``PipelineConfig.window_size``; the earlier scans' reading is not timed: the service keeps them read).
    ``outputs``: an .npz file to write what the pipeline made of the timed scans to (``pipeline_outputs``),
    for ``differing_outputs`` to hold a faster version of the code to the same outputs.
    Returns the median, p90 and max per stage in milliseconds."""
    import torch

    from poleimage.descriptor.encoder import Encoder
    from poleimage.detection.window import Window, all_drawn
    from poleimage.evaluation.priors import noisy_pose
    from poleimage.io.formats import read_scan_bytes
    from poleimage.matching import identify_with_prior
    from poleimage.pipeline import PIPELINE_STAGES, PipelineConfig, ScanPipeline

    torch.set_num_threads(1)
    enc = Encoder.load(model)
    pipe = ScanPipeline(enc, PipelineConfig(window_scans=window))
    jobs = [(s, i) for s in ds.sessions for i in range(len(s))]
    step = max(1, len(jobs) // n_scans)
    jobs = jobs[::step][:n_scans]
    raw = [(s.scan_path(i).read_bytes(), s.scan_path(i).name, s.poses[i]) for s, i in jobs]

    def drawn(s: Any, j: int) -> Any:
        # the returns the service kept of each earlier scan to draw Pole-Images from (read, not timed)
        return pipe.process(s.scan(j).points, s.sensor).drawn

    windows = [
        None
        if i == 0 or window < 2
        else Window(
            tuple(s.scan(j).points for j in range(max(0, i - window + 1), i)),
            tuple(s.poses[j] for j in range(max(0, i - window + 1), i + 1)),
            all_drawn([drawn(s, j) for j in range(max(0, i - window + 1), i)]),
        )
        for s, i in jobs
    ]
    # warm-up: the first call per batch size prepares oneDNN's kernels, as in a service's first minutes
    first = pipe.process(read_scan_bytes(raw[0][0], raw[0][1]))
    for n in range(1, max(len(first.poles), 1) + 24):
        enc.encode(np.zeros((n, enc.config.rows, enc.config.cols), np.uint8))
    stages: dict[str, list[float]] = {k: [] for k in ("read", *PIPELINE_STAGES)}
    results, counts = [], []
    windowed = 0
    for k, (content, name, pose) in enumerate(raw):
        t0 = time.perf_counter()
        points = read_scan_bytes(content, name)
        counts.append(len(points))
        stages["read"].append(time.perf_counter() - t0)
        res = pipe.process(points, window=windows[k])
        windowed += res.window_scans > 1
        for key, sec in res.seconds.items():
            stages[key].append(sec)
        results.append((res, pose))
        if progress is not None:
            progress(k + 1, 2 * len(raw))
    if outputs is not None:
        arrays: dict[str, Any] = dict(pipeline_outputs([res for res, _ in results]))
        np.savez_compressed(outputs, **arrays)
    poles = _surveyed_map(ds, results, enc.config.dim)
    rng = np.random.default_rng(seed)
    stages["identify"] = []
    identified, detected = 0, 0
    for k, (res, pose) in enumerate(results):
        noisy = noisy_pose(pose, prior[0], prior[1], rng)
        t0 = time.perf_counter()
        ident = identify_with_prior(res.xy, res.z, res.descriptors, poles, noisy, prior[0], prior[1])
        stages["identify"].append(time.perf_counter() - t0)
        identified += ident.matched
        detected += len(res.poles)
        if progress is not None:
            progress(len(raw) + k + 1, 2 * len(raw))
    total = np.sum([np.array(v) for v in stages.values()], axis=0) * 1000
    out: dict[str, Any] = {
        "data": str(ds.root),
        "model": enc.version,
        "scans": len(raw),
        "windowed_scans": windowed,
        "window": window,
        "median_points": float(np.median(counts)),
        "median_poles": float(np.median([len(r.poles) for r, _ in results])),
        "map_poles": len(poles),
        "identified_share": identified / max(detected, 1),
        "total_median_ms": float(np.median(total)),
        "total_p90_ms": float(np.percentile(total, 90)),
    }
    for key, times in stages.items():
        ms = np.array(times) * 1000
        out[f"{key}_median_ms"] = float(np.median(ms))
        out[f"{key}_p90_ms"] = float(np.percentile(ms, 90))
    return out


def pipeline_outputs(results: Sequence[Any]) -> dict[str, npt.NDArray[Any]]:
    """What the pipeline made of each scan (``ScanPoles``, its times left out), flattened to named arrays:
    ``"3.poles.0.x"``, ``"3.images"``, ``"3.sight.nearest"``, ... for scan 3; lists give their length
    (``".n"``) and items, settings their JSON, None a NaN."""
    out: dict[str, npt.NDArray[Any]] = {}

    def put(key: str, value: Any) -> None:
        if isinstance(value, np.ndarray):
            out[key] = value
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            for f in dataclasses.fields(value):
                if f.name != "seconds":  # how long it took is no output
                    put(f"{key}.{f.name}", getattr(value, f.name))
        elif isinstance(value, BaseModel):
            out[key] = np.array([value.model_dump_json()])
        elif isinstance(value, list | tuple):
            out[f"{key}.n"] = np.array([len(value)])
            for k, item in enumerate(value):
                put(f"{key}.{k}", item)
        elif isinstance(value, dict):
            out[key] = np.array([repr(sorted(value.items()))])
        elif value is None:
            out[key] = np.array([np.nan])
        else:
            out[key] = np.array([value])

    for k, res in enumerate(results):
        put(str(k), res)
    return out


def differing_outputs(a: Mapping[str, npt.NDArray[Any]], b: Mapping[str, npt.NDArray[Any]]) -> list[str]:
    """The names of the arrays of two ``pipeline_outputs`` that are not the same to the bit (NaN equal to
    NaN), and those only one of them has, sorted."""
    names = sorted(set(a) | set(b))

    def same(x: npt.NDArray[Any], y: npt.NDArray[Any]) -> bool:
        if x.dtype != y.dtype or x.shape != y.shape:
            return False
        return bool(np.array_equal(x, y, equal_nan=x.dtype.kind in "fc"))

    return [n for n in names if n not in a or n not in b or not same(a[n], b[n])]


def _surveyed_map(ds: Dataset, results: list[tuple[Any, Any]], dim: int) -> Any:
    """The data set's surveyed poles (all sessions) as a map; each takes the descriptor of the nearest
    detection within 0.5 m (NaN where none came that close)."""
    from poleimage.matching import MapPoles

    seen: dict[tuple[float, float], float] = {}
    for s in ds.sessions:
        for p in s.poles:
            seen[(round(p.x, 2), round(p.y, 2))] = p.z if np.isfinite(p.z) else 0.0
    xy = np.array(list(seen), np.float64).reshape(-1, 2)
    z = np.array(list(seen.values()), np.float64)
    desc = descriptors_of_nearest(xy, results, dim)
    return MapPoles(np.arange(len(xy), dtype=np.int64), xy, z, desc)


def world_xy(res: Any, pose: Any) -> Any:
    """The detections of a ``ScanPoles`` in the world frame of ``pose``: (P, 2)."""
    return res.xy @ pose[:2, :2].T + pose[:2, 3]


def descriptors_of_nearest(xy: Any, results: list[tuple[Any, Any]], dim: int) -> Any:
    """For each pole at ``xy`` (M, 2), the descriptor of the nearest detection of ``results`` ((ScanPoles,
    pose) pairs) within 0.5 m; NaN rows where none came that close."""
    from scipy.spatial import cKDTree

    desc = np.full((len(xy), dim), np.nan, np.float32)
    best = np.full(len(xy), np.inf)
    tree = cKDTree(xy)
    for res, pose in results:
        if not len(res.poles):
            continue
        d, j = tree.query(world_xy(res, pose))
        for k in np.flatnonzero(d < np.minimum(0.5, best[j])):
            best[j[k]] = d[k]
            desc[j[k]] = res.descriptors[k]
    return desc
