"""Pole detection in single scans: local ground estimation first."""

from poleimage.detection.ground import GroundConfig, GroundModel, estimate_ground

__all__ = ["GroundConfig", "GroundModel", "estimate_ground"]
