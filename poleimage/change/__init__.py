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
from poleimage.change.visibility import Sight, line_of_sight

__all__ = [
    "CalibrationConfig",
    "CalibrationError",
    "Explanation",
    "Region",
    "Sight",
    "Thresholds",
    "calibrate",
    "difference_rgb",
    "drift",
    "explain",
    "line_of_sight",
    "persists",
    "visible_columns",
]
