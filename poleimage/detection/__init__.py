"""Pole detection in single scans: local ground estimation, then isolated vertical structure."""

from poleimage.detection.ground import GroundConfig, GroundModel, estimate_ground
from poleimage.detection.poles import DetectionConfig, Pole, detect_poles, pole_ground

__all__ = [
    "DetectionConfig",
    "GroundConfig",
    "GroundModel",
    "Pole",
    "detect_poles",
    "estimate_ground",
    "pole_ground",
]
