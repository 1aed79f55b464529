"""The Scan: one LiDAR sweep in the sensor frame, with optional pose and sensor metadata."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from poleimage.errors import ScanFormatError

FloatArray = npt.NDArray[np.float32]
Pose = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Scan:
    """One LiDAR sweep.

    points: (N, 4) float32, x, y, z in metres in the sensor frame (x forward, y left, z up), then intensity
        in [0, 1].
    pose: optional (4, 4) float64 sensor-to-world transform, ``X_world = pose[:3, :3] @ X + pose[:3, 3]``.
    sensor: optional sensor model name (``"HDL-64E"``, ...).
    """

    points: FloatArray
    pose: Pose | None = None
    sensor: str | None = None
    meta: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        validate_points(self.points)
        if self.pose is not None:
            validate_pose(self.pose)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def xyz(self) -> FloatArray:
        """(N, 3) float32 sensor-frame coordinates, metres."""
        return self.points[:, :3]

    def world_xyz(self) -> npt.NDArray[np.float64]:
        """(N, 3) float64 world coordinates; needs a pose."""
        if self.pose is None:
            raise ScanFormatError("scan has no pose: cannot transform to the world frame")
        return transform_points(self.pose, self.points[:, :3])


def transform_points(pose: Pose, xyz: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Apply a (4, 4) rigid transform to (N, 3) points; returns (N, 3) float64."""
    pts = np.asarray(xyz, dtype=np.float64)
    out: npt.NDArray[np.float64] = pts @ pose[:3, :3].T + pose[:3, 3]
    return out


def validate_points(points: npt.NDArray[np.generic]) -> None:
    """Raise ScanFormatError unless ``points`` is a finite (N, 4) float32 array."""
    if not isinstance(points, np.ndarray):
        raise ScanFormatError(f"points must be a numpy array, got {type(points).__name__}")
    if points.dtype != np.float32:
        raise ScanFormatError(f"points must be float32, got {points.dtype}")
    if points.ndim != 2 or points.shape[1] != 4:
        raise ScanFormatError(f"points must have shape (N, 4), got {points.shape}")
    if not np.isfinite(points).all():
        bad = int((~np.isfinite(points)).any(axis=1).sum())
        raise ScanFormatError(f"points hold {bad} rows with NaN or infinite values")


def validate_pose(pose: npt.NDArray[np.generic]) -> None:
    """Raise ScanFormatError unless ``pose`` is a finite rigid (4, 4) transform."""
    if pose.shape != (4, 4):
        raise ScanFormatError(f"pose must be 4x4, got {pose.shape}")
    if not np.isfinite(pose).all():
        raise ScanFormatError("pose holds NaN or infinite values")
    rot = pose[:3, :3].astype(np.float64)
    if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-3) or np.linalg.det(rot) < 0:
        raise ScanFormatError("pose rotation is not orthonormal with determinant +1")
    if not np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise ScanFormatError("pose's last row must be [0, 0, 0, 1]")
