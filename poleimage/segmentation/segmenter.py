"""The ``Segmenter``: every return of a scan labelled static, vehicle, person or foliage.

It projects the scan onto the range image of its sensor (named by the caller, or told from the scan's
elevations; ``range_grid``: a row per laser, lasers closer than the training sensors' share one, and the
firings of a sensor of few columns a turn widened to the columns of one of many), runs the bundled
RangeSegNet and reads the label of every return. A scan whose beam layout
matches no known sensor is not guessed at: every return is taken as static (what the pipeline did before
it had a segmenter), and the result says so (``judged`` False, with the reason).
"""

from __future__ import annotations

import copy
import functools
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from poleimage.descriptor.encoder import (
    FORMAT_VERSION,
    CheckpointError,
    bundled_path,
    load_weights,
    read_checkpoint,
    weights_version,
)
from poleimage.errors import PoleImageError
from poleimage.segmentation.classes import CLASS_NAMES, FOLIAGE, PERSON, STATIC, VEHICLE, is_movable
from poleimage.segmentation.model import RangeSegNet, SegmenterConfig, argmax_classes
from poleimage.segmentation.range_image import Projection, ProjectionConfig, project
from poleimage.sensors import MIN_TELL, PROFILES, SensorReading, elevations_of, profile, tell_sensor

log = logging.getLogger(__name__)

DEFAULT_SEGMENTER = "segmenter.pt"
CHECKPOINT_KIND = "segmenter"
# a return called static that the segmenter gave a vehicle or a person this probability or more is *doubted*:
# measured on the evaluation city (seed 7, every 12th scan of session 1, returns within 15 m above the
# ground called static), a tenth of the truly static ones reach 0.11, against half of the bicycles (0.12)
# and three quarters of the people (0.14) the segmenter took for static
DOUBT_P = 0.1
# the finest laser spacing the segmenter reads as rows of their own (degrees): the sensors it was trained on
# are 0.33 (the HDL-64E's upper block) to 2 degrees apart; a VLS-128's 0.11 would show every object three
# times as tall in rows as it learnt them (vehicle IoU 0.09 against the HDL-64E's 0.80, README)
FINEST_ROW_DEG = 0.3
# where a sensor's rows read better coarser, measured: the VLS-128's 0.11-degree lasers four to a row (0.44
# degrees) and its lower block's 0.40 two to a row, 50 rows for 80, took vehicle IoU from 0.54 to 0.75 and
# foliage from 0.37 to 0.46 on the tuning town (seed 101, every 5th scan; person 0.39 to 0.38, static 0.91
# alike; README, "The 128-laser sensors' cost, and a VLS-128's rows"). The OS1-128's 0.35 two to a row lost
# foliage (0.64 to 0.48): it keeps a row per laser. (The VLS-128's lower block lies 0.396 degrees apart: a
# threshold under it would keep those lasers a row each.)
FINEST_ROW_DEG_OF = {"VLS-128": 0.4}


def default_segmenter_path() -> Path:
    """The segmenter bundled with the package (``poleimage/models/segmenter.pt``)."""
    return bundled_path(DEFAULT_SEGMENTER)


