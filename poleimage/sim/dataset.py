"""Writing a simulated data set in KITTI layout, and reading it (or a real KITTI-layout folder) back.

Layout of a data set folder::

    dataset.json                 format version, config, sensor, sessions, city summary
    changes.json                 the real static changes (kind, pole, session, position, volume)
    session_XX/poses.txt         LiDAR pose per scan, 3x4 row-major, world frame (shared by all sessions)
    session_XX/velodyne/NNNNNN.bin   float32 x, y, z, intensity, sensor frame
    session_XX/labels/NNNNNN.label   SemanticKITTI classes; instance = object id (= pole id on poles)
    session_XX/poles.json        the poles standing that day: id, kind, model, x, y, z, radius, height
    session_XX/poles_gt.csv      x,y of those poles, as in the real samples
    session_XX/visibility.json   per scan: the poles with points on their shaft, point count, range
    session_XX/objects.json      every other object standing (static) or passing (nuisance) that day
"""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from poleimage.errors import DatasetError, SimulationError
from poleimage.io.kitti import (
    read_kitti_bin,
    read_labels,
    read_poses,
    write_kitti_bin,
    write_labels,
    write_poses,
)
from poleimage.scan import Scan, transform_points
from poleimage.sensors import profile
from poleimage.sim import objects as ob
from poleimage.sim.city import NUISANCE_UID0, City, build_city
from poleimage.sim.config import SimConfig
from poleimage.sim.sensor import Lidar, sensor_values
from poleimage.sim.sessions import Change, SessionWorld, build_sessions

logger = logging.getLogger(__name__)

FORMAT = "poleimage-sim"
FORMAT_VERSION = 1
Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class GTPole:
    """A ground-truth pole: axis at (x, y), base at height z, world frame, metres."""

    id: int
    kind: str
    model: str
    x: float
    y: float
    z: float
    radius: float
    height: float


@dataclass(frozen=True)
class Visible:
    """A pole seen in a scan: ``points`` returns on its shaft, at ``range_m`` from the sensor (horizontal)."""

    pole_id: int
    points: int
    range_m: float


@dataclass
class SessionData:
    """One session folder: poses, scans and (for simulated data) ground truth."""

    name: str
    root: Path
    poses: npt.NDArray[np.float64]
    frames: list[int]
    poles: list[GTPole] = field(default_factory=list)
    visibility: list[list[Visible]] = field(default_factory=list)
    season: str | None = None
    sensor: str | None = None

    def __len__(self) -> int:
        return len(self.frames)

    def scan_path(self, i: int) -> Path:
        return self.root / "velodyne" / f"{self.frames[i]:06d}.bin"

    def scan(self, i: int) -> Scan:
        """The i-th scan of the session, with its pose."""
        return Scan(read_kitti_bin(self.scan_path(i)), pose=self.poses[i], sensor=self.sensor)

    def labels(self, i: int) -> tuple[npt.NDArray[np.uint16], npt.NDArray[np.uint16]]:
        """(semantic class, instance id) per point of scan i; raises DatasetError without labels."""
        path = self.root / "labels" / f"{self.frames[i]:06d}.label"
        if not path.exists():
            raise DatasetError(f"{path}: no labels in this session")
        return read_labels(path)

    def pole(self, pole_id: int) -> GTPole:
        for p in self.poles:
            if p.id == pole_id:
                return p
        raise KeyError(pole_id)


@dataclass
class Dataset:
    """A data set folder: simulated (with full ground truth) or real KITTI layout (poses, optional poles)."""

    root: Path
    sessions: list[SessionData]
    changes: list[Change] = field(default_factory=list)
    config: SimConfig | None = None
    meta: dict[str, object] = field(default_factory=dict)

    @property
    def simulated(self) -> bool:
        return self.config is not None


# ---------------------------------------------------------------------------------------------------------
# Writing.


def _r(v: float, nd: int = 4) -> float:
    return round(float(v), nd)


