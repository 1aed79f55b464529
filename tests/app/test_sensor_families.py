"""One small town per sensor family (16, 32 and 128 lasers; the 64 lasers' HDL-64E is test_end_to_end.py's
town) through the service over HTTP, the uploads naming no sensor: each scan read as the sensor it came
from, a map made from the map drive, poles identified with a prior and without. The town: the small preset
of seed 107 with a scan every 8 m (32 a session), simulated once per family; the VLP-16's uploaded a second
time with the robot's odometry."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from harness.service import Keys, run
from poleimage.client import Client
from poleimage.sim import Dataset, SimConfig, simulate
from tests.app.conftest import make_service

FAMILIES = {"16": "VLP-16", "32": "HDL-32E", "128": "OS1-128"}
# each family's town, its uploads giving no odometry; the VLP-16's also with its odometry (its poles then
# found in windows of scans)
RUNS = [*FAMILIES.values(), "VLP-16 with odometry"]


def _town(sensor: str) -> SimConfig:
    cfg = SimConfig.preset("small", seed=107)
    return cfg.model_copy(
        update={
            "sessions": cfg.sessions.model_copy(update={"scan_spacing_m": 8.0}),
            "sensor": cfg.sensor.model_copy(update={"model": sensor}),
        }
    )


_TOWNS: dict[str, Dataset] = {}


@pytest.fixture(scope="module")
def family_run(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[str, dict[str, Any], list[dict[str, Any]]]]:
    """(sensor, the protocol's scores, every later session's scan as the service answers it)."""
    name: str = request.param
    sensor = name.split(" ")[0]
    odometry = name.endswith("with odometry")
    tmp = tmp_path_factory.mktemp(f"family-{sensor}")
    if sensor not in _TOWNS:  # the VLP-16's town serves both of its runs
        _TOWNS[sensor] = simulate(_town(sensor), tmp / "town")
    ds = _TOWNS[sensor]
    for service in make_service(f"sqlite:///{tmp / 'service.db'}", tmp):
        keys = Keys(
            *(Client.over(service.client, k) for k in (service.robot, service.operator, service.admin))
        )
        # too few passes to calibrate: judged by the threshold before a calibration
        scores = run(keys, ds, calibrate=False, odometry=odometry)
        answers = [
            keys.robot.get(f"/v1/scans/{row['id']}")
            for s in ("session_01", "session_02")
            for row in keys.robot.get("/v1/scans", session=s, limit=1000)["data"]
        ]
        assert (scores["windowed_scans"] > 0) == odometry
        yield name, scores, answers


@pytest.mark.slow
@pytest.mark.parametrize("family_run", RUNS, indirect=True)
def test_each_scan_is_read_as_its_sensor_and_identified_with_a_prior(
    family_run: tuple[str, dict[str, Any], list[dict[str, Any]]],
) -> None:
    name, scores, answers = family_run
    sensor = name.split(" ")[0]
    assert len(answers) == 64
    assert {(a["sensor"], a["sensor_source"]) for a in answers} == {(sensor, "told")}
    assert {a["segmentation"]["sensor"] for a in answers} == {sensor}
    assert scores["map_poles"] >= 12 and scores["map_poles_true"] >= 0.9 * scores["map_poles"]
    with_prior = scores["session_1"]
    assert with_prior["scans_posed"] == with_prior["scans"] == 32
    assert with_prior["identification_rate"] >= 0.95 and with_prior["identification_precision"] >= 0.97
    assert with_prior["scans_posed_wrong"] == 0


# the fewest scans of 32 each family's session without priors must pose (none wrong): measured 2026-12-24
# 8 (VLP-16), 18 (HDL-32E), 20 (OS1-128) with the slope-bounded ground and the gap test of detection (8,
# 18 and 25 before them: the OS1-128's map drive no longer maps one streetlight, detected in the same 3 of
# its scans as before (why its candidate is no longer proposed is not found yet), and the five scans by it,
# a global pose and four tracked from it, stand on too few poles); 1, 9 and 23 before
# each sensor's view of a pole and a tracked pose explaining a quarter of the detections. Before a place's
# descriptors had to agree better than chance and a robot of unknown motion was tracked only right after
# its posed scan (README, "Every common LiDAR"), the VLP-16 posed 11, 3 of them 72 m off on a street its map
# lacks: its descriptors seldom tell a place in this sparse town (a scan every 8 m), and no pose is the
# answer there
# With its odometry the VLP-16 finds its poles in windows of 3 scans (93 of the 96): 17 posed, 0.68 of its
# detections of mapped poles identified, against 8 and 0.40 from single scans (measured 2026-12-25)
LEAST_POSED = {"VLP-16": 6, "HDL-32E": 15, "OS1-128": 18, "VLP-16 with odometry": 14}


@pytest.mark.slow
@pytest.mark.parametrize("family_run", RUNS, indirect=True)
def test_without_a_prior_no_scan_is_posed_wrong(
    family_run: tuple[str, dict[str, Any], list[dict[str, Any]]],
) -> None:
    name, scores, _ = family_run
    without = scores["session_2"]
    assert without["scans_posed"] >= LEAST_POSED[name]
    assert without["scans_posed_wrong"] == 0 and without["identified_wrong"] == 0
    assert without["pose_error_median_m"] <= 0.3 and without["yaw_error_median_deg"] <= 2.0
