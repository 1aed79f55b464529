"""Poles from a short window of scans. A sparse sensor puts few returns on a pole in one scan (a VLP-16's
lasers are 2 degrees apart: a pole 20 m away meets one every 0.7 m of its height); the robot's last few
scans, moved into the frame of the newest by their poses (odometry or pose priors), put more on it, from
several places, the way Polex builds its maps from accumulated scans. The tests of what the rays saw
(through a slit, along a wall, over a gap) read the newest scan's range image alone: the window's points
come from several viewpoints, and the newest is where the poles are reported.

Poses good enough to stack scans (a few centimetres between them) are odometry's, not a service's pose
priors' (a metre): ``ScanWindow`` refines them scan to scan by point-to-plane ICP (Open3D), and starts
again at a scan that does not register."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from poleimage.detection.poles import DetectionConfig, Pole, detect_poles
from poleimage.errors import PoleImageError

logger = logging.getLogger(__name__)
F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]


class RegistrationConfig(BaseModel):
    """Scan-to-scan ICP (metres). On the VLP-16's town of seed 107, scans 4 m apart given poses 0.2-1.2 m
    and up to 4 degrees off came out within 0.034 m and 0.04 degrees (README, "Windows of scans")."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    voxel_m: float = Field(0.5, gt=0.0, description="both scans thinned to one point per voxel")
    max_correspondence_m: float = Field(1.0, gt=0.0, description="point pairs further apart are ignored")
    normal_radius_m: float = Field(1.5, gt=0.0, description="the target's normals from neighbours within")
    normal_neighbours: int = Field(10, ge=3, description="... and at most this many")
    iterations: int = Field(30, ge=1)
    min_fitness: float = Field(
        0.5,
        ge=0.0,
        le=1.0,
        description="share of the thinned points paired at the end, below which it failed",
    )


class WindowError(PoleImageError):
    """A window of scans that cannot be put together (no scans, poses missing or of the wrong shape)."""


def _checked_pose(pose: npt.ArrayLike, what: str) -> F64:
    out: F64 = np.asarray(pose, np.float64)
    if out.shape != (4, 4) or not np.isfinite(out).all():
        raise WindowError(f"{what} is not a finite 4x4 matrix: shape {out.shape}")
    return out


def window_points(scans: Sequence[F32], poses: Sequence[F64], within_m: float | None = None) -> F32:
    """The points of a window of scans in the sensor frame of its last scan.

    scans: K arrays (N_k, 4) float32, x, y, z in metres in each scan's sensor frame, then intensity;
    poses: K (4, 4) sensor-to-world poses, one per scan; within_m: the earlier scans' points farther than
    this along x or y from the last scan's sensor are left out (None: none). Returns (sum N_k, 4) float32,
    the last scan's points first (all, as they were), then the earlier ones', newest first."""
    if not scans or len(scans) != len(poses):
        raise WindowError(f"a window needs one pose per scan: {len(scans)} scans, {len(poses)} poses")
    checked = [_checked_pose(pose, f"pose {k} of the window") for k, pose in enumerate(poses)]
    to_last = np.linalg.inv(checked[-1])
    out = [np.asarray(scans[-1], np.float32)]
    for pts, pose in zip(scans[-2::-1], checked[-2::-1], strict=True):
        rel = to_last @ pose  # (4, 4): that scan's frame into the last one's
        moved = np.empty((len(pts), 4), np.float32)
        moved[:, :3] = pts[:, :3].astype(np.float64) @ rel[:3, :3].T + rel[:3, 3]
        moved[:, 3] = pts[:, 3]
        if within_m is not None:
            moved = moved[(np.abs(moved[:, 0]) <= within_m) & (np.abs(moved[:, 1]) <= within_m)]
        out.append(moved)
    return np.concatenate(out)


@dataclass(frozen=True)
class Window:
    """The scans before one, to find its poles in them too (``window_points``): ``scans`` (N_k, 4) float32,
    each in its own sensor frame, oldest first; ``poses`` (4, 4) sensor-to-odometry, one per scan and the
    last for the scan itself (any frame fixed over them: only the motion between them is read); ``drawn``:
    where known, (N_k,) bool for each scan, the returns Pole-Images are drawn from (its static ones: the
    pipeline then draws the scan's Pole-Images from the window's, denser for a sparse sensor)."""

    scans: tuple[F32, ...]
    poses: tuple[F64, ...]
    drawn: tuple[npt.NDArray[np.bool_], ...] | None = None

    def __post_init__(self) -> None:
        if len(self.poses) != len(self.scans) + 1:
            raise WindowError(
                f"a window of {len(self.scans)} earlier scans needs {len(self.scans) + 1} poses (the last "
                f"for the scan itself), not {len(self.poses)}"
            )
        if self.drawn is not None and [m.shape for m in self.drawn] != [(len(p),) for p in self.scans]:
            shapes = [m.shape for m in self.drawn]
            raise WindowError(
                f"a window's drawn returns must be one (N_k,) mask per scan, got {shapes} for scans of "
                f"{[len(p) for p in self.scans]} returns"
            )

    def last(self, k: int) -> Window:
        """The window of its last ``k`` earlier scans (1 <= k <= its scans)."""
        if not 1 <= k <= len(self.scans):
            raise WindowError(f"a window of {len(self.scans)} earlier scans has no last {k}")
        i = len(self.scans) - k
        drawn = None if self.drawn is None else self.drawn[i:]
        return Window(self.scans[i:], self.poses[i:], drawn)

    def drawn_with(self, points: F32, drawn: npt.NDArray[np.bool_], within_m: float | None = None) -> F32:
        """``window_points`` of the returns Pole-Images are drawn from: the earlier scans' (``self.drawn``)
        and the scan's own (``drawn``, of ``points``), in the scan's frame; WindowError where the window does
        not know its scans' drawn returns."""
        if self.drawn is None:
            raise WindowError(
                "this window does not know which of its scans' returns Pole-Images are drawn from"
            )
        scans = tuple(p[m] for p, m in zip(self.scans, self.drawn, strict=True))
        return Window(scans, self.poses).points_with(points[drawn], within_m)

    def points_with(self, points: F32, within_m: float | None = None) -> F32:
        """``window_points`` of the earlier scans and ``points`` (the scan itself, last): its points first."""
        return window_points([*self.scans, points], list(self.poses), within_m)


