"""Change detection: descriptor drift, calibrated thresholds, persistence, and what changed in words."""

from poleimage.change.drift import (
    CalibrationConfig,
    CalibrationError,
    Thresholds,
    calibrate,
    drift,
    persists,
)
from poleimage.change.explain import Explanation, Region, difference_rgb, explain, visible_columns

__all__ = [
    "CalibrationConfig",
    "CalibrationError",
    "Explanation",
    "Region",
    "Thresholds",
    "calibrate",
    "difference_rgb",
    "drift",
    "explain",
    "persists",
    "visible_columns",
]
