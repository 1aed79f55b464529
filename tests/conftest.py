"""Shared fixtures: simulated data sets generated once per test run, and the real samples when present."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest

from poleimage.sim import Dataset, SimConfig, simulate

if TYPE_CHECKING:
    from poleimage.training.tracking import Observations

REAL_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


def rings(elevations: tuple[float, ...], per_ring: int = 600, r: float = 15.0) -> np.ndarray:
    """A scan of a cylinder wall ``r`` metres around the sensor, one ring of returns per laser elevation
    (degrees): (N, 4) float32, sensor frame."""
    az = np.linspace(-np.pi, np.pi, per_ring, endpoint=False)
    e = np.deg2rad(np.repeat(elevations, per_ring))
    a = np.tile(az, len(elevations))
    pts = np.stack([r * np.cos(e) * np.cos(a), r * np.cos(e) * np.sin(a), r * np.sin(e)], axis=1)
    return np.hstack([pts, np.zeros((len(pts), 1))]).astype(np.float32)


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    """The 'small' preset (2x2 blocks, 3 sessions of 65 scans, 12 changes), seed 1."""
    return simulate(SimConfig.preset("small", seed=1), tmp_path_factory.mktemp("small"))


@pytest.fixture(scope="session")
def tiny_vlp16(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    """The 'tiny' preset seen by a VLP-16, seed 3: a sparse sensor's town, for windows of scans."""
    cfg = SimConfig.preset("tiny", seed=3)
    cfg = cfg.model_copy(update={"sensor": cfg.sensor.model_copy(update={"model": "VLP-16"})})
    return simulate(cfg, tmp_path_factory.mktemp("tiny16"))


@dataclass(frozen=True)
class Drive:
    """A simulated data set's scans as a robot uploads them: each scan's file and its metadata (with its
    pose as a prior), and the map drive's scans with one pole's shaft tilted. ``map_scans``, ``tilt_pass``
    and ``tilt_deg`` are the tilt tests' map drive, their passes and the tilt."""

    ds: Dataset
    map_scans: int = 15
    tilt_pass: range = range(6)
    tilt_deg: float = 8.0
    shaft_m: float = 0.35  # returns this near the axis are the shaft's

    def scan(self, session: int, i: int) -> bytes:
        """Scan i of a session, as its file holds it (KITTI .bin)."""
        return self.ds.sessions[session].scan_path(i).read_bytes()

    def meta(self, session: int, i: int, **extra: Any) -> dict[str, Any]:
        """Scan i's metadata: robot r1, the session's name, its pose as a prior (0.3 m, 1 degree)."""
        from poleimage.matching import yaw_of

        pose = self.ds.sessions[session].poses[i]
        prior = {
            "x": float(pose[0, 3]),
            "y": float(pose[1, 3]),
            "z": float(pose[2, 3]),
            "yaw_deg": math.degrees(yaw_of(pose)),
            "sigma_xy_m": 0.3,
            "sigma_yaw_deg": 1.0,
        }
        return {"robot": "r1", "session": self.ds.sessions[session].name, "pose_prior": prior, **extra}

    def sheared(self, i: int, base: tuple[float, float, float], deg: float) -> bytes:
        """Scan i of the map drive with the shaft at ``base`` (world) leaning ``deg`` toward the world's +x
        (sheared about its base: what a tilted pole's returns look like, up to what it hides)."""
        pts = np.fromfile(self.ds.sessions[0].scan_path(i), np.float32).reshape(-1, 4).copy()
        pose = self.ds.sessions[0].poses[i]
        world = pts[:, :3].astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
        rel = world - np.asarray(base)
        shaft = (np.hypot(rel[:, 0], rel[:, 1]) <= self.shaft_m) & (rel[:, 2] > 0.05)
        world[shaft, 0] += rel[shaft, 2] * math.tan(math.radians(deg))
        pts[shaft, :3] = ((world[shaft] - pose[:3, 3]) @ pose[:3, :3]).astype(np.float32)
        return pts.tobytes()


@pytest.fixture(scope="session")
def small_drive(small_dataset: Dataset) -> Drive:
    """The small town's scans as a robot uploads them (``Drive``)."""
    return Drive(small_dataset)


@pytest.fixture(scope="session")
def small_observations(small_dataset: Dataset) -> Observations:
    """The small town's poles tracked in all its sessions, every scan (``collect(small_dataset, workers=1)``),
    shared by the tests that read them; its arrays are read-only so that no test can change another's."""
    from poleimage.training.tracking import collect

    obs = collect(small_dataset, workers=1)
    for value in vars(obs).values():
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
    return obs


