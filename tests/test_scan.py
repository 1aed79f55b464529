import numpy as np
import pytest

from poleimage.errors import ScanFormatError
from poleimage.scan import Scan, transform_points


def test_scan_rejects_wrong_dtype_and_shape() -> None:
    with pytest.raises(ScanFormatError, match="float32"):
        Scan(np.zeros((3, 4), np.float64))
    with pytest.raises(ScanFormatError, match=r"\(N, 4\)"):
        Scan(np.zeros((3, 3), np.float32))


def test_scan_rejects_infinite_values() -> None:
    pts = np.zeros((2, 4), np.float32)
    pts[1, 0] = np.inf
    with pytest.raises(ScanFormatError, match="1 rows"):
        Scan(pts)


def test_scan_rejects_non_rigid_pose() -> None:
    pose = np.eye(4)
    pose[0, 0] = 2.0
    with pytest.raises(ScanFormatError, match="orthonormal"):
        Scan(np.zeros((1, 4), np.float32), pose=pose)


def test_world_xyz_applies_rotation_then_translation() -> None:
    pose = np.eye(4)
    pose[:2, :2] = [[0.0, -1.0], [1.0, 0.0]]  # 90 degrees about z
    pose[:3, 3] = [10.0, 0.0, 1.0]
    scan = Scan(np.array([[1.0, 0.0, 0.0, 0.5]], np.float32), pose=pose)
    np.testing.assert_allclose(scan.world_xyz(), [[10.0, 1.0, 1.0]])
    np.testing.assert_allclose(transform_points(pose, [[0.0, 2.0, 0.0]]), [[8.0, 0.0, 1.0]])
