"""One scan through the science: detect poles, draw their Pole-Images, encode them. The service and the
benchmarks use this one pipeline; identification and change detection come after it (``matching``,
``change``), because they need the map."""

from __future__ import annotations

import logging
import math
import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from poleimage.descriptor.image import PoleImageConfig, image_from_local, local_point_sets
from poleimage.detection import DetectionConfig, Pole, detect_poles, pole_ground
from poleimage.errors import PoleImageError

if TYPE_CHECKING:
    from poleimage.descriptor.encoder import Encoder

logger = logging.getLogger(__name__)


class PipelineConfig(BaseModel):
    """What one scan goes through; nested groups as the detector and the image define them."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    detection: DetectionConfig = DetectionConfig()
    image: PoleImageConfig = PoleImageConfig()
    max_range_m: float = Field(25.0, gt=0.0, description="poles farther from the sensor are left out")


@dataclass
class ScanPoles:
    """The poles of one scan. poles: P detections (sensor frame); images: (P, rows, cols) uint8 with sensor
    bearings; descriptors: (P, D) float32; local: P arrays (M_k, 3) float32 of the returns around each pole,
    relative to its axis at the base, sensor-frame axes; seconds: time per stage."""

    poles: list[Pole]
    images: npt.NDArray[np.uint8]
    descriptors: npt.NDArray[np.float32]
    local: list[npt.NDArray[np.float32]]
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def xy(self) -> npt.NDArray[np.float64]:
        return np.array([(p.x, p.y) for p in self.poles], dtype=np.float64).reshape(-1, 2)

    @property
    def z(self) -> npt.NDArray[np.float64]:
        return np.array([p.z for p in self.poles], dtype=np.float64)


class ScanPipeline:
    """Detect, image and encode the poles of one scan with a given encoder."""

    def __init__(self, encoder: Encoder, config: PipelineConfig | None = None) -> None:
        self.encoder = encoder
        self.config = config or PipelineConfig()

    def process(self, points: npt.NDArray[np.float32]) -> ScanPoles:
        """points: (N, 4) float32 sensor frame, metres."""
        cfg = self.config
        t0 = time.perf_counter()
        ground = pole_ground(points, cfg.detection)
        tg = time.perf_counter()
        poles = [p for p in detect_poles(points, cfg.detection, ground) if p.range_m <= cfg.max_range_m]
        t1 = time.perf_counter()
        local = local_point_sets(points, poles, cfg.image)
        images = np.zeros((len(poles), cfg.image.rows, cfg.image.cols), np.uint8)
        for k, rel in enumerate(local):
            images[k] = image_from_local(rel, cfg.image)
        t2 = time.perf_counter()
        desc = self.encoder.encode(images) if poles else np.zeros((0, self.encoder.config.dim), np.float32)
        t3 = time.perf_counter()
        return ScanPoles(
            poles,
            images,
            desc,
            [r.astype(np.float32) for r in local],
            {"ground": tg - t0, "detect": t1 - tg, "image": t2 - t1, "encode": t3 - t2},
        )


def roll_to_world(images: npt.NDArray[np.uint8], yaw_rad: float) -> npt.NDArray[np.uint8]:
    """Pole-Images with sensor bearings -> world bearings, for a sensor heading ``yaw_rad`` (to the nearest
    column). images: (..., rows, cols)."""
    cols = images.shape[-1]
    shift = round(float(np.degrees(yaw_rad)) * cols / 360.0) % cols
    return np.roll(images, shift, axis=-1)


def usable_cores() -> int:
    """The cores this process may use: its CPU affinity, capped by a container's CPU quota (cgroup v2)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        if quota != "max":
            cores = min(cores, max(1, math.ceil(int(quota) / int(period))))
    except (OSError, ValueError):
        pass
    return cores


class PipelineUnavailableError(PoleImageError):
    """The pipeline's worker processes could not run a scan: they never started, or the pool is closed."""


class ScanCrashedError(PoleImageError):
    """A scan made the pipeline's worker process die twice (out of memory, a crash in native code): it is not
    processed, and sending it again would not help."""


_WORKER: ScanPipeline | None = None


def _start_worker(model_path: str | None, config_json: str, torch_threads: int, parent: int) -> None:
    # Ctrl-C or SIGTERM to the whole process group is for the web worker: it closes the pool itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)

    # a worker whose web worker was killed (SIGKILL, out of memory) would wait on its queue for ever; the
    # parent's pid comes from the parent, since it may be gone before this line runs
    def orphaned() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=orphaned, daemon=True, name="orphan-watch").start()
    import torch

    from poleimage.descriptor.encoder import Encoder

    torch.set_num_threads(torch_threads)
    global _WORKER
    _WORKER = ScanPipeline(Encoder.load(model_path), PipelineConfig.model_validate_json(config_json))


def _run_in_worker(points: npt.NDArray[np.float32] | None) -> ScanPoles | str:
    assert _WORKER is not None, "worker not initialised"
    if points is None:  # the warm-up call: which encoder this worker runs
        return _WORKER.encoder.version
    return _WORKER.process(points)


class PipelinePool:
    """``ScanPipeline.process`` in worker processes: a web worker that receives scans hands their CPU work
    to ``processes`` processes (all cores, whatever the connections do), and is left with the parsing and
    the database. Workers are spawned (not forked: the caller has threads); a worker that dies is replaced
    and its scan run once more."""

    def __init__(
        self,
        encoder: Encoder,
        model_path: str | Path | None = None,
        config: PipelineConfig | None = None,
        processes: int = 2,
        torch_threads: int = 1,
    ) -> None:
        self.encoder = encoder  # the same checkpoint as the workers'; checked by ``start``
        self.config = config or PipelineConfig()
        self.processes = max(1, processes)
        path = None if model_path is None else str(model_path)
        self._args = (path, self.config.model_dump_json(), torch_threads, os.getpid())
        self._pool: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()
        self._closed = False

    def _executor(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._closed:
                raise PipelineUnavailableError("the scan pipeline is shut down")
            if self._pool is None:
                self._pool = ProcessPoolExecutor(
                    self.processes,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_start_worker,
                    initargs=self._args,
                )
            return self._pool

    def start(self) -> None:
        """Spawn every worker now (each loads torch and the encoder: seconds) and check their encoder."""
        pool = self._executor()
        for version in pool.map(_run_in_worker, [None] * self.processes):
            if version != self.encoder.version:
                raise PipelineUnavailableError(f"a worker runs encoder {version}, not {self.encoder.version}")

    def process(self, points: npt.NDArray[np.float32]) -> ScanPoles:
        for attempt in range(2):
            pool = self._executor()
            try:
                out = pool.submit(_run_in_worker, points).result()
            except BrokenProcessPool as e:
                logger.error("a pipeline worker died (%s); starting new ones", e)
                with self._lock:
                    if self._pool is pool:
                        self._pool = None
                pool.shutdown(wait=False, cancel_futures=True)
                if attempt == 1:
                    raise PipelineUnavailableError(
                        f"the pipeline workers died twice running a scan: {e}"
                    ) from e
                continue
            assert isinstance(out, ScanPoles)
            return out
        raise AssertionError("unreachable")

    def close(self) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
            self._closed = True
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
