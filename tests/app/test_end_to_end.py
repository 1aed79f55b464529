"""The service end to end over HTTP on the small simulated town: map drive -> first map version ->
calibration -> a session with pose priors -> a session without; and with priors in both revisits, changes
proposed, confirmed, withdrawn and accepted. Floors a little under what was measured."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from harness.service import Keys, run, store_size, summary
from poleimage.client import Client
from poleimage.sim import Dataset
from tests.app.conftest import Service, make_service


@pytest.mark.slow
@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_map_drive_then_two_sessions_identify_poles(
    service: Service, small_dataset: Dataset, tmp_path: Path
) -> None:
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
    versions = keys.robot.get("/v1/map/versions")["data"]
    assert [v["number"] for v in versions] == [1]
    # what the map keeps per pole, read off its SQLite file: every mapped pole's one state with a reference
    store = store_size(tmp_path / "service.db")
    assert store["poles"] == store["pole_states"] == scores["map_poles"]
    # an observation per detection of every scan, the map drive's included
    assert store["observations"] > sum(scores[f"session_{s}"]["detections"] for s in (1, 2))
    assert store["state_bytes_mean"]["descriptor"] == 128 * 4  # float32
    assert 0 < store["state_bytes_mean"]["votes"] < 30 * 30 * 18 * 5  # compressed below a byte per count
    assert store["file_bytes"] >= sum(store["table_bytes_per_pole"].values()) * store["poles"]


PEOPLE = {"pedestrian", "child", "sitting", "cyclist", "motorcyclist", "stroller", "group"}


def _vehicles(ds: Dataset, session: int) -> list[tuple[float, float]]:
    """Where the simulator parked or drove vehicles in one session (nuisance objects that are not people)."""
    objects = json.loads((ds.sessions[session].root / "objects.json").read_text())["objects"]
    return [(o["x"], o["y"]) for o in objects if o["nuisance"] and o["kind"] not in PEOPLE]


# The small town has too few passes to calibrate the change evidence (a calibration needs 50), so its passes
# are judged by the threshold before a calibration: by default the change scorer's own, its 1 % false-alarm
# point. Measured 2026-12-17 evening (region-logreg-863deaea50, default 0.599: 1 % of its training city's
# unchanged passes at any of their judgements; segmenter-341ac5c2d216, default-1b23a16618dc) over both
# revisits: 4 of the 10 observable changes found. The scorer before (region-logreg-02df456138, 0.532 set on
# last scores, 1.5 % of the evaluation city's unchanged passes beyond it as the service judges) found 6 of
# 10: its threshold did not hold its rate, and the town's 4 is what the held rate leaves. At 0.243 (the
# scorer before's point of the volume's old 10.8 %; for this scorer 19.5 % of the evaluation city's
# unchanged passes, recall 0.85) the town gives 10 of 10 and sees confirmation: the second test.
SENSITIVE_THRESHOLD = 0.243


def _scores(service: Service, ds: Dataset) -> tuple[Keys, dict[str, Any]]:
    keys = Keys(*(Client.over(service.client, k) for k in (service.robot, service.operator, service.admin)))
    return keys, run(keys, ds, without_prior=None)  # every session with priors: two revisits


@pytest.fixture
def sensitive_service(database_url: str, tmp_path: Path) -> Iterator[Service]:
    yield from make_service(database_url, tmp_path, change_threshold=SENSITIVE_THRESHOLD)


def _accept_the_best_supported_true_proposal(service: Service, keys: Keys, ds: Dataset) -> None:
    """The best-supported pending proposal at a real change: accepted, it makes map version 2 and the pole's
    new reference."""
    real = [c.position for c in ds.changes if c.session == 1]

    def at_a_real_change(p: dict[str, Any]) -> bool:
        cx, cy = p["evidence"]["regions"][0]["centre"][:2]
        return min(math.hypot(x - cx, y - cy) for x, y, _ in real) <= 2.0

    true = [p for p in keys.robot.changes(kind="changed") if at_a_real_change(p)]
    assert true, "no pending proposal at a real change"
    ch = max(true, key=lambda p: p["support"])
    assert ch["support"] >= 2 and list(ch["passes"].values()).count("supports") >= 2  # confirmed
    assert ch["evidence"]["scans"] >= 2 and 0.0 < ch["evidence"]["compared"] <= 1.0
    picture = service.get(f"/v1/changes/{ch['id']}/evidence.png")
    assert picture.status_code == 200 and picture.content[:8] == b"\x89PNG\r\n\x1a\n"
    done = keys.operator.post(f"/v1/changes/{ch['id']}/accept", {"note": "seen on site"})
    assert done["status"] == "accepted" and done["map_version"] == 2
    history = keys.robot.get(f"/v1/poles/{ch['pole_id']}/history")
    assert [s["version_from"] for s in history["states"]][-2:] == [1, 2]


@pytest.mark.slow
@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_a_lower_threshold_confirms_a_real_change_by_the_second_revisit_and_it_is_accepted(
    sensitive_service: Service, small_dataset: Dataset
) -> None:
    keys, scores = _scores(sensitive_service, small_dataset)
    changes = scores["changes"]
    # measured 10 of 10, 3 false, 1 true and 1 false confirmed, 3 false withdrawn; one false proposal, an
    # added 0.05 m^3 0.8 m from a parked car, is why the default threshold is the scorer's own
    assert changes["observable"] == 10 and changes["found"] >= 8
    # the target set (0.1 m^3 or more, seen within 15 m by 2 scans of a pass): measured 7 of 7
    assert changes["target_observable"] == 7 and changes["target_found"] >= 6
    # each false proposal explained: where, and for `changed` its region and the nearest object of its pass
    false = changes["false_proposals"]
    assert len(false) == changes["false_changed"] + changes["false_new"]
    wrong = [f for f in false if f["kind"] == "changed"]
    tilts = [f for f in false if f["kind"] == "tilted"]  # the town has no tilted pole: each one is false
    assert len(tilts) == changes["false_tilted"] == changes["by_kind"].get("tilted", {}).get("proposed", 0)
    assert len(wrong) + len(tilts) == changes["false_changed"]
    assert all(0.0 < f["region"]["score"] < 1.0 for f in wrong)
    assert all(f["session"] in (1, 2) and f["nearest_object"]["distance_m"] >= 0.0 for f in wrong)
    new = [f for f in false if f["kind"] == "new"]  # a new pole: the nearest object of any later session
    assert len(new) == changes["false_new"] and all(f["nearest_object"]["session"] in (1, 2) for f in new)
    assert changes["false_changed"] <= 5
    assert changes["changed_confirmed"]["true"] >= 1 and changes["changed_confirmed"]["false"] <= 2
    assert changes["withdrawn"]["true"] == 0 and changes["passes_to_confirm_median"] == 2.0
    _accept_the_best_supported_true_proposal(sensitive_service, keys, small_dataset)


@pytest.mark.slow
@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_at_the_scorer_s_own_threshold_changes_are_found_and_parked_cars_are_not(
    service: Service, small_dataset: Dataset
) -> None:
    keys, scores = _scores(service, small_dataset)
    changes = scores["changes"]
    assert changes["observable"] == 10 and changes["found"] >= 4
    assert changes["target_observable"] == 7 and changes["target_found"] >= 2  # measured 2 of 7
    assert changes["false_changed"] <= 1
    assert sum(changes["false_new_by"].values()) == changes["false_new"]
    # every observable change in one size class and one range band (the nearest a scan came to it)
    for key in ("recall_by_size_m3", "recall_by_range_m", "recall_by_change_kind"):
        tally = changes[key].values()
        assert sum(v["observable"] for v in tally) == changes["observable"], key
        assert sum(v["found"] for v in tally) == changes["found"], key
    # the nearest any scan of a later session came to each change (measured: 3, 4, 2 and 1)
    bands = {k: v["observable"] for k, v in changes["recall_by_range_m"].items()}
    assert bands == {"0-5": 3, "5-10": 4, "10-15": 2, "15-20": 1, "> 20": 0}
    tables = summary(scores)
    assert list(tables) == [
        "change proposals",
        "recall by change kind",
        "recall by size (m^3)",
        "recall by range band (nearest scan, m)",
        "identification",
    ]
    assert tables["change proposals"][0] == (
        "recall, observable changes",
        f"{changes['found']} of 10 ({changes['found'] / 10:.3f})",
    )
    s2 = scores["session_2"]
    assert tables["identification"][1] == (
        "session_2, with a prior",
        f"{s2['identification_rate']:.3f} identified, {s2['identification_precision']:.3f} right, "
        f"{s2['scans_posed']} of {s2['scans']} scans posed (median error {s2['pose_error_median_m']:.2f} m, "
        f"{s2['yaw_error_median_deg']:.2f} deg)",
    )
    assert changes["withdrawn"]["true"] == 0
    proposals = keys.robot.changes(kind="changed") + keys.robot.changes(kind="changed", status="withdrawn")
    cars = [xy for s in range(1, len(small_dataset.sessions)) for xy in _vehicles(small_dataset, s)]
    assert len(cars) > 50
    for p in proposals:
        cx, cy = p["evidence"]["regions"][0]["centre"][:2]
        nearest = min(math.hypot(x - cx, y - cy) for x, y in cars)
        assert nearest > 1.5, f"change {p['id']} proposed at a vehicle {nearest:.1f} m away"
    # the robot is told each pass's evidence so far: the scans of the second revisit carry it
    listed = keys.robot.get("/v1/scans", session="session_02", limit=1000)["data"]
    answers = [keys.robot.get(f"/v1/scans/{row['id']}") for row in listed]
    told = [d for a in answers for d in a["detections"] if d["change_score"] is not None]
    assert len(told) >= 50 and all(d["change_threshold"] is not None for d in told)
