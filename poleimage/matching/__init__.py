"""Identification of detected poles against a map, and the robot pose from pole correspondences."""

from poleimage.matching.identify import (
    Identification,
    MapPoles,
    MatchConfig,
    MatchingError,
    PairIndex,
    chance_agreement,
    hold_out,
    identify_with_prior,
    identify_without_prior,
    pose_from_xyyaw,
    rigid_2d,
    yaw_of,
)

__all__ = [
    "Identification",
    "MapPoles",
    "MatchConfig",
    "MatchingError",
    "PairIndex",
    "chance_agreement",
    "hold_out",
    "identify_with_prior",
    "identify_without_prior",
    "pose_from_xyyaw",
    "rigid_2d",
    "yaw_of",
]
