"""One scan through the science: segment its returns, detect poles, draw their Pole-Images from the static
returns around them, encode them. The service and the benchmarks use this one pipeline; identification and
change detection come after it (``matching``, ``change``), because they need the map."""

from __future__ import annotations

import logging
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

from poleimage.change.evidence import SIGHT_COLS, CylinderGrid, RangeView, Votes
from poleimage.change.lean import LeanConfig, lean_deg, rotate_lean, shaft_lean
from poleimage.descriptor.image import PoleImageConfig, image_from_local, local_point_index_sets, pole_images
from poleimage.detection import DetectionConfig, Pole, detect_poles, pole_ground
from poleimage.detection.poles import ground_range_m
from poleimage.detection.window import Window
from poleimage.errors import PoleImageError
from poleimage.plan import PlanPoints, scan_plan
from poleimage.segmentation import FOLIAGE, SegmentationConfig, image_mask
from poleimage.segmentation.classes import STATIC, is_movable
from poleimage.segmentation.segmenter import Segmentation, Segmenter, load_segmenter
from poleimage.sensors import SensorReading, profile
from poleimage.workers import worker_context

if TYPE_CHECKING:
    from poleimage.descriptor.encoder import Encoder

logger = logging.getLogger(__name__)

# candidates this much beyond ``max_range_m`` are still refined: a refined axis may lie up to about a metre
# nearer than its candidate cell. Not a proof that the poles within range are those of no cut (one within
# range may merge with, or have its slit view shaped by, a candidate beyond): on the 15 real and 60
# simulated scans compared when it was set they were, every one
REFINE_MARGIN_M = 1.5

LEAN = LeanConfig()  # how the pipeline reads each shaft's lean
# a detection whose own returns are more than this share vehicle or person (by the segmenter) is one of them:
# on the tuning city (seed 21, session 0) 0.5 took 80 of 95 detections of standing people, and 221 of 8,624
# detections of real poles (whose other sightings remain)
MOVABLE_OWN_SHARE = 0.5

# the stages of ``ScanPipeline.process``, in order: the keys of ``ScanPoles.seconds``
PIPELINE_STAGES = ("segment", "ground", "detect", "image", "encode", "sight", "plan")


class PipelineConfig(BaseModel):
    """What one scan goes through; nested groups as the detector and the image define them."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    detection: DetectionConfig = DetectionConfig()
    image: PoleImageConfig = PoleImageConfig()
    segmentation: SegmentationConfig = SegmentationConfig()
    max_range_m: float = Field(25.0, gt=0.0, description="poles farther from the sensor are left out")
    foliage_in_image: bool = Field(
        False, description="draw foliage into the Pole-Images (it changes with the season; off by default)"
    )
    # windows of 3 took the VLP-16's detection precision from 0.911 to 0.946 at the same recall (README,
    # "Windows of scans"); the 32- and 64-laser sensors' gained less precision than they lost recall
    window_scans: int = Field(
        3,
        ge=1,
        description="a sparse sensor's poles are found in its scan and the scans before it, this many in "
        "all, where the robot gives its odometry (1: every scan alone)",
    )
    window_max_lasers: int = Field(16, ge=1, description="the sensors of at most this many lasers are sparse")
    window_images: bool = Field(
        True,
        description="a windowed scan's Pole-Images drawn from the window's static returns, where it knows "
        "them (denser for a sparse sensor), not from the scan's alone",
    )

    def window_size(self, sensor: str | None) -> int:
        """How many scans ``sensor``'s poles are found in (1: each scan alone; so for an untold sensor)."""
        if sensor is None or profile(sensor).lasers > self.window_max_lasers:
            return 1
        return self.window_scans


@dataclass(frozen=True)
class SegmentationSummary:
    """What the segmenter made of a scan: which segmenter, the sensor it read the scan as (None: none
    fitted), whether it could judge it (False: every return taken as static, ``note`` says why), and the
    returns per class."""

    segmenter: str
    sensor: str | None
    judged: bool
    note: str
    counts: dict[str, int]


