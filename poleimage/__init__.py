"""poleimage: pole-anchored LiDAR descriptors for long-term localisation and map maintenance.

The library works on numpy arrays and dataclasses; the web service lives in the separate ``app`` package.
"""

from poleimage.detection import DetectionConfig, Pole, detect_poles
from poleimage.errors import PoleImageError, ScanFormatError, SimulationError
from poleimage.scan import Scan

__all__ = [
    "DetectionConfig",
    "Pole",
    "PoleImageError",
    "Scan",
    "ScanFormatError",
    "SimulationError",
    "detect_poles",
]
__version__ = "0.1.0"
