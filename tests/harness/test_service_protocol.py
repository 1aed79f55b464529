"""The service protocol's own checks, before anything is uploaded."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harness.service import ODOMETRY_SIGMA, Keys, odometry_of, run
from poleimage.errors import PoleImageError
from poleimage.matching import pose_from_xyyaw, yaw_of
from poleimage.scan import validate_pose
from poleimage.sim import SimConfig, simulate


def _tiny(seed: int, sensor: str, out: Path) -> Any:
    cfg = SimConfig.preset("tiny", seed=seed)
    return simulate(cfg.model_copy(update={"sensor": cfg.sensor.model_copy(update={"model": sensor})}), out)


def test_a_map_from_another_town_is_refused_before_anything_is_uploaded(tmp_path: Path) -> None:
    queries = _tiny(3, "VLP-16", tmp_path / "a")
    elsewhere = _tiny(4, "VLP-16", tmp_path / "b")
    # no client is ever called: the check comes first
    nobody = Keys(None, None, None)  # type: ignore[arg-type]
    with pytest.raises(PoleImageError, match=r"^the map's data set is not of the same town: its poles"):
        run(nobody, queries, map_ds=elsewhere)


def test_the_odometry_given_is_the_pose_a_few_centimetres_and_a_tenth_of_a_degree_off() -> None:
    tipped = np.eye(4)
    tipped[:3, :3] = [[1.0, 0.0, 0.0], [0.0, np.cos(0.05), -np.sin(0.05)], [0.0, np.sin(0.05), np.cos(0.05)]]
    pose = pose_from_xyyaw(12.0, -3.0, 1.7, 0.4) @ tipped  # rolled 3 degrees
    rng = np.random.default_rng(0)
    odo = [odometry_of(pose, rng) for _ in range(400)]
    for m in odo:
        validate_pose(m)  # a rigid transform, its height as the pose's, turned about the vertical only
        assert m[2, 3] == pose[2, 3]
        turn = m[:3, :3] @ pose[:3, :3].T
        np.testing.assert_allclose(turn[2], [0.0, 0.0, 1.0], atol=1e-12)
    dxy = np.array([m[:2, 3] - pose[:2, 3] for m in odo])
    dyaw = np.degrees([yaw_of(m) - yaw_of(pose) for m in odo])
    assert np.std(dxy, axis=0) == pytest.approx([ODOMETRY_SIGMA[0]] * 2, rel=0.15)
    assert float(np.std(dyaw)) == pytest.approx(ODOMETRY_SIGMA[1], rel=0.15)
