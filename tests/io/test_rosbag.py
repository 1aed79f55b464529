"""ROS bags read as scans: bags written here by rosbags itself (ROS 2 and ROS 1), their clouds, stamps and
poses read back exactly; bad bags refused with a reason."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from poleimage.io.rosbag import Bag, BagError, is_bag
from poleimage.matching import pose_from_xyyaw
from tests.conftest import ROS_T0 as T0

Writer = Callable[..., None]


def _scans(k: int = 3) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(0)
    out = []
    for i in range(k):
        pts = rng.normal(0, 10, (500, 4)).astype(np.float32)
        pts[0, :3] = np.nan  # a ray without a return, as drivers write them into organised clouds
        out.append((pts, pose_from_xyyaw(2.0 * i, 1.0, 1.7, 0.1 * i)))
    return out


@pytest.mark.parametrize("ros1", [False, True])
def test_a_bag_reads_back_its_clouds_stamps_and_poses(
    tmp_path: Path, ros1: bool, write_ros_bag: Writer
) -> None:
    path = tmp_path / ("drive.bag" if ros1 else "drive")
    scans = _scans()
    write_ros_bag(path, scans, ros1=ros1)
    assert is_bag(path)
    bag = Bag(path)
    assert bag.topic == "/velodyne_points" and [s.number for s in bag.scans] == [0, 1, 2]
    assert [s.stamp_ns for s in bag.scans] == [T0, T0 + 100_000_000, T0 + 200_000_000]
    for s, (_, pose) in zip(bag.scans, scans, strict=True):
        got = bag.pose(s.stamp_ns)  # the odometry 10 ms later: within the tolerance
        assert got is not None
        np.testing.assert_allclose(got, pose, atol=1e-9)
    assert bag.pose(T0 - 10**9) is None  # a second before: no pose
    for k, ((number, points), (want, _)) in enumerate(zip(bag.clouds(), scans, strict=True)):
        assert number == k
        np.testing.assert_array_equal(points, want[1:])  # the NaN point left out
    assert [k for k, _ in bag.clouds({2})] == [2]


def test_bags_that_are_not_scans_are_refused_with_a_reason(tmp_path: Path, write_ros_bag: Writer) -> None:
    (tmp_path / "broken.bag").write_bytes(b"#ROSBAG V2.0\n garbage")
    with pytest.raises(BagError, match="not a readable ROS bag"):
        Bag(tmp_path / "broken.bag")
    write_ros_bag(tmp_path / "two", _scans(1))
    with pytest.raises(BagError, match="no PointCloud2 topic '/lidar'"):
        Bag(tmp_path / "two", topic="/lidar")
    write_ros_bag(tmp_path / "no_odom", _scans(2), odometry=False)
    bag = Bag(tmp_path / "no_odom")
    assert not bag.has_poses and bag.pose(T0) is None


def test_poses_from_tf_where_the_bag_has_no_odometry(tmp_path: Path, write_ros_bag: Writer) -> None:
    scans = _scans(2)
    write_ros_bag(tmp_path / "tf", scans, odometry=False, tf=True)
    bag = Bag(tmp_path / "tf")
    for s, (_, pose) in zip(bag.scans, scans, strict=True):
        got = bag.pose(s.stamp_ns)
        assert got is not None
        np.testing.assert_allclose(got, pose, atol=1e-9)
