"""Scan upload metadata and the answer a robot gets."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta
from typing import Literal

import numpy as np
import numpy.typing as npt
from pydantic import AwareDatetime, BaseModel, ConfigDict, Field, model_validator

from app.core.schemas import XY
from poleimage.errors import ScanFormatError
from poleimage.io.formats import ScanFormat
from poleimage.matching import pose_from_xyyaw
from poleimage.scan import validate_pose
from poleimage.sensors import SensorName

Name = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9._:-]+$")
MAX_COORD_M = 1e7
EARLIEST = datetime(1970, 1, 1, tzinfo=UTC)


def check_rigid(m: npt.NDArray[np.float64], what: str, named: bool = False) -> None:
    """ValueError (a 422 in a request) unless ``m`` is a finite rigid 4x4 transform within ``MAX_COORD_M``
    of the origin; the message names ``what`` (and, ``named``, the pose check's own message too)."""
    if not np.isfinite(m).all():
        raise ValueError(f"{what} holds NaN or infinite values")
    if np.abs(m[:3, 3]).max() > MAX_COORD_M:
        raise ValueError(f"{what}'s position is beyond {MAX_COORD_M:.0e} m")
    try:
        validate_pose(m)
    except ScanFormatError as e:
        raise ValueError(f"{what}: {e}" if named else str(e)) from e


class PosePrior(BaseModel):
    """Where the robot thinks it is: a 4x4 sensor-to-world ``matrix``, or ``x``, ``y`` (``z``) and
    ``yaw_deg``; with 1-sigma uncertainties of position and heading."""

    model_config = ConfigDict(extra="forbid")

    matrix: list[list[float]] | None = Field(None, description="4x4 row-major sensor-to-world transform")
    x: float | None = None
    y: float | None = None
    z: float = 0.0
    yaw_deg: float | None = None
    sigma_xy_m: float = Field(1.0, ge=0.0, le=1000.0, description="1-sigma position uncertainty, metres")
    sigma_yaw_deg: float = Field(5.0, ge=0.0, le=180.0, description="1-sigma heading uncertainty, degrees")

    @model_validator(mode="after")
    def _check(self) -> PosePrior:
        has_xy = self.x is not None or self.y is not None or self.yaw_deg is not None
        if (self.matrix is None) == (not has_xy):
            raise ValueError("give either 'matrix' or 'x', 'y' and 'yaw_deg', not both or neither")
        if self.matrix is None and (self.x is None or self.y is None or self.yaw_deg is None):
            raise ValueError("'x', 'y' and 'yaw_deg' go together")
        check_rigid(self.as_matrix(), "the pose")
        return self

    def as_matrix(self) -> npt.NDArray[np.float64]:
        if self.matrix is not None:
            m = np.asarray(self.matrix, dtype=np.float64)
            if m.shape != (4, 4):
                raise ValueError(f"'matrix' must be 4x4, got {m.shape}")
            return m
        assert self.x is not None and self.y is not None and self.yaw_deg is not None
        if not all(math.isfinite(v) for v in (self.x, self.y, self.z, self.yaw_deg)):
            raise ValueError("the pose holds NaN or infinite values")
        return pose_from_xyyaw(self.x, self.y, self.z, math.radians(self.yaw_deg))


class ScanMetadata(BaseModel):
    """The JSON sent with a scan file (form field ``metadata``)."""

    model_config = ConfigDict(extra="forbid")

    robot: str = Name
    session: str = Name
    captured_at: AwareDatetime | None = Field(None, description="when the scan was taken (with a timezone)")
    frame: int | None = Field(
        None,
        ge=0,
        le=2**31 - 1,
        description="the scan's number in its session, every scan the sensor took counted (a KITTI file's "
        "number). Without a pose prior, the robot is tracked from its earlier scans only where this scan "
        "and they say how far apart they were taken: by captured_at, else by frame",
    )
    pose_prior: PosePrior | None = None
    format: ScanFormat | None = Field(None, description="the file's format; default: told from its bytes")
    sensor: SensorName | None = Field(
        None, description="the LiDAR model; default: told from the scan's beam layout (the answer says which)"
    )
    odometry: list[list[float]] | None = Field(
        None,
        description="4x4 row-major sensor-to-odometry transform: the robot's own odometry at the scan (any "
        "frame fixed over the session; only the motion between scans is read, never a pose in the map). "
        "With it, a sparse sensor's poles (16 lasers or fewer) are found in the scan and the session's "
        "scans before it together, stacked by the odometry (the answer's window_scans)",
    )

    @model_validator(mode="after")
    def _plausible_odometry(self) -> ScanMetadata:
        if self.odometry is not None:
            if [len(row) for row in self.odometry] != [4, 4, 4, 4]:
                raise ValueError("'odometry' must be 4 rows of 4 numbers")
            check_rigid(np.asarray(self.odometry, dtype=np.float64), "the odometry", named=True)
        return self

    def odometry_matrix(self) -> npt.NDArray[np.float64] | None:
        return None if self.odometry is None else np.asarray(self.odometry, dtype=np.float64)

    @model_validator(mode="after")
    def _plausible_time(self) -> ScanMetadata:
        if self.captured_at is not None:
            at = self.captured_at.astimezone(UTC)
            if not (EARLIEST <= at <= datetime.now(UTC) + timedelta(days=1)):
                raise ValueError(
                    f"captured_at {self.captured_at.isoformat()} is not between 1970 and tomorrow"
                )
            # stored as UTC: SQLite keeps no offset, and the same instant must read back alike everywhere
            self.captured_at = at
        return self


class DetectionPublic(BaseModel):
    index: int
    x: float = Field(description="axis in the sensor frame, metres")
    y: float
    z: float = Field(description="the pole's base (local ground), sensor frame")
    range_m: float
    radius_m: float
    height_m: float
    score: float
    world_xy: XY | None
    status: Literal["identified", "candidate", "rejected", "unidentified", "movable"] = Field(
        description="identified: a mapped pole; candidate: an unmapped pole seen before or new; rejected: "
        "where an operator rejected one; movable: its own returns are mostly a person's or a vehicle's (by "
        "the segmenter), never a new pole; unidentified: no pose to place it"
    )
    pole_id: int | None
    observation_id: int
    drift: float | None
    threshold: float | None
    # None in answers stored before the service segmented scans
    movable_share: float | None = Field(
        None, description="share of the returns around the pole on vehicles and people"
    )
    foliage_share: float | None = Field(None, description="share of the returns around the pole on foliage")
    own_movable_share: float | None = Field(
        None, description="share of the pole's own returns (on its shaft) on vehicles and people"
    )
    lean_deg: float | None = Field(
        None,
        description="the shaft's lean from the vertical, degrees (a line fitted to its returns 0.5-3.5 m "
        "above its base); null where too little of it was seen, and in answers stored before 2026-12-17",
    )
    change_score: float | None = Field(
        None,
        description="the change evidence of this robot's pass by the pole so far: the score of its best "
        "region added or removed where the pass and the pole's reference both saw (the change scorer's "
        "probability that it is a real change; None: no reference, no pose)",
    )
    change_threshold: float | None = Field(None, description="the threshold of the pass's range band")


class PosePublic(BaseModel):
    source: Literal["prior", "refined", "estimated", "tracked", "none"]
    matrix: list[float] | None = Field(description="16 numbers, row-major sensor-to-world")
    x: float | None
    y: float | None
    yaw_deg: float | None
    matched_poles: int


class SegmentationPublic(BaseModel):
    """What the segmenter made of the scan. With ``judged`` false it could not read the scan's beam layout
    and every return was taken as static (``note`` says why)."""

    segmenter: str = Field(description="the segmenter's version")
    sensor: str | None = Field(description="the sensor the scan was read as")
    judged: bool
    note: str
    returns: dict[str, int] = Field(description="returns per class: static, vehicle, person, foliage")


class ChangeRef(BaseModel):
    id: int
    kind: str
    pole_id: int


class ScanPublic(BaseModel):
    id: int
    robot: str
    session: str
    captured_at: datetime | None
    frame: int | None = None
    points: int
    format: str
    sensor: str | None = Field(
        None, description="the sensor the scan was read as (None: too few returns to tell, or stored before)"
    )
    sensor_source: Literal["named", "told"] | None = Field(
        None, description="named in the metadata, or told from the elevations of the scan's returns"
    )
    encoder_version: str
    map_version: int
    pose: PosePublic
    segmentation: SegmentationPublic | None = Field(
        None, description="what the segmenter made of the scan (None: stored before the service segmented)"
    )
    window_scans: int = Field(
        1,
        description="the scans the poles were found in: 1, this scan alone; more, it and the session's "
        "scans before it, stacked by the odometry the robot gave (sparse sensors only)",
    )
    detections: list[DetectionPublic]
    changes_proposed: list[ChangeRef]
    replayed: bool = Field(False, description="true when this answers a retried Idempotency-Key")