def _pole_json(o: ob.SimObject) -> dict[str, object]:
    assert o.pole is not None
    return {
        "id": o.uid,
        "kind": o.pole.kind,
        "model": o.pole.model,
        "x": _r(o.x),
        "y": _r(o.y),
        "z": _r(o.z),
        "radius": _r(o.pole.radius),
        "height": _r(o.pole.height),
    }


def _object_json(o: ob.SimObject, nuisance: bool) -> dict[str, object]:
    return {
        "id": o.uid,
        "kind": o.kind,
        "x": _r(o.x, 3),
        "y": _r(o.y, 3),
        "z": _r(o.z, 3),
        "footprint": _r(o.footprint, 2),
        "nuisance": nuisance,
        "attached_to": o.attached_to,
    }


def _dump(path: Path, obj: object) -> None:
    path.write_text(json.dumps(obj, indent=1) + "\n")


def _city_json(city: City) -> dict[str, object]:
    return {
        "extent": [_r(v, 2) for v in city.extent],
        "road_length_m": _r(city.road_length_m, 1),
        "streets": [
            {
                "axis": s.axis,
                "coord": _r(s.coord, 3),
                "half_width": _r(s.half_width, 3),
                "sidewalk_width": s.sidewalk_width,
                "lanes_per_direction": s.lanes_per_direction,
                "lane_width": _r(s.lane_width, 3),
                "parking_width": _r(s.parking_width, 3),
                "style": s.style,
            }
            for s in city.streets
        ],
        "buildings": [[_r(v, 2) for v in b] for b in city.buildings],
    }


def simulate(
    config: SimConfig, out: str | Path, progress: Progress | None = None, overwrite: bool = False
) -> Dataset:
    """Generate a whole data set into ``out`` and return it, loaded back.

    The same config (seed included) gives the same bytes. ``out`` must be empty or missing unless
    ``overwrite`` is set. ``progress(done, total)`` is called after every scan.
    """
    root = Path(out)
    if root.exists() and not root.is_dir():
        raise SimulationError(f"{root} is a file, not a folder")
    if root.exists() and any(root.iterdir()):
        if not overwrite:
            raise SimulationError(
                f"{root} is not empty (overwrite, --overwrite on the command line, replaces a data set)"
            )
        if not (root / "dataset.json").exists():
            raise SimulationError(f"{root} is not empty and holds no data set: refusing to delete it")
        shutil.rmtree(root)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SimulationError(f"cannot create {root}: {exc.strerror}") from exc
    city = build_city(config.city, np.random.default_rng([config.seed, 1]))
    sessions, changes = build_sessions(city, config)
    ground = ground_object(city)
    total = sum(len(s.poses) for s in sessions)
    done = 0
    pattern = profile(config.sensor.model)
    for sw in sessions:
        _write_session(root, sw, ground, config, done, total, progress)
        done += len(sw.poses)
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "frame": "world frame of the city, metres, z up; every session's poses share it",
        "config": config.model_dump(mode="json"),
        "sensor": {
            "model": pattern.name,
            "elevations_deg": [_r(e, 3) for e in pattern.elevations_deg],
            "azimuth_steps": pattern.columns,
            "max_range_m": sensor_values(config.sensor)[2],
            "mount_height_m": config.sensor.mount_height_m,
        },
        "sessions": [
            {"name": _session_name(s.index), "index": s.index, "season": s.season, "scans": len(s.poses)}
            for s in sessions
        ],
        "city": _city_json(city),
    }
    _dump(root / "dataset.json", meta)
    _dump(root / "changes.json", {"changes": [c.to_json() for c in changes]})
    logger.info(
        "wrote %d scans in %d sessions with %d changes to %s", total, len(sessions), len(changes), root
    )
    return load_dataset(root)


