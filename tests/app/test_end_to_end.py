"""The service end to end over HTTP on the small simulated town: map drive -> first map version ->
calibration -> a session with pose priors -> a session without. Floors a little under what was measured."""

from __future__ import annotations

import pytest

from poleimage.client import Client
from poleimage.evaluation.service import Keys, run
from poleimage.sim import Dataset
from tests.app.conftest import Service


@pytest.mark.slow
@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_map_drive_then_two_sessions_identify_poles(service: Service, small_dataset: Dataset) -> None:
    keys = Keys(*(Client.over(service.client, k) for k in (service.robot, service.operator, service.admin)))
    scores = run(keys, small_dataset)
    assert scores["map_version"] == 1
    assert scores["map_poles_true"] >= 0.9 * scores["map_poles"]
    with_prior, without = scores["session_1"], scores["session_2"]
    assert with_prior["scans_posed"] == with_prior["scans"]
    assert with_prior["identification_rate"] >= 0.9 and with_prior["identification_precision"] >= 0.97
    # measured 0.780 at precision 0.993 since the simulator has narrow streets (a fifth of the side
    # streets; this town has two of six); the previous encoder and segmenter read this town exactly the
    # same (0.780, 0.993), so the town, not the models, lost it. 0.82 on the town before, 0.85 and more
    # before people stood by the poles (commit b415006). A regression to win back, not a target met.
    assert without["identification_rate"] >= 0.76 and without["identification_precision"] >= 0.97
    assert without["pose_error_median_m"] <= 0.3 and without["yaw_error_median_deg"] <= 2.0
    assert scores["calibration"]["observations"] >= 50  # the least a calibration takes
    versions = keys.robot.get("/v1/map/versions")
    assert [v["number"] for v in versions] == [1]
