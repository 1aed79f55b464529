"""One scan through the science: detect poles, draw their Pole-Images, encode them. The service and the
benchmarks use this one pipeline; identification and change detection come after it (``matching``,
``change``), because they need the map."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from poleimage.descriptor.image import PoleImageConfig, image_from_local, local_point_sets
from poleimage.detection import DetectionConfig, Pole, detect_poles, pole_ground

if TYPE_CHECKING:
    from poleimage.descriptor.encoder import Encoder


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
