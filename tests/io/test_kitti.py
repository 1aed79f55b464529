from pathlib import Path

import numpy as np
import pytest

from poleimage.errors import ScanFormatError
from poleimage.io.kitti import (
    parse_kitti_bin,
    read_kitti_bin,
    read_labels,
    read_poses,
    write_kitti_bin,
    write_labels,
    write_poses,
)


def test_write_read_bin_roundtrips_points_exactly(tmp_path: Path) -> None:
    pts = np.array([[1.0, -2.0, 0.5, 0.25], [10.0, 3.0, -1.7, 0.99]], np.float32)
    write_kitti_bin(tmp_path / "a.bin", pts)
    assert (tmp_path / "a.bin").stat().st_size == 32
    np.testing.assert_array_equal(read_kitti_bin(tmp_path / "a.bin"), pts)


def test_parse_bin_truncated_raises_with_size() -> None:
    with pytest.raises(ScanFormatError, match="17 bytes"):
        parse_kitti_bin(b"\x00" * 17)


def test_parse_bin_nan_raises() -> None:
    raw = np.array([[0, 0, np.nan, 0]], "<f4").tobytes()
    with pytest.raises(ScanFormatError, match="NaN"):
        parse_kitti_bin(raw)


def test_poses_roundtrip_and_shape(tmp_path: Path) -> None:
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[1, :3, 3] = [1.5, -2.25, 0.125]
    c, s = np.cos(0.3), np.sin(0.3)
    poses[2, :2, :2] = [[c, -s], [s, c]]
    write_poses(tmp_path / "poses.txt", poses)
    lines = (tmp_path / "poses.txt").read_text().splitlines()
    assert len(lines) == 3 and len(lines[0].split()) == 12
    np.testing.assert_allclose(read_poses(tmp_path / "poses.txt"), poses, atol=1e-9)


def test_read_poses_wrong_width_raises(tmp_path: Path) -> None:
    (tmp_path / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(ScanFormatError, match="12 numbers"):
        read_poses(tmp_path / "poses.txt")


def test_labels_pack_class_low_and_instance_high(tmp_path: Path) -> None:
    write_labels(tmp_path / "a.label", np.array([80, 40]), np.array([7, 0]))
    raw = np.fromfile(tmp_path / "a.label", "<u4")
    assert raw.tolist() == [(7 << 16) | 80, 40]
    sem, inst = read_labels(tmp_path / "a.label")
    assert sem.tolist() == [80, 40] and inst.tolist() == [7, 0]