def all_drawn(masks: Sequence[npt.NDArray[np.bool_] | None]) -> tuple[npt.NDArray[np.bool_], ...] | None:
    """A window's ``drawn``: the returns to draw from of each of its scans, where every one is known
    (None otherwise: the window then draws from its own scan alone)."""
    known = [m for m in masks if m is not None]
    return tuple(known) if len(known) == len(masks) else None


def detect_in_window(
    scans: Sequence[F32],
    poses: Sequence[F64],
    config: DetectionConfig | None = None,
    within_m: float | None = None,
    sensor: str | None = None,
) -> list[Pole]:
    """The poles of the last scan of a window, found in the points of all of them (``window_points``),
    in the last scan's sensor frame, best score first; ``config``, ``within_m`` and ``sensor`` as
    ``detect_poles`` takes them."""
    merged = window_points(scans, poses)
    return detect_poles(merged, config, within_m=within_m, sensor=sensor, view_points=scans[-1])


def register_to(source: F32, target: F32, guess: F64, config: RegistrationConfig | None = None) -> F64 | None:
    """The transform (4, 4) that takes ``source``'s sensor frame into ``target``'s, refined from ``guess``
    by point-to-plane ICP; None where it did not converge onto enough of the scan (``min_fitness``).
    source, target: (N, 4) float32 scans, metres."""
    import open3d as o3d  # the adapter's own dependency

    cfg = config or RegistrationConfig()
    reg = o3d.pipelines.registration

    def cloud(pts: F32) -> o3d.geometry.PointCloud:
        xyz = o3d.utility.Vector3dVector(np.asarray(pts[:, :3], np.float64))
        return o3d.geometry.PointCloud(xyz).voxel_down_sample(cfg.voxel_m)

    src, dst = cloud(source), cloud(target)
    dst.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(cfg.normal_radius_m, cfg.normal_neighbours))
    found = reg.registration_icp(
        src,
        dst,
        cfg.max_correspondence_m,
        np.asarray(guess, np.float64),
        reg.TransformationEstimationPointToPlane(),
        reg.ICPConvergenceCriteria(max_iteration=cfg.iterations),
    )
    if found.fitness < cfg.min_fitness:
        logger.info("a scan of the window did not register: fitness %.2f", found.fitness)
        return None
    out: F64 = np.asarray(found.transformation, np.float64)
    return out


class ScanWindow:
    """A robot's last ``size`` scans as they come, for ``detect_in_window``: each new scan, given with its
    pose (4, 4) sensor-to-world, is registered once against the one before it (``register_to``, from the
    two poses given, where ``register``), and the window's poses are chained back from the newest. A scan
    that does not register starts the window again."""

    def __init__(self, size: int, register: bool = True, config: RegistrationConfig | None = None) -> None:
        if size < 1:
            raise WindowError(f"a window holds at least one scan, not {size}")
        self.size = size
        self.register = register
        self.config = config
        self._scans: list[F32] = []
        self._given: list[F64] = []  # the poses as given
        self._steps: list[F64] = []  # _steps[k]: scan k's frame into scan k + 1's, as registered

    def __len__(self) -> int:
        return len(self._scans)

    def push(self, points: F32, pose: F64) -> tuple[list[F32], list[F64]]:
        """Add the newest scan (N, 4); returns the window's scans, oldest first, and their poses, the
        newest's as given, the earlier ones' chained from it through the registered steps."""
        pose = _checked_pose(pose, "a scan's pose")
        step = None
        if self._scans and self.size > 1:
            guess = np.linalg.inv(pose) @ self._given[-1]
            step = register_to(self._scans[-1], points, guess, self.config) if self.register else guess
        if step is None:  # the first scan, a window of one, or a scan that did not register
            self._scans, self._given, self._steps = [], [], []
        else:
            self._steps.append(step)
        self._scans.append(points)
        self._given.append(pose)
        if len(self._scans) > self.size:
            del self._scans[0], self._given[0], self._steps[0]
        poses = [pose]
        for step in reversed(self._steps):
            poses.append(poses[-1] @ step)
        return list(self._scans), poses[::-1]
