"""Scans from ROS bags (ROS 1 ``.bag``, ROS 2 folders of ``.db3`` or ``.mcap``), read by the ``rosbags``
package: the clouds of one ``sensor_msgs/PointCloud2`` topic, each stamped by its header, and the sensor's
pose at that time from a ``nav_msgs/Odometry`` topic or from ``/tf`` (a transform whose child is the cloud's
frame), the nearest within ``POSE_TOLERANCE_NS``.

A bag is read twice: once for what it holds (topics, stamps, poses: small), once for the clouds, one at a
time, while they are sent, so a long recording never sits in memory whole.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from poleimage.errors import PoleImageError

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
CLOUD = ("sensor_msgs/msg/PointCloud2", "sensor_msgs/PointCloud2")
ODOMETRY = ("nav_msgs/msg/Odometry", "nav_msgs/Odometry")
TF = ("tf2_msgs/msg/TFMessage", "tf2_msgs/TFMessage")
POSE_TOLERANCE_NS = 50_000_000  # a pose this near a cloud's stamp is its pose (half a 10 Hz sensor's turn)
# PointField datatypes (sensor_msgs/PointField) as numpy types
_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


class BagError(PoleImageError):
    """A bag that cannot be read as scans: no cloud topic, two of them, fields missing, a broken file."""


def is_bag(path: Path) -> bool:
    """A ROS 1 bag file, or a ROS 2 bag folder (its ``metadata.yaml``)."""
    return (path.is_file() and path.suffix == ".bag") or (path.is_dir() and (path / "metadata.yaml").exists())


@dataclass(frozen=True)
class BagScan:
    """One cloud of the bag: its number on its topic (from 0), header stamp (ns) and frame."""

    number: int
    stamp_ns: int
    frame_id: str


@contextmanager
def _reader(path: Path) -> Iterator[Any]:
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except (AnyReaderError, OSError, ValueError) as e:
        raise BagError(f"{path}: not a readable ROS bag ({e})") from e
    try:
        yield reader
    except AnyReaderError as e:  # a message cut short, deep in the file
        raise BagError(f"{path}: {e}") from e
    finally:
        reader.close()


def _cloud_topic(reader: Any, path: Path, topic: str | None) -> list[Any]:
    clouds = sorted({c.topic for c in reader.connections if c.msgtype in CLOUD})
    if topic is not None:
        if topic not in clouds:
            raise BagError(
                f"{path}: no PointCloud2 topic {topic!r} (its clouds: {', '.join(clouds) or 'none'})"
            )
        clouds = [topic]
    if len(clouds) != 1:
        raise BagError(
            f"{path}: {'no' if not clouds else len(clouds)} PointCloud2 topics"
            + (f" ({', '.join(clouds)}): choose one with --topic" if clouds else "")
        )
    return [c for c in reader.connections if c.topic == clouds[0]]


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _matrix(t: Any, q: Any) -> F64:
    """A 4x4 pose from a translation (x, y, z) and a unit quaternion (x, y, z, w)."""
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    n = np.sqrt(x * x + y * y + z * z + w * w)
    if not np.isfinite(n) or n < 1e-9:
        raise BagError("a pose with a zero or broken quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    out = np.eye(4)
    out[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    out[:3, 3] = [float(t.x), float(t.y), float(t.z)]
    return out


def cloud_points(msg: Any) -> F32:
    """A PointCloud2 message as (N, 4) float32 x, y, z, intensity (0 without that field); points with a
    non-finite coordinate (no return) left out."""
    fields = {f.name: f for f in msg.fields}
    if not {"x", "y", "z"} <= set(fields):
        raise BagError(f"a cloud without x, y, z fields (it has {', '.join(fields) or 'none'})")
    order = ">" if msg.is_bigendian else "<"
    names = [n for n in ("x", "y", "z", "intensity") if n in fields]
    dtype = np.dtype(
        {
            "names": names,
            "formats": [order + _FIELD_TYPES[fields[n].datatype] for n in names],
            "offsets": [fields[n].offset for n in names],
            "itemsize": msg.point_step,
        }
    )
    count = int(msg.width) * int(msg.height)
    data = np.asarray(msg.data, np.uint8).tobytes()
    if count * msg.point_step > len(data):
        raise BagError(f"a cloud of {count} points of {msg.point_step} bytes holds only {len(data)} bytes")
    rec = np.frombuffer(data, dtype=dtype, count=count)
    out = np.zeros((count, 4), np.float32)
    for k, n in enumerate(names):
        out[:, k] = rec[n]
    return out[np.isfinite(out[:, :3]).all(axis=1)]


class Bag:
    """What a bag holds as scans: ``scans`` (stamps and frames of the cloud topic's messages) and ``pose``
    (the sensor's pose at a stamp, where the bag has one)."""

    def __init__(self, path: str | Path, topic: str | None = None, pose_topic: str | None = None) -> None:
        self.path = Path(path)
        with _reader(self.path) as reader:
            cons = _cloud_topic(reader, self.path, topic)
            self.topic = cons[0].topic
            self.scans = [
                BagScan(k, _stamp_ns(m.header), str(m.header.frame_id))
                for k, m in enumerate(
                    reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(cons)
                )
            ]
            self._poses = self._read_poses(reader, pose_topic)
        self._stamps = [stamp for stamp, _ in self._poses]

    def _read_poses(self, reader: Any, pose_topic: str | None) -> list[tuple[int, F64]]:
        frames = {s.frame_id for s in self.scans}
        odo = [c for c in reader.connections if c.msgtype in ODOMETRY]
        if pose_topic is not None:
            odo = [c for c in reader.connections if c.topic == pose_topic]
            if not odo:
                raise BagError(f"{self.path}: no topic {pose_topic!r}")
        poses: list[tuple[int, F64]] = []
        if odo:
            for c, _, raw in reader.messages(odo):
                m = reader.deserialize(raw, c.msgtype)
                poses.append((_stamp_ns(m.header), _matrix(m.pose.pose.position, m.pose.pose.orientation)))
        elif tf := [c for c in reader.connections if c.msgtype in TF]:  # (no connections: all messages)
            for c, _, raw in reader.messages(tf):
                for t in reader.deserialize(raw, c.msgtype).transforms:
                    if str(t.child_frame_id) in frames:
                        tr = t.transform
                        poses.append((_stamp_ns(t.header), _matrix(tr.translation, tr.rotation)))
        poses.sort(key=lambda p: p[0])
        return poses

    @property
    def has_poses(self) -> bool:
        return bool(self._poses)

    def pose(self, stamp_ns: int) -> F64 | None:
        """The pose nearest ``stamp_ns`` within ``POSE_TOLERANCE_NS``, or None."""
        if not self._poses:
            return None
        stamps = self._stamps
        k = bisect.bisect_left(stamps, stamp_ns)
        near = [j for j in (k - 1, k) if 0 <= j < len(stamps)]
        j = min(near, key=lambda j: abs(stamps[j] - stamp_ns))
        return self._poses[j][1] if abs(stamps[j] - stamp_ns) <= POSE_TOLERANCE_NS else None

    def clouds(self, numbers: set[int] | None = None) -> Iterator[tuple[int, F32]]:
        """The clouds (number, points (N, 4)) in their order, those of ``numbers`` only when given, read one
        at a time."""
        with _reader(self.path) as reader:
            cons = _cloud_topic(reader, self.path, self.topic)
            for k, (c, _, raw) in enumerate(reader.messages(cons)):
                if numbers is None or k in numbers:
                    yield k, cloud_points(reader.deserialize(raw, c.msgtype))