@pytest.fixture(scope="session")
def real_data() -> Path:
    """../shared/data/real: KITTI samples, not part of the project; tests that need them skip without."""
    if not (REAL_DATA / "kitti00" / "poses.txt").exists():
        pytest.skip(f"real KITTI samples not found at {REAL_DATA} (they live beside the project, not in it)")
    return REAL_DATA


# ROS bags written by rosbags itself, for the bag reader's and the uploader's tests


def _ros_types() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


ROS_T0 = 1_700_000_000_000_000_000  # ns: the first stamp of a bag ``write_ros_bag`` writes


def _cloud(points: np.ndarray, stamp_ns: int, frame: str = "velodyne") -> Any:
    T = _ros_types().types
    fields = [
        T["sensor_msgs/msg/PointField"](name=n, offset=4 * k, datatype=7, count=1)
        for k, n in enumerate(("x", "y", "z", "intensity"))
    ]
    data = np.ascontiguousarray(points, "<f4").view(np.uint8).reshape(-1)
    return T["sensor_msgs/msg/PointCloud2"](
        header=_header(stamp_ns, frame),
        height=1,
        width=len(points),
        fields=fields,
        is_bigendian=False,
        point_step=16,
        row_step=16 * len(points),
        data=data,
        is_dense=True,
    )


def _header(stamp_ns: int, frame: str) -> Any:
    T = _ros_types().types
    stamp = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def _odometry(pose: np.ndarray, stamp_ns: int) -> Any:
    T = _ros_types().types
    yaw = math.atan2(pose[1, 0], pose[0, 0])
    p = T["geometry_msgs/msg/Point"](x=float(pose[0, 3]), y=float(pose[1, 3]), z=float(pose[2, 3]))
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    cov = np.zeros(36)
    return T["nav_msgs/msg/Odometry"](
        header=_header(stamp_ns, "odom"),
        child_frame_id="velodyne",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](position=p, orientation=q), covariance=cov
        ),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](
                linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            ),
            covariance=cov,
        ),
    )


def _tf(pose: np.ndarray, stamp_ns: int) -> Any:
    T = _ros_types().types
    odo = _odometry(pose, stamp_ns).pose.pose
    v = T["geometry_msgs/msg/Vector3"](x=odo.position.x, y=odo.position.y, z=odo.position.z)
    moved = T["geometry_msgs/msg/TransformStamped"](
        header=_header(stamp_ns, "map"),
        child_frame_id="velodyne",
        transform=T["geometry_msgs/msg/Transform"](translation=v, rotation=odo.orientation),
    )
    return T["tf2_msgs/msg/TFMessage"](transforms=[moved])


def _write_bag(
    path: Path,
    scans: list[tuple[np.ndarray, np.ndarray]],
    ros1: bool = False,
    odometry: bool = True,
    tf: bool = False,
) -> None:
    """``scans``: (points (N, 4), pose (4, 4)) at 10 Hz, the odometry 10 ms after each cloud."""
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        writer: Any = Writer1(path)
        ser = _ros_types().serialize_ros1
    else:
        from rosbags.rosbag2 import Writer as Writer2

        writer = Writer2(path, version=9)
        ser = _ros_types().serialize_cdr
    with writer:
        clouds = writer.add_connection(
            "/velodyne_points", "sensor_msgs/msg/PointCloud2", typestore=_ros_types()
        )
        odo = (
            writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=_ros_types())
            if odometry
            else None
        )
        tfc = writer.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=_ros_types()) if tf else None
        for k, (points, pose) in enumerate(scans):
            t = ROS_T0 + k * 100_000_000
            writer.write(clouds, t, ser(_cloud(points, t), "sensor_msgs/msg/PointCloud2"))
            if odo is not None:
                writer.write(
                    odo, t + 10_000_000, ser(_odometry(pose, t + 10_000_000), "nav_msgs/msg/Odometry")
                )
            if tfc is not None:  # the transform 5 ms before the cloud
                writer.write(tfc, t - 5_000_000, ser(_tf(pose, t - 5_000_000), "tf2_msgs/msg/TFMessage"))


@pytest.fixture(scope="session")
def write_ros_bag() -> Callable[..., None]:
    """``write_ros_bag(path, [(points (N, 4), pose (4, 4)), ...], ros1=False, odometry=True, tf=False)``:
    a bag of one PointCloud2 topic at 10 Hz from ``ROS_T0``, odometry 10 ms after each cloud and /tf 5 ms
    before it (the pose of frame ``velodyne``)."""
    return _write_bag
