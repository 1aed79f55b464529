"""Shared fixtures: simulated data sets generated once per test run, and the real samples when present."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from poleimage.sim import Dataset, SimConfig, simulate

if TYPE_CHECKING:
    from poleimage.training.tracking import Observations

REAL_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    """The 'small' preset (2x2 blocks, 3 sessions of 65 scans, 12 changes), seed 1."""
    return simulate(SimConfig.preset("small", seed=1), tmp_path_factory.mktemp("small"))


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
