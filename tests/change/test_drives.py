"""Two drives compared without a service (``poleimage.change.drives``): a pole tilted between them is
proposed as the service proposes it, and the same drive again proposes nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from poleimage.change.drives import compare_scans, map_drive
from poleimage.change.lean import lean_deg
from poleimage.descriptor.encoder import Encoder
from poleimage.pipeline import ScanPipeline
from poleimage.sim import Dataset
from tests.conftest import Drive


@pytest.mark.slow
def test_a_pole_tilted_between_two_drives_is_proposed_and_an_upright_one_is_not(
    small_dataset: Dataset,
    small_drive: Drive,
) -> None:
    s = small_dataset.sessions[0]
    pipeline = ScanPipeline(Encoder.load(None))
    reference = [(s.scan(i).points, s.poses[i]) for i in range(small_drive.map_scans)]
    mapped = map_drive(iter(reference), pipeline)
    sensor = s.poses[0][:2, 3]
    leaning = [m for m in mapped if m.lean is not None]
    pole = min(leaning, key=lambda m: math.hypot(m.x - sensor[0], m.y - sensor[1]))
    assert lean_deg(pole.lean or (0.0, 0.0)) < 2.0

    upright = compare_scans(iter(reference), iter(reference[: len(small_drive.tilt_pass)]), pipeline)
    assert [c.to_json()["kind"] for c in upright.changes if c.tilt is not None] == []

    sheared = [
        (
            np.frombuffer(
                small_drive.sheared(i, (pole.x, pole.y, pole.z), small_drive.tilt_deg), np.float32
            ).reshape(-1, 4),
            s.poses[i],
        )
        for i in small_drive.tilt_pass
    ]
    res = compare_scans(iter(reference), iter(sheared), pipeline)
    (tilt,) = [c.to_json() for c in res.changes if c.tilt is not None]
    assert tilt["kind"] == "tilted" and tilt["region"] is None and tilt["threshold"] == 4.0
    assert math.hypot(tilt["pole"]["x"] - pole.x, tilt["pole"]["y"] - pole.y) < 1e-9
    assert 5.0 < tilt["score"] < small_drive.tilt_deg + 1.5 and tilt["scans"] == 5
    assert tilt["tilt"]["reference_deg"] < 2.0 and tilt["tilt"]["pass_deg"] > 5.0
    az = tilt["tilt"]["azimuth_deg"]
    assert min(az, 360.0 - az) < 15.0  # toward +x, as sheared
