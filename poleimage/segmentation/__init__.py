"""Per-return segmentation: static, vehicle, person, foliage.

``segment(points)`` labels every return of a scan with the bundled range-image segmenter; vehicles and
people (``movable``) never enter a Pole-Image or a change comparison, and foliage is kept apart because it
changes with the seasons.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from poleimage.segmentation.classes import CLASS_NAMES, FOLIAGE, PERSON, STATIC, VEHICLE, from_semantic_kitti
from poleimage.segmentation.segmenter import Segmentation, Segmenter, load_segmenter
from poleimage.sensors import SensorName

__all__ = [
    "CLASS_NAMES",
    "FOLIAGE",
    "PERSON",
    "STATIC",
    "VEHICLE",
    "Segmentation",
    "SegmentationConfig",
    "Segmenter",
    "from_semantic_kitti",
    "image_mask",
    "load_segmenter",
    "movable_mask",
    "segment",
]


class SegmentationConfig(BaseModel):
    """Which segmenter reads which sensor."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    sensor: SensorName | None = Field(None, description="the sensor model; None tells it from the scan")
    model_path: str | None = Field(None, description="a segmenter checkpoint; None takes the bundled one")


def image_mask(labels: npt.NDArray[np.uint8], foliage: bool = False) -> npt.NDArray[np.bool_]:
    """(N,) bool: the returns a Pole-Image is drawn from, static ones (and foliage with ``foliage``).
    Vehicles and people never are."""
    out: npt.NDArray[np.bool_] = np.isin(labels, (STATIC, FOLIAGE) if foliage else (STATIC,))
    return out


def segment(points: npt.NDArray[np.floating], config: SegmentationConfig | None = None) -> Segmentation:
    """Label every return of one scan: static, vehicle, person or foliage.

    points: (N, >=3) float32, x, y, z in metres in the sensor frame (x forward, z up), any further
    columns ignored. Returns a Segmentation: ``.labels`` (N,) uint8, ``.movable`` and ``.foliage`` (N,)
    bool, ``.sensor`` and ``.judged`` (False, with ``.note``, when the scan fits no known sensor and every
    return was taken as static).
    """
    cfg = config or SegmentationConfig()
    return load_segmenter(cfg.model_path).segment(points, cfg.sensor)


def movable_mask(
    points: npt.NDArray[np.floating], config: SegmentationConfig | None = None
) -> npt.NDArray[np.bool_]:
    """(N,) bool: the returns on vehicles and people, ``segment(points, config).movable``."""
    return segment(points, config).movable