@dataclass
class ScanPoles:
    """The poles of one scan. poles: P detections (sensor frame); images: (P, rows, cols) uint8 with sensor
    bearings, drawn from the static returns (and foliage with ``foliage_in_image``); descriptors: (P, D)
    float32; local: P arrays (M_k, 3) float32 of every return around each pole, relative to its axis at the
    base, sensor-frame axes; labels: P arrays (M_k,) uint8, the class of each of them (static, vehicle,
    person, foliage); own_movable: P shares of each pole's own returns (on its shaft) the segmenter calls
    vehicle or person; segmentation: the scan's summary; sight: what the sensor saw, for the change
    evidence's free space (None without poles); seconds: time per stage; doubted: P arrays (M_k,) bool, the
    static returns around each pole the segmenter doubted (``Segmentation.doubted``); lean: P leans (dx/dz,
    dy/dz) of each pole's shaft, sensor-frame axes, or None where too little of it was seen
    (``poleimage.change.lean``); plan: the scan's static returns from above, for the map's plan view
    (``poleimage.plan``); window_scans: how many scans its poles were found in (1: this one alone; more:
    it and the scans before it, ``poleimage.detection.window``); drawn: the scan's returns its Pole-Images
    are drawn from, where its sensor's poles are found in windows (None elsewhere), for the windows of the
    scans after it; images_from: how many scans its Pole-Images were drawn from (the window's, where it
    knew their returns to draw from)."""

    poles: list[Pole]
    images: npt.NDArray[np.uint8]
    descriptors: npt.NDArray[np.float32]
    local: list[npt.NDArray[np.float32]]
    labels: list[npt.NDArray[np.uint8]] = field(default_factory=list)
    own_movable: list[float] = field(default_factory=list)
    segmentation: SegmentationSummary | None = None
    sight: RangeView | None = None
    seconds: dict[str, float] = field(default_factory=dict)
    doubted: list[npt.NDArray[np.bool_]] = field(default_factory=list)
    lean: list[tuple[float, float] | None] = field(default_factory=list)
    plan: PlanPoints | None = None
    window_scans: int = 1  # the scans the poles were found in: this one and those before it
    # (N,) bool, the scan's returns its Pole-Images are drawn from, for the windows of the scans after it
    # (None for a sensor the pipeline does not find poles in windows for)
    drawn: npt.NDArray[np.bool_] | None = field(default=None, repr=False)
    images_from: int = 1  # the scans its Pole-Images were drawn from

    @property
    def xy(self) -> npt.NDArray[np.float64]:
        return np.array([(p.x, p.y) for p in self.poles], dtype=np.float64).reshape(-1, 2)

    @property
    def z(self) -> npt.NDArray[np.float64]:
        return np.array([p.z for p in self.poles], dtype=np.float64)

    def votes(self, k: int, grid: CylinderGrid, pose: npt.ArrayLike) -> Votes:
        """Detection k's scan voting in ``grid`` (a pole's evidence grid, world frame): the returns around
        the pole, put in the world by ``pose`` (4, 4, sensor to world), and what the sensor saw through."""
        if self.sight is None:
            raise PoleImageError("a scan without poles has no sight to vote with")
        to_world = np.asarray(pose, np.float64).reshape(4, 4)
        p = self.poles[k]
        around = self.local[k].astype(np.float64) + np.array([p.x, p.y, p.z])
        lab = self.labels[k] if self.labels else np.zeros(len(around), np.uint8)
        doubted = self.doubted[k] if self.doubted else None
        world = around @ to_world[:3, :3].T + to_world[:3, 3]
        return grid.votes_of(world, lab, self.sight, to_world, doubted)

    def describe(self, k: int) -> dict[str, float | int | bool | None]:
        """Detection k as the API answers it and ``poleimage detect`` prints it, sensor frame, metres: its
        axis (x, y) and base (z), range, radius, height, the detector's score, its share of the returns of
        vehicles and people on the shaft, whether it is taken for one, and its lean in degrees."""
        p = self.poles[k]
        lean = self.lean_of(k)
        return {
            "index": k,
            "x": p.x,
            "y": p.y,
            "z": p.z,
            "range_m": p.range_m,
            "radius_m": p.radius,
            "height_m": p.height,
            "score": p.score,
            "own_movable_share": self.own_movable[k] if self.own_movable else None,
            "movable": self.movable(k),
            "lean_deg": None if lean is None else lean_deg(lean),
        }

    def lean_of(self, k: int) -> tuple[float, float] | None:
        """Detection k's shaft lean (``lean``), or None where it was not seen well enough or not computed."""
        return self.lean[k] if self.lean else None

    def world_lean_of(self, k: int, pose: npt.ArrayLike | None) -> tuple[float, float] | None:
        """Detection k's shaft lean in the world frame of ``pose`` (4, 4, sensor to world; None: no pose)."""
        lean = self.lean_of(k)
        if lean is None or pose is None:
            return None
        return rotate_lean(lean, np.asarray(pose, np.float64).reshape(4, 4)[:3, :3])

    def movable(self, k: int) -> bool:
        """Whether detection k is most likely a person or a vehicle (its own returns mostly theirs): never a
        new pole (people standing near a sensor that sees no higher than their heads pass the detector)."""
        return bool(self.own_movable) and self.own_movable[k] > MOVABLE_OWN_SHARE

    def shares(self, k: int) -> tuple[float, float]:
        """(movable, foliage): the shares of pole k's surrounding returns on vehicles and people, and on
        foliage (0 where it has none)."""
        lab = self.labels[k] if self.labels else np.zeros(0, np.uint8)
        if len(lab) == 0:
            return 0.0, 0.0
        movable = np.count_nonzero(is_movable(lab))
        return movable / len(lab), np.count_nonzero(lab == FOLIAGE) / len(lab)