def segmenter_checkpoint(model: RangeSegNet, **meta: Any) -> dict[str, Any]:
    """The dict saved as a segmenter checkpoint: format version, kind, model config, weights and ``meta``."""
    return {
        "format_version": FORMAT_VERSION,
        "kind": CHECKPOINT_KIND,
        "model_config": model.config.to_dict(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        **meta,
    }


def read_network(path: str | Path) -> tuple[RangeSegNet, dict[str, Any]]:
    """The trainable network of segmenter checkpoint ``path`` (not fused for inference) and its metadata."""
    p = Path(path)
    ckpt = read_checkpoint(p)
    if ckpt.get("kind") != CHECKPOINT_KIND:
        raise CheckpointError(f"{p}: not a segmenter checkpoint (kind {ckpt.get('kind')!r})")
    model = RangeSegNet(SegmenterConfig.from_dict(ckpt["model_config"]))
    load_weights(model, ckpt, p)
    return model, {k: v for k, v in ckpt.items() if k not in ("state_dict", "optimizer")}


def segmenter_rows(
    elevations_deg: tuple[float, ...], finest_deg: float = FINEST_ROW_DEG
) -> tuple[float, ...]:
    """The elevations of the range image's rows for lasers at ``elevations_deg`` (highest first): a row per
    laser, but lasers nearer than ``finest_deg`` below a row's first share it (at their mean elevation)."""
    rows: list[list[float]] = []
    for e in elevations_deg:
        if rows and rows[-1][0] - e < finest_deg:
            rows[-1].append(e)
        else:
            rows.append([e])
    return tuple(float(np.mean(r)) for r in rows)


def range_grid(config: SegmenterConfig, sensor: str) -> ProjectionConfig:
    """The range image a RangeSegNet of ``config`` reads scans of ``sensor`` on, as like the training
    sensors' as the sensor allows: a row per laser (lasers closer than ``FINEST_ROW_DEG`` below a row's
    first share it, or than the sensor's own in ``FINEST_ROW_DEG_OF``), each firing of a sensor of few
    columns a turn (``round(config.cols / columns)`` of 2 or more: 1365 or fewer at 2048) shown in that
    many columns; padded below to the rows its levels divide."""
    prof = profile(sensor)
    repeat = max(1, round(config.cols / prof.columns))
    while config.cols % repeat:
        repeat -= 1
    rows = segmenter_rows(prof.elevations_deg, FINEST_ROW_DEG_OF.get(sensor, FINEST_ROW_DEG))
    grid = ProjectionConfig(elevations_deg=rows, cols=config.cols, repeat=repeat)
    return grid.padded(config.row_multiple)


@dataclass(frozen=True)
class Segmentation:
    """Per-return classes of one scan. labels: (N,) uint8 of STATIC, VEHICLE, PERSON, FOLIAGE;
    sensor: the beam layout it was read with (None when none fitted); judged: False when the segmenter
    could not judge the scan and every return was taken as static; note: why, in words; grid and
    nearest: the range image it read the scan on and the nearest return of each pixel (metres, inf where
    none; None when it did not judge the scan), for what else looks pixels up (the change evidence);
    logits: (K, N) the network's logits of the returns (None when it did not judge the scan), from which
    ``doubted`` reads the returns it doubted; azimuth: (N,) float32 radians, the returns' azimuths it
    projected them by (``range_image.azimuths_of``; None when it did not judge the scan), for what else
    reads the scan by azimuth."""

    labels: npt.NDArray[np.uint8]
    sensor: str | None
    judged: bool
    note: str = ""
    seconds: dict[str, float] = field(default_factory=dict)
    grid: ProjectionConfig | None = None
    nearest: npt.NDArray[np.float32] | None = field(default=None, repr=False)
    logits: torch.Tensor | None = field(default=None, repr=False)
    azimuth: npt.NDArray[np.float32] | None = field(default=None, repr=False)

    @property
    def movable(self) -> npt.NDArray[np.bool_]:
        """(N,) bool: vehicles and people, which never enter a Pole-Image or a change comparison."""
        return is_movable(self.labels)

    @property
    def foliage(self) -> npt.NDArray[np.bool_]:
        """(N,) bool: leaves and canopy, kept apart because they change with the season."""
        out: npt.NDArray[np.bool_] = self.labels == FOLIAGE
        return out

    def doubted(self, idx: npt.NDArray[np.intp] | None = None) -> npt.NDArray[np.bool_]:
        """(M,) bool for the returns ``idx`` (all when None): static ones it gave a vehicle or a person
        ``DOUBT_P`` or more (none where it did not judge the scan). Read for the returns asked only: the
        pipeline asks for those around its poles, 6.5 % of a real scan's (the whole scan's softmax took 3 ms
        of a real scan's 28)."""
        labels = self.labels if idx is None else self.labels[idx]
        if self.logits is None:
            return np.zeros(len(labels), bool)
        at = self.logits if idx is None else self.logits[:, torch.from_numpy(np.asarray(idx, np.int64))]
        with torch.inference_mode():
            p = torch.softmax(at, dim=0)
            doubt = (p[VEHICLE] + p[PERSON] >= DOUBT_P).numpy()
        out: npt.NDArray[np.bool_] = (labels == STATIC) & doubt
        return out

    def counts(self) -> dict[str, int]:
        """Returns per class, by name."""
        c = np.bincount(self.labels, minlength=len(CLASS_NAMES))
        return {n: int(c[k]) for k, n in enumerate(CLASS_NAMES)}


class Segmenter:
    """A trained RangeSegNet on the CPU, without gradients."""

    def __init__(self, model: RangeSegNet, meta: dict[str, Any] | None = None, name: str = "") -> None:
        self.meta = meta or {}
        self.version = weights_version(model, name or "segmenter")
        self.model = copy.deepcopy(model).eval().fuse_for_inference()

    @classmethod
    def load(cls, path: str | Path | None = None) -> Segmenter:
        """The segmenter of checkpoint ``path``, or the bundled one when None."""
        p = Path(path) if path is not None else default_segmenter_path()
        model, meta = read_network(p)
        return cls(model, meta, name=p.stem)

    @property
    def config(self) -> SegmenterConfig:
        return self.model.config

    def projection(self, sensor: str) -> ProjectionConfig:
        return range_grid(self.config, sensor)

    def segment(
        self,
        points: npt.NDArray[np.floating],
        sensor: str | None = None,
        reading: SensorReading | None = None,
    ) -> Segmentation:
        """Label every return of one scan.

        points: (N, >=3) sensor frame, metres. sensor: the sensor model (``"HDL-64E"``, ...); None tells it
        from the scan. A named sensor the segmenter does not know raises PoleImageError. reading: the
        scan's ``read_sensor``, where the caller read it (the service, checking an upload): the scan is
        then read as its ``name`` and not told again (PoleImageError for a ``sensor`` other than it).
        """
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise PoleImageError(f"points must be (N, >=3), got {pts.shape}")
        t0 = time.perf_counter()
        if reading is not None:
            if sensor not in (None, reading.name):
                raise PoleImageError(
                    f"sensor {sensor!r} given with a reading of the scan as {reading.name!r}"
                )
            sensor = reading.name
        if sensor is not None:
            profile(sensor)  # UnknownSensorError for a name no profile has
        told = tell_sensor(pts) if reading is None else reading.told
        name = sensor if sensor is not None else told
        if name is None:
            few = len(elevations_of(pts)) < MIN_TELL
            why = (
                f"too few returns to tell the sensor ({len(pts)})"
                if few
                else f"the scan's beam layout fits no known sensor ({', '.join(PROFILES)})"
            )
            return Segmentation(
                np.full(len(pts), STATIC, np.uint8),
                None,
                False,
                f"{why}: every return taken as static",
                {"segment": time.perf_counter() - t0},
            )
        # a named sensor is taken at its word; a scan that looks like another is said so
        note = "" if told in (None, name) else f"named {name}, but the scan's beam layout looks like {told}"
        if len(pts) == 0:
            return Segmentation(np.zeros(0, np.uint8), name, True, note, {"segment": 0.0})
        grid = self.projection(name).padded(self.config.row_multiple)
        proj = project(pts[:, :3], grid)
        labels, logits = self._classes(proj)
        seconds = {"segment": time.perf_counter() - t0}
        return Segmentation(
            labels, name, True, note, seconds, grid, proj.nearest_range(), logits, proj.azimuth
        )

    def predict(self, xyz: npt.NDArray[np.floating], projection: ProjectionConfig) -> npt.NDArray[np.uint8]:
        """(N, 3) sensor-frame returns -> (N,) uint8 classes, on the range image ``projection``."""
        return self._labels(project(xyz, projection.padded(self.config.row_multiple)))

    def _labels(self, proj: Projection) -> npt.NDArray[np.uint8]:
        return self._classes(proj)[0]

    def _classes(self, proj: Projection) -> tuple[npt.NDArray[np.uint8], torch.Tensor]:
        """The class of every return (P,) and the logits (K, P) it was read from."""
        slots = self.model.slots(proj.row, proj.col, proj.behind, (1, proj.rows, proj.cols))
        with torch.inference_mode():
            logits = self.model.logits(torch.from_numpy(proj.image)[None], torch.from_numpy(slots))
            labels = argmax_classes(logits)
        return labels.numpy(), logits


@functools.lru_cache(maxsize=4)
def _cached(path: str | None) -> Segmenter:
    return Segmenter.load(path)


def load_segmenter(path: str | Path | None = None) -> Segmenter:
    """``Segmenter.load``, once per path in a process (the first call reads the checkpoint)."""
    return _cached(None if path is None else str(path))