def _shaft_hits(
    pts: npt.NDArray[np.float32],
    sem: npt.NDArray[np.uint16],
    inst: npt.NDArray[np.uint16],
    pose: npt.NDArray[np.float64],
    poles: dict[int, ob.SimObject],
) -> list[tuple[int, int]]:
    """(pole id, points) for every pole with returns on its shaft: labelled as the pole, within 10 cm of its
    radius from the axis and between its base and top (arms, lamps, plates and branches do not count)."""
    cand = np.isin(sem, ob.SHAFT_LABELS) & (inst > 0) & (inst < NUISANCE_UID0)
    idx = np.flatnonzero(cand)
    world = transform_points(pose, pts[idx, :3])
    out = []
    for pid in np.unique(inst[idx]).tolist():
        p = poles.get(pid)
        if p is None or p.pole is None:
            continue
        m = inst[idx] == pid
        w = world[m]
        d = np.hypot(w[:, 0] - p.x, w[:, 1] - p.y)
        on = (d < p.pole.radius + 0.1) & (w[:, 2] > p.z - 0.1) & (w[:, 2] < p.z + p.pole.height + 0.1)
        if on.any():
            out.append((pid, int(on.sum())))
    return out


def ground_object(city: City) -> ob.SimObject:
    """The ground of ``city`` as an object (instance id 0), to pass to ``SessionWorld.scene``."""
    return ob.SimObject(uid=0, kind="ground", x=0.0, y=0.0, z=0.0, footprint=0.0, mesh=city.ground)


def _session_name(index: int) -> str:
    return f"session_{index:02d}"


def _write_session(
    root: Path,
    sw: SessionWorld,
    ground: ob.SimObject,
    config: SimConfig,
    done: int,
    total: int,
    progress: Progress | None,
) -> None:
    sdir = root / _session_name(sw.index)
    (sdir / "velodyne").mkdir(parents=True)
    (sdir / "labels").mkdir()
    noise, drop, _ = sensor_values(config.sensor)
    sensor_cfg = config.sensor.model_copy(
        update={"range_noise_m": noise * sw.noise_scale, "dropout": min(0.9, drop * sw.dropout_scale)}
    )
    lidar = Lidar(sensor_cfg, sw.scene(ground))
    poles = {o.uid: o for o in sw.poles()}
    visibility = []
    for k, pose in enumerate(sw.poses):
        pts, sem, inst = lidar.scan(pose, np.random.default_rng([config.seed, 6, sw.index, k]))
        write_kitti_bin(sdir / "velodyne" / f"{k:06d}.bin", pts)
        write_labels(sdir / "labels" / f"{k:06d}.label", sem, inst)
        seen = []
        for pid, n in _shaft_hits(pts, sem, inst, pose, poles):
            p = poles[pid]
            rng_m = float(np.hypot(p.x - pose[0, 3], p.y - pose[1, 3]))
            seen.append({"id": pid, "points": n, "range_m": _r(rng_m, 2)})
        visibility.append({"scan": k, "poles": seen})
        if progress is not None:
            progress(done + k + 1, total)
    write_poses(sdir / "poses.txt", sw.poses)
    pole_rows = [_pole_json(o) for o in sorted(poles.values(), key=lambda o: o.uid)]
    _dump(sdir / "poles.json", {"poles": pole_rows})
    (sdir / "poles_gt.csv").write_text("x,y\n" + "".join(f"{p['x']:.3f},{p['y']:.3f}\n" for p in pole_rows))
    _dump(sdir / "visibility.json", {"scans": visibility})
    objs = [_object_json(o, False) for o in sw.static if o.pole is None and o.kind != "building"]
    objs += [_object_json(o, True) for o in sw.nuisance]
    _dump(sdir / "objects.json", {"season": sw.season, "objects": objs})


# ---------------------------------------------------------------------------------------------------------
# Reading.


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read ({exc})") from exc
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: expected a JSON object")
    return data


