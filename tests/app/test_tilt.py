"""A pole tilted: its shaft's returns in a pass lean off its axis in the map, and the service proposes a
tilt, later passes confirm it, accepting it makes the lean the map's, and an upright revisit raises
nothing.

The small town has no tilted pole: the passes here are its map drive's scans with one mapped pole's shaft
sheared about its base (what a tilted pole's returns look like, up to what it hides)."""

from __future__ import annotations

import math
from typing import Any

from poleimage.sim import Dataset
from tests.app.conftest import Service
from tests.conftest import Drive


def _pass(service: Service, drive: Drive, session: str, base: tuple[float, float, float] | None) -> None:
    for i in drive.tilt_pass:
        content = drive.scan(0, i) if base is None else drive.sheared(i, base, drive.tilt_deg)
        res = service.upload(content, {**drive.meta(0, i), "session": session})
        assert res.status_code == 201, res.text


def _tilts(service: Service, status: str = "pending") -> list[dict[str, Any]]:
    return list(service.get("/v1/changes", status=status, kind="tilted").json()["data"])


def test_a_tilted_pole_is_proposed_confirmed_and_accepted(
    service: Service, small_dataset: Dataset, small_drive: Drive
) -> None:
    ds, drive = small_dataset, small_drive
    for i in range(drive.map_scans):
        assert service.upload(drive.scan(0, i), drive.meta(0, i)).status_code == 201
    assert service.post("/v1/changes/accept", {"kind": "new"}).status_code == 200
    # the mapped pole nearest the pass's first scan, its lean measured by the map drive
    sensor = ds.sessions[0].poses[0][:2, 3]
    poles = [service.get(f"/v1/poles/{p['pole_id']}").json() for p in service.get("/v1/map").json()["poles"]]
    leaning = [p for p in poles if p["state"]["lean_deg"] is not None]
    assert len(leaning) >= 3
    pole = min(leaning, key=lambda p: math.hypot(p["x"] - sensor[0], p["y"] - sensor[1]))
    assert pole["state"]["lean_deg"] < 2.0  # upright, as the town's poles stand
    base = (pole["x"], pole["y"], pole["z"])

    # an upright revisit proposes no tilt
    _pass(service, drive, "upright", None)
    assert _tilts(service) == []

    # a pass by the tilted pole proposes it: that pole alone, the angle and the way it leans
    _pass(service, drive, "tilted-1", base)
    (tilt,) = _tilts(service)
    ev = tilt["evidence"]
    assert tilt["pole_id"] == pole["id"] and tilt["support"] == 1
    assert tilt["passes"] == {"r1/tilted-1": "supports"}
    # read from the first 5 scans with a lean (11-19 m away: 3.6, 8.2, 5.3, 7.3 and 7.7 degrees)
    assert ev["proposed_by"] == "r1/tilted-1" and ev["scans"] == 5
    assert 5.0 < ev["change_deg"] < drive.tilt_deg + 1.5 and tilt["drift"] == ev["change_deg"]
    assert tilt["threshold"] == 4.0
    assert min(ev["azimuth_deg"], 360.0 - ev["azimuth_deg"]) < 15.0  # toward +x
    assert "leans" in tilt["description"] and "r1/tilted-1" in tilt["description"]
    picture = service.get(f"/v1/changes/{tilt['id']}/evidence.png")
    assert picture.status_code == 200 and picture.content.startswith(b"\x89PNG")

    # a second pass that sees it so confirms it
    _pass(service, drive, "tilted-2", base)
    (tilt,) = _tilts(service)
    assert tilt["passes"] == {"r1/tilted-1": "supports", "r1/tilted-2": "supports"}
    assert tilt["support"] == 2

    # the operator sees it in the console and accepts it: the map's lean is the pole's new one
    signin = service.client.post("/console/signin", data={"key": service.operator}, follow_redirects=False)
    assert signin.status_code == 303
    review = service.client.get(f"/console/changes/{tilt['id']}")
    assert review.status_code == 200 and 'id="tilt"' in review.text and "leans" in review.text
    queue = service.client.get("/console/changes").text
    assert '<span class="kind tilted">tilted</span>' in queue
    acc = service.post(f"/v1/changes/{tilt['id']}/accept", {"note": "leaning after a car hit it"})
    assert acc.status_code == 200, acc.text
    state = service.get(f"/v1/poles/{pole['id']}").json()["state"]
    assert state["change_id"] == tilt["id"] and abs(state["lean_deg"] - drive.tilt_deg) < 1.5

    # the pole straightened again is a tilt of its own, back to upright
    _pass(service, drive, "straightened", None)
    (back,) = _tilts(service)
    assert back["pole_id"] == pole["id"] and back["evidence"]["reference_deg"] > 6.5
    assert abs(back["evidence"]["change_deg"] - drive.tilt_deg) < 1.5 and back["evidence"]["pass_deg"] < 2.0
