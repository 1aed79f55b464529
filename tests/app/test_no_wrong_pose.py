"""No pose rather than a wrong one: a robot without a pose prior is tracked from its earlier scans only where
its scans say how far apart they were taken (issue 15's first case: real kitti00 frames 0-5, 15, 94, 95, 198,
199 uploaded one after the other without priors, times or frame numbers; frame 199 was posed 58 m off by
"tracking" from frame 95, 104 frames before)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from poleimage.io.kitti import read_poses
from tests.app.conftest import Service, make_service

FRAMES = (0, 1, 2, 3, 4, 5, 15, 94, 95, 198, 199)


def _upload(
    service: Service, real_data: Path, session: str, number: int, **meta: object
) -> dict[str, object]:
    content = (real_data / "kitti00" / "velodyne" / f"{number:06d}.bin").read_bytes()
    res = service.upload(content, {"robot": "r1", "session": session, **meta}, filename=f"{number:06d}.bin")
    assert res.status_code == 201, res.text
    return dict(res.json())


@pytest.fixture
def service(database_url: str, tmp_path: Path) -> Iterator[Service]:
    yield from make_service(database_url, tmp_path, new_pole_observations=2)


@pytest.fixture
def mapped(service: Service, real_data: Path) -> np.ndarray:
    """kitti00 mapped from its 11 frames with their poses (2 sightings make a pole); returns the poses."""
    poses = read_poses(real_data / "kitti00" / "poses.txt")
    for f in FRAMES:
        prior = {"matrix": poses[f].tolist(), "sigma_xy_m": 0.1, "sigma_yaw_deg": 0.5}
        _upload(service, real_data, "map", f, pose_prior=prior)
    res = service.post("/v1/changes/accept", {"kind": "new", "note": "the first map"})
    assert res.status_code == 200, res.text
    return poses


def _errors(
    service: Service, real_data: Path, poses: np.ndarray, session: str, frames: bool
) -> dict[int, tuple[str, float]]:
    out = {}
    for f in FRAMES:
        ans = _upload(service, real_data, session, f, **({"frame": f} if frames else {}))
        pose = ans["pose"]
        assert isinstance(pose, dict)
        if pose["matrix"] is not None:
            est = np.array(pose["matrix"]).reshape(4, 4)
            out[f] = (str(pose["source"]), float(np.hypot(*(est[:2, 3] - poses[f][:2, 3]))))
    return out


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_without_times_or_frames_the_robot_is_never_tracked(
    service: Service, real_data: Path, mapped: np.ndarray
) -> None:
    posed = _errors(service, real_data, mapped, "again", frames=False)
    assert all(source != "tracked" for source, _ in posed.values()), posed
    assert all(err < 1.0 for _, err in posed.values()), posed


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_with_frame_numbers_a_gap_of_a_hundred_frames_is_not_tracked_over(
    service: Service, real_data: Path, mapped: np.ndarray
) -> None:
    posed = _errors(service, real_data, mapped, "again", frames=True)
    assert all(err < 1.0 for _, err in posed.values()), posed
    # 198 comes 103 frames after 95: tracked it could only be from 95; 199 may be tracked from 198
    assert posed.get(198, ("", 0.0))[0] != "tracked", posed