class ScanPipeline:
    """Segment, detect, image and encode the poles of one scan with a given encoder and segmenter (the
    bundled one, or the config's, when None)."""

    def __init__(
        self, encoder: Encoder, config: PipelineConfig | None = None, segmenter: Segmenter | None = None
    ) -> None:
        self.encoder = encoder
        self.config = config or PipelineConfig()
        self.segmenter = segmenter or load_segmenter(self.config.segmentation.model_path)

    def process(
        self,
        points: npt.NDArray[np.float32],
        sensor: str | None = None,
        window: Window | None = None,
        reading: SensorReading | None = None,
    ) -> ScanPoles:
        """points: (N, 4) float32 sensor frame, metres. sensor: the sensor model, when the robot named it;
        None takes the config's, else the segmenter tells it from the scan. window: the scans before this
        one, with the odometry of them all: a sparse sensor's poles are then found in the last
        ``window_size - 1`` of them and this scan together, moved into its frame, and where the window
        knows its scans' returns to draw from (``Window.drawn``) and ``window_images`` is on, its
        Pole-Images are drawn from them all (the rest of the pipeline reads this scan alone). reading: the
        scan's ``read_sensor``, where the caller read it (the service checks every upload): where it reads
        the scan as the sensor it is read as here, the segmenter does not tell it again."""
        cfg = self.config
        t0 = time.perf_counter()
        named = sensor or cfg.segmentation.sensor
        ready = (
            reading if reading is not None and reading.name is not None and reading.name == named else None
        )
        seg = self.segmenter.segment(points, named, ready)
        ts = time.perf_counter()
        earlier = 0 if window is None else min(len(window.scans), cfg.window_size(seg.sensor) - 1)
        # the earlier scans this one's poles are found in (and its Pole-Images drawn from)
        win = None if window is None or earlier == 0 else window.last(earlier)
        found_in = points
        if win is not None:
            # this scan's points first; the earlier ones' beyond the ground's reach (and a cell) read by
            # neither the ground nor the pole search
            found_in = win.points_with(points, window_reach_m(cfg))
        ground_all = pole_ground(found_in, cfg.detection)
        ground = (ground_all[0], ground_all[1][: len(points)])
        tg = time.perf_counter()
        found = detect_poles(
            found_in,
            cfg.detection,
            ground_all,
            cfg.max_range_m + REFINE_MARGIN_M,
            seg.sensor,
            view_points=points,
            # the segmenter's: the same arctangents, once a scan (points of float32 are those it read)
            view_azimuths=seg.azimuth if points.dtype == np.float32 else None,
        )
        poles = [p for p in found if p.range_m <= cfg.max_range_m]
        t1 = time.perf_counter()
        local = local_point_index_sets(points, poles, cfg.image)
        images = np.zeros((len(poles), cfg.image.rows, cfg.image.cols), np.uint8)
        # a sparse sensor's returns to draw from, kept by the service for the windows of the scans after it
        drawn = image_mask(seg.labels, cfg.foliage_in_image) if cfg.window_size(seg.sensor) > 1 else None
        # where the window knows its scans' returns to draw from, the Pole-Images are the window's
        windowed = cfg.window_images and drawn is not None and win is not None and win.drawn is not None
        labels: list[npt.NDArray[np.uint8]] = []
        own_movable: list[float] = []
        doubted: list[npt.NDArray[np.bool_]] = []
        leans: list[tuple[float, float] | None] = []
        for k, (rel, idx, own) in enumerate(local):
            lab = seg.labels[idx]
            labels.append(lab)
            doubted.append(seg.doubted(idx))
            own_movable.append(float(is_movable(seg.labels[own]).mean()) if len(own) else 0.0)
            # the shaft's lean, from its own returns and those a leaning shaft takes beyond them
            reach = float(LEAN.reach_m(poles[k].radius, LEAN.z_to_m))
            close = np.flatnonzero((np.abs(rel[:, 0]) <= reach) & (np.abs(rel[:, 1]) <= reach))
            base = np.array([poles[k].x, poles[k].y, poles[k].z])
            shaft = np.vstack([rel[close], np.asarray(points[own, :3], np.float64) - base])
            # static returns only: a tree's low branches and leaves around its trunk bent its fit
            still = np.concatenate([lab[close], seg.labels[own]]) == STATIC
            leans.append(shaft_lean(shaft[still], poles[k].radius, LEAN))
            if not windowed:
                images[k] = image_from_local(rel[image_mask(lab, cfg.foliage_in_image)], cfg.image)
        if windowed and poles:
            assert win is not None and drawn is not None
            # the earlier scans' returns as far as a Pole-Image of the farthest pole reaches
            reach = max(window_reach_m(cfg), cfg.max_range_m + cfg.image.radius_m)
            images = pole_images(win.drawn_with(points, drawn, reach), poles, cfg.image)
        t2 = time.perf_counter()
        desc = self.encoder.encode(images) if poles else np.zeros((0, self.encoder.config.dim), np.float32)
        t3 = time.perf_counter()
        # the range image the change evidence looks cells up in (the pose comes later, with the map)
        sight = None
        if poles and seg.grid is not None and seg.nearest is not None and _row_per_laser(seg):
            # the segmenter's image, at the evidence's columns
            sight = RangeView.of_nearest(seg.grid, seg.nearest, cfg.max_range_m, cols=SIGHT_COLS)
        elif poles:
            # no segmenter's image, or one whose rows join lasers (the VLS-128's): the sensor's own
            sight = RangeView.of_points(points, seg.sensor, cfg.max_range_m, seg.azimuth)
        t4 = time.perf_counter()
        # as far as the ground was told: beyond it every return would read as a wall
        plan = scan_plan(points, ground[1], seg.labels, ground_range_m(cfg.detection))
        t5 = time.perf_counter()
        return ScanPoles(
            poles,
            images,
            desc,
            [rel.astype(np.float32) for rel, _, _ in local],
            labels,
            own_movable,
            SegmentationSummary(self.segmenter.version, seg.sensor, seg.judged, seg.note, seg.counts()),
            sight,
            {
                "segment": ts - t0,
                "ground": tg - ts,
                "detect": t1 - tg,
                "image": t2 - t1,
                "encode": t3 - t2,
                "sight": t4 - t3,
                "plan": t5 - t4,
            },
            doubted,
            leans,
            plan,
            earlier + 1,
            drawn,
            (earlier + 1) if windowed else 1,
        )


