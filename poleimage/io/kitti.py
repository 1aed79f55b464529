"""KITTI odometry layout: ``velodyne/NNNNNN.bin`` (float32 x, y, z, intensity), ``poses.txt`` (3x4 row-major
per line) and SemanticKITTI ``labels/NNNNNN.label`` (uint32: class in the low 16 bits, instance in the
high 16)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from poleimage.errors import ScanFormatError
from poleimage.scan import validate_points


def read_kitti_bin(path: str | Path) -> npt.NDArray[np.float32]:
    """Read a KITTI ``.bin`` scan: returns (N, 4) float32 x, y, z (metres, sensor frame), intensity."""
    raw = Path(path).read_bytes()
    return parse_kitti_bin(raw, name=str(path))


def parse_kitti_bin(raw: bytes, name: str = "scan") -> npt.NDArray[np.float32]:
    """Parse the bytes of a KITTI ``.bin`` scan into (N, 4) float32; raises ScanFormatError when malformed."""
    if len(raw) % 16 != 0:
        raise ScanFormatError(
            f"{name}: {len(raw)} bytes is not a whole number of 16-byte points (float32 x, y, z, intensity)"
        )
    points = np.frombuffer(raw, dtype="<f4").reshape(-1, 4).copy()
    validate_points(points)
    return points


def write_kitti_bin(path: str | Path, points: npt.NDArray[np.float32]) -> None:
    """Write (N, 4) float32 points as a KITTI ``.bin`` file (little-endian)."""
    validate_points(points)
    Path(path).write_bytes(np.ascontiguousarray(points, dtype="<f4").tobytes())


def read_poses(path: str | Path) -> npt.NDArray[np.float64]:
    """Read ``poses.txt``: one row-major 3x4 pose per line. Returns (K, 4, 4) float64."""
    rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    if rows.shape[1] != 12:
        raise ScanFormatError(f"{path}: each line must hold 12 numbers, found {rows.shape[1]}")
    poses = np.tile(np.eye(4), (rows.shape[0], 1, 1))
    poses[:, :3, :4] = rows.reshape(-1, 3, 4)
    return poses


def write_poses(path: str | Path, poses: npt.NDArray[np.float64]) -> None:
    """Write (K, 4, 4) poses as ``poses.txt`` lines with 9 significant digits, as KITTI does."""
    rows = np.asarray(poses, dtype=np.float64)[:, :3, :4].reshape(-1, 12)
    lines = [" ".join(f"{v:.9e}" for v in row) for row in rows]
    Path(path).write_text("\n".join(lines) + "\n")


def read_labels(path: str | Path) -> tuple[npt.NDArray[np.uint16], npt.NDArray[np.uint16]]:
    """Read a SemanticKITTI ``.label`` file: returns (semantic class, instance id), each (N,) uint16."""
    raw = np.fromfile(path, dtype="<u4")
    return (raw & 0xFFFF).astype(np.uint16), (raw >> 16).astype(np.uint16)


def write_labels(
    path: str | Path, semantic: npt.NDArray[np.integer], instance: npt.NDArray[np.integer]
) -> None:
    """Write per-point labels as a SemanticKITTI ``.label`` file (uint32, instance << 16 | class)."""
    sem = np.asarray(semantic, dtype=np.uint32)
    inst = np.asarray(instance, dtype=np.uint32)
    if sem.shape != inst.shape or sem.ndim != 1:
        raise ScanFormatError("semantic and instance labels must be 1-D arrays of one length")
    ((inst << 16) | (sem & 0xFFFF)).astype("<u4").tofile(path)