def _frames(root: Path) -> list[int]:
    vel = root / "velodyne"
    if not vel.is_dir():
        raise DatasetError(f"{root}: no velodyne/ folder")
    frames = sorted(int(p.stem) for p in vel.glob("*.bin") if p.stem.isdigit())
    if not frames:
        raise DatasetError(f"{vel}: no NNNNNN.bin scans")
    return frames


def _load_session(root: Path, sensor: str | None) -> SessionData:
    frames = _frames(root)
    all_poses = read_poses(root / "poses.txt") if (root / "poses.txt").exists() else None
    if all_poses is None:
        raise DatasetError(f"{root}: no poses.txt")
    if max(frames) >= len(all_poses):
        raise DatasetError(f"{root}: poses.txt has {len(all_poses)} lines but scan {max(frames)} exists")
    sd = SessionData(name=root.name, root=root, poses=all_poses[frames], frames=frames, sensor=sensor)
    if (root / "poles.json").exists():
        rows = _read_json(root / "poles.json")["poles"]
        sd.poles = [GTPole(**r) for r in rows]
    elif (root / "poles_gt.csv").exists():
        xy = np.loadtxt(root / "poles_gt.csv", delimiter=",", skiprows=1, ndmin=2)
        sd.poles = [
            GTPole(i, "pole", "unknown", float(x), float(y), float("nan"), float("nan"), float("nan"))
            for i, (x, y) in enumerate(xy)
        ]
    if (root / "visibility.json").exists():
        scans = _read_json(root / "visibility.json")["scans"]
        sd.visibility = [[Visible(v["id"], v["points"], v["range_m"]) for v in s["poles"]] for s in scans]
    if (root / "objects.json").exists():
        sd.season = str(_read_json(root / "objects.json").get("season"))
    return sd


def load_dataset(path: str | Path) -> Dataset:
    """Read a data-set folder back; see ``_load``. Malformed ground truth raises DatasetError."""
    try:
        return _load(Path(path))
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, DatasetError):
            raise
        raise DatasetError(f"{path}: malformed data set ({type(exc).__name__}: {exc})") from exc


def _load(root: Path) -> Dataset:
    """Read a data-set folder back.

    A simulated one (``dataset.json`` at its root) comes with its config, every session and the change
    list. A real KITTI-layout folder is accepted too: either one sequence (``velodyne/`` and ``poses.txt``
    at the root, optional ``poles_gt.csv``) or several of them in sub-folders.
    """
    if not root.is_dir():
        raise DatasetError(f"{root}: no such folder")
    meta_path = root / "dataset.json"
    if meta_path.exists():
        meta = _read_json(meta_path)
        if meta.get("format") != FORMAT:
            raise DatasetError(f"{meta_path}: not a {FORMAT} data set")
        if meta.get("format_version") != FORMAT_VERSION:
            raise DatasetError(
                f"{meta_path}: format version {meta.get('format_version')}, expected {FORMAT_VERSION}"
            )
        config = SimConfig.model_validate(meta["config"])
        sessions = [_load_session(root / str(s["name"]), config.sensor.model) for s in meta["sessions"]]
        raw_changes = _read_json(root / "changes.json")["changes"]
        changes = [_change(c) for c in raw_changes]
        return Dataset(root=root, sessions=sessions, changes=changes, config=config, meta=meta)
    if (root / "velodyne").is_dir():
        return Dataset(root=root, sessions=[_load_session(root, None)])
    subs = sorted(p for p in root.iterdir() if (p / "velodyne").is_dir())
    if not subs:
        raise DatasetError(f"{root}: neither a simulated data set nor KITTI-layout sequence folders")
    return Dataset(root=root, sessions=[_load_session(p, None) for p in subs])


def _change(d: dict[str, Any]) -> Change:
    fields = dict(d)
    fields["position"] = tuple(fields["position"])
    if fields.get("from_position") is not None:
        fields["from_position"] = tuple(fields["from_position"])
    fields["poles_within_3m"] = tuple(fields["poles_within_3m"])
    return Change(**fields)