def window_reach_m(config: PipelineConfig) -> float:
    """How far from a scan's sensor (along x and y) the earlier scans of its window are read: the ground's
    reach and a cell (farther points are read by neither the ground nor the pole search)."""
    return ground_range_m(config.detection) + config.detection.ground.cell_m


def _row_per_laser(seg: Segmentation) -> bool:
    """Whether the segmenter's range image of ``seg`` has a row per laser of its sensor, as the change
    evidence's thresholds were calibrated on (its rows join lasers closer than it reads apart)."""
    return (
        seg.sensor is not None
        and seg.grid is not None
        and seg.grid.elevations_deg == profile(seg.sensor).elevations_deg
    )


def roll_to_world(images: npt.NDArray[np.uint8], yaw_rad: float) -> npt.NDArray[np.uint8]:
    """Pole-Images with sensor bearings -> world bearings, for a sensor heading ``yaw_rad`` (to the nearest
    column). images: (..., rows, cols)."""
    cols = images.shape[-1]
    shift = round(float(np.degrees(yaw_rad)) * cols / 360.0) % cols
    return np.roll(images, shift, axis=-1)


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

    # a worker whose web worker was killed (SIGKILL, out of memory) would wait on its queue for ever. Its
    # parent is the fork server, which leaves with the web worker: the worker is orphaned when its parent
    # changes, or when the web worker (its pid from the web worker itself) is gone
    server = os.getppid()

    def orphaned() -> None:
        while os.getppid() == server and _alive(parent):
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=orphaned, daemon=True, name="orphan-watch").start()
    import torch

    from poleimage.descriptor.encoder import Encoder

    torch.set_num_threads(torch_threads)
    global _WORKER
    _WORKER = ScanPipeline(Encoder.load(model_path), PipelineConfig.model_validate_json(config_json))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process now has the pid
        return False
    return True


