"""The service protocol's own checks, before anything is uploaded."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from harness.service import Keys, run
from poleimage.errors import PoleImageError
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