def _run_in_worker(
    points: npt.NDArray[np.float32] | None,
    sensor: str | None = None,
    window: Window | None = None,
    reading: SensorReading | None = None,
) -> ScanPoles | str:
    assert _WORKER is not None, "worker not initialised"
    if points is None:  # the warm-up call: which encoder and segmenter this worker runs
        return f"{_WORKER.encoder.version} {_WORKER.segmenter.version}"
    return _WORKER.process(points, sensor, window, reading)


class PipelinePool:
    """``ScanPipeline.process`` in worker processes: a web worker that receives scans hands their CPU work
    to ``processes`` processes (all cores, whatever the connections do), and is left with the parsing and
    the database. Workers are forked from a fork server without threads (``poleimage.workers``), not from
    the caller (it has threads); a worker that dies is replaced and its scan run once more."""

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
                    mp_context=worker_context(),
                    initializer=_start_worker,
                    initargs=self._args,
                )
            return self._pool

    def start(self) -> None:
        """Start every worker now (each loads the encoder and the segmenter) and check that
        they run this encoder and the config's segmenter."""
        pool = self._executor()
        want = f"{self.encoder.version} {load_segmenter(self.config.segmentation.model_path).version}"
        for versions in pool.map(_run_in_worker, [None] * self.processes):
            if versions != want:
                raise PipelineUnavailableError(f"a worker runs encoder and segmenter {versions}, not {want}")

    def process(
        self,
        points: npt.NDArray[np.float32],
        sensor: str | None = None,
        window: Window | None = None,
        reading: SensorReading | None = None,
    ) -> ScanPoles:
        """``ScanPipeline.process`` in a worker."""
        for attempt in range(2):
            pool = self._executor()
            try:
                out = pool.submit(_run_in_worker, points, sensor, window, reading).result()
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
