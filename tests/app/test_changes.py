"""From an empty map to versions: proposals from uploads, accepted and rejected, the map as it was, history,
conflicting decisions."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from PIL import Image

from tests.app.conftest import Service
from tests.conftest import Drive


def _map_drive(service: Service, drive: Drive, scans: int) -> None:
    for i in range(scans):
        res = service.upload(drive.scan(0, i), drive.meta(0, i), idempotency_key=f"s0-{i}")
        assert res.status_code == 201, res.text


def test_proposals_become_map_versions_and_history(service: Service, small_drive: Drive) -> None:
    _map_drive(service, small_drive, 15)
    pending = service.get("/v1/changes", status="pending", kind="new").json()
    assert pending["count"] >= 4
    ids = [c["id"] for c in pending["data"]]
    assert service.get("/v1/map").json() == {"version": 0, "poles": [], "count": 0}

    # reject one: the map stays, the reason is kept, the pole is not proposed again
    rej = service.post(f"/v1/changes/{ids[0]}/reject", {"reason": "a reflection on a shop window"})
    assert rej.status_code == 200 and rej.json()["status"] == "rejected"
    assert (
        rej.json()["decision_note"] == "a reflection on a shop window"
        and rej.json()["decided_by"] == "operator"
    )
    assert service.get("/v1/map").json()["version"] == 0
    assert service.post(f"/v1/changes/{ids[0]}/reject", {"reason": "again"}).status_code == 409
    assert service.post(f"/v1/changes/{ids[0]}/reject", {"reason": ""}).status_code == 422

    # accept one: version 1 holds exactly that pole
    acc = service.post(f"/v1/changes/{ids[1]}/accept", {"note": "checked on site"})
    assert acc.status_code == 200 and acc.json()["map_version"] == 1
    again = service.post(f"/v1/changes/{ids[1]}/accept", {"note": "twice"})
    assert again.status_code == 409 and "already accepted" in again.json()["detail"]
    v1 = service.get("/v1/map").json()
    assert v1["version"] == 1 and [p["pole_id"] for p in v1["poles"]] == [acc.json()["pole_id"]]

    # accept another without a body (no note): version 2
    bare = service.client.post(f"/v1/changes/{ids[2]}/accept", headers=service.auth(service.operator))
    assert bare.status_code == 200 and bare.json()["map_version"] == 2, bare.text

    # the rest at once: version 3; version 1 reads back as it was
    batch = service.post("/v1/changes/accept", {"kind": "new", "note": "the rest of the map drive"})
    assert batch.status_code == 200 and batch.json()["map_version"] == 3
    assert sorted(batch.json()["accepted"]) == ids[3:]
    assert service.get("/v1/map", version=1).json()["count"] == 1
    assert service.get("/v1/map").json()["count"] == len(ids) - 1
    diff = service.client.get(
        "/v1/map/diff", params={"from": 2, "to": 3}, headers=service.auth(service.robot)
    ).json()
    assert len(diff["added"]) == len(ids) - 3 and diff["removed"] == [] and diff["changed"] == []
    versions = service.get("/v1/map/versions").json()["data"]
    assert [v["number"] for v in versions] == [1, 2, 3] and versions[0]["note"] == "checked on site"
    # no map origin set: no GIS export, and an answer that says how to set one (tests/app/test_geo.py)
    geo = service.get("/v1/map/geojson")
    assert geo.status_code == 409 and "POLEIMAGE_MAP_ORIGIN" in geo.json()["detail"]

    pole_id = acc.json()["pole_id"]
    hist = service.get(f"/v1/poles/{pole_id}/history").json()
    assert hist["pole"]["status"] == "mapped" and hist["pole"]["state"]["version_from"] == 1
    assert [(s["version_from"], s["version_to"]) for s in hist["states"]] == [(1, None)]
    assert [(c["kind"], c["status"], c["decided_by"]) for c in hist["changes"]] == [
        ("new", "accepted", "operator")
    ]
    assert len(hist["observations"]) >= 3 and set(hist["versions"]) == {"1"}
    img = service.get(f"/v1/poles/{pole_id}/image.png")
    # the 80 x 360 image drawn twice its size, with a bearing axis below and a height axis left of it
    assert Image.open(io.BytesIO(img.content)).size == (2 * 360 + 42, 2 * 80 + 34)
    assert img.status_code == 200 and img.content.startswith(b"\x89PNG")
    assert service.get(f"/v1/poles/{pole_id}/image.png", version=0).status_code == 404
    rejected = service.get(f"/v1/poles/{rej.json()['pole_id']}").json()
    assert rejected["status"] == "rejected"
    audit = service.get("/v1/audit", key=service.admin).json()["data"]
    assert {a["action"] for a in audit} == {"accept", "reject"}

    # uploading the same stretch again: mapped poles are identified, nothing is proposed anew
    res = service.upload(small_drive.scan(0, 5), small_drive.meta(0, 5))
    statuses = {d["status"] for d in res.json()["detections"]}
    assert "identified" in statuses
    assert service.get("/v1/changes", status="pending", kind="new").json()["count"] == 0


def test_change_evidence_is_served_as_pictures(service: Service, small_drive: Drive) -> None:
    _map_drive(service, small_drive, 8)
    change = service.get("/v1/changes", status="pending").json()["data"][0]
    detail = service.get(f"/v1/changes/{change['id']}").json()
    assert detail["kind"] == "new" and len(detail["drift_series"]) >= 3
    for name in ("observed", "difference", "drift"):
        res = service.get(detail["images"][name])
        assert res.status_code == 200 and res.headers["content-type"] == "image/png", name
    assert service.get(detail["images"]["reference"]).status_code == 404  # a new pole has no reference yet
    assert service.get(detail["images"]["evidence"]).status_code == 404  # nor a pass compared with one


def test_keys_cli_creates_a_working_key(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from typer.testing import CliRunner

    from app.cli import app
    from app.core.settings import get_settings

    mp = monkeypatch
    mp.setenv("POLEIMAGE_DATA_DIR", str(tmp_path))
    mp.delenv("POLEIMAGE_DATABASE_URL", raising=False)
    get_settings.cache_clear()
    try:
        # no database yet: listing or revoking says where it looked, and makes none
        for args in (["keys", "list"], ["keys", "revoke", "1"]):
            empty = CliRunner().invoke(app, args)
            assert empty.exit_code == 2 and f"no database at {tmp_path / 'poleimage.db'}" in empty.output
        assert not (tmp_path / "poleimage.db").exists()
        made = CliRunner().invoke(app, ["keys", "create", "--name", "robot-1", "--role", "robot"])
        assert made.exit_code == 0, made.output
        assert f"database: sqlite:///{tmp_path / 'poleimage.db'}" in made.output  # which one it used
        key = made.stdout.strip().splitlines()[-1]
        assert key.startswith("pik_")
        listed = CliRunner().invoke(app, ["keys", "list"])
        assert "robot-1" in listed.stdout and key not in listed.stdout
        assert CliRunner().invoke(app, ["keys", "revoke", "1"]).exit_code == 0
        missing = CliRunner().invoke(app, ["keys", "revoke", "7"])
        assert missing.exit_code == 2 and "7" in missing.output
        # several at once (LocalServer's three): --name and --role in pairs, a key a line in their order
        pairs = ["--name", "op", "--role", "operator", "--name", "boss", "--role", "admin"]
        made = CliRunner().invoke(app, ["keys", "create", *pairs])
        assert made.exit_code == 0, made.output
        keys = made.stdout.strip().splitlines()
        assert len(keys) == 2 and all(k.startswith("pik_") for k in keys) and keys[0] != keys[1]
        from app.admin.cli import listing

        rows = [(k["name"], k["role"], k["prefix"]) for k in listing()[1:]]
        assert rows == [("op", "operator", keys[0].split("_")[1]), ("boss", "admin", keys[1].split("_")[1])]
        made = CliRunner().invoke(app, ["keys", "create", "--name", "x", "--name", "y", "--role", "robot"])
        assert made.exit_code == 2 and "--role" in made.output
    finally:
        get_settings.cache_clear()


def _propose(service: Service, pole_id: int, kind: str) -> int:
    """A proposal as the service would raise it, written straight into its database."""
    from sqlalchemy import select

    from app.core.models import Change, Observation
    from app.maps.service import current_state

    state = service.client.app.state.service  # type: ignore[attr-defined]
    with state.writes() as db:
        obs = list(db.scalars(select(Observation.id).where(Observation.pole_id == pole_id)))
        ref = current_state(db, pole_id)
        ch = Change(
            pole_id=pole_id,
            kind=kind,
            status="pending",
            reference_state_id=None if ref is None else ref.id,
            observation_ids=obs[-3:] if kind == "changed" else [],
            description="test",
        )
        db.add(ch)
        db.commit()
        return ch.id


def test_accepting_a_change_or_a_removal_versions_the_pole(service: Service, small_drive: Drive) -> None:
    _map_drive(service, small_drive, 12)
    assert service.post("/v1/changes/accept", {"kind": "new", "note": "first map"}).json()["map_version"] == 1
    poles = service.get("/v1/map").json()["poles"]
    changed, removed = poles[0]["pole_id"], poles[1]["pole_id"]
    old_state = poles[0]["state_id"]

    cid = _propose(service, changed, "changed")
    acc = service.post(f"/v1/changes/{cid}/accept", {"note": "a new bench"})
    assert acc.status_code == 200 and acc.json()["map_version"] == 2
    hist = service.get(f"/v1/poles/{changed}/history").json()
    assert [(s["version_from"], s["version_to"]) for s in hist["states"]] == [(1, 2), (2, None)]
    assert [c["kind"] for c in hist["changes"]] == ["new", "changed"]
    at1 = {p["pole_id"]: p["state_id"] for p in service.get("/v1/map", version=1).json()["poles"]}
    at2 = {p["pole_id"]: p["state_id"] for p in service.get("/v1/map", version=2).json()["poles"]}
    assert at1[changed] == old_state and at2[changed] != old_state
    diff = service.client.get(
        "/v1/map/diff", params={"from": 1, "to": 2}, headers=service.auth(service.robot)
    ).json()
    assert [d["to"]["pole_id"] for d in diff["changed"]] == [changed]

    rid = _propose(service, removed, "removed")
    assert service.post(f"/v1/changes/{rid}/accept", {"note": "pole taken down"}).json()["map_version"] == 3
    assert removed not in {p["pole_id"] for p in service.get("/v1/map").json()["poles"]}
    assert removed in {p["pole_id"] for p in service.get("/v1/map", version=2).json()["poles"]}
    assert service.get(f"/v1/poles/{removed}").json()["status"] == "removed"
    assert [
        d["pole_id"]
        for d in service.client.get(
            "/v1/map/diff", params={"from": 2, "to": 3}, headers=service.auth(service.robot)
        ).json()["removed"]
    ] == [removed]


def test_two_operators_deciding_at_once_one_wins(service: Service, small_drive: Drive) -> None:
    import threading

    _map_drive(service, small_drive, 8)
    cid = service.get("/v1/changes", status="pending").json()["data"][0]["id"]
    barrier = threading.Barrier(4)
    codes: list[int] = []

    def decide(i: int) -> None:
        barrier.wait()
        if i % 2:
            res = service.post(f"/v1/changes/{cid}/accept", {"note": f"operator {i}"})
        else:
            res = service.post(f"/v1/changes/{cid}/reject", {"reason": f"operator {i}"})
        codes.append(res.status_code)

    threads = [threading.Thread(target=decide, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(codes) == [200, 409, 409, 409]
    status = service.get(f"/v1/changes/{cid}").json()["status"]
    versions = service.get("/v1/map/versions").json()["data"]
    assert len(versions) == (1 if status == "accepted" else 0)


def test_a_new_encoder_re_embeds_the_map_from_its_stored_images(
    database_url: str, tmp_path: Path, small_drive: Drive
) -> None:
    import torch

    from poleimage.descriptor.encoder import make_checkpoint
    from poleimage.descriptor.model import EncoderConfig, IrisEncoder
    from tests.app.conftest import make_service

    for old in make_service(database_url, tmp_path):
        _map_drive(old, small_drive, 8)
        assert old.post("/v1/changes/accept", {"kind": "new", "note": "first map"}).status_code == 200
        before = old.get("/v1/map").json()
        observations = len(
            old.get(f"/v1/poles/{before['poles'][0]['pole_id']}/history").json()["observations"]
        )
    torch.manual_seed(5)
    other = tmp_path / "other.pt"
    torch.save(make_checkpoint(IrisEncoder(EncoderConfig())), other)
    for new in make_service(database_url, tmp_path, model_path=other):
        encoders = new.get("/v1/encoders").json()["data"]
        running = [e["id"] for e in encoders if e["running"]]
        assert len(encoders) == 2 and running == [e["id"] for e in encoders][1:]
        # the map's descriptors are the old encoder's: without a prior nothing can be matched by them
        res = new.post("/v1/encoders/reembed", {}, key=new.admin)
        assert res.status_code == 200, res.text
        done = res.json()
        assert done["map_version"] == 2 and done["states"] == before["count"]
        assert done["observations"] >= observations
        now = new.get("/v1/map").json()
        assert {p["encoder_version"] for p in now["poles"]} == set(running)
        assert [p["pole_id"] for p in now["poles"]] == [p["pole_id"] for p in before["poles"]]
        assert new.get("/v1/map", version=1).json() == {**before, "version": 1}
        # the re-embedded states keep their change-evidence references (votes do not depend on the encoder)
        from sqlalchemy import select

        from app.core.models import PoleState

        with new.client.app.state.service.writes() as db:  # type: ignore[attr-defined]
            states = db.scalars(select(PoleState)).all()
            refs = {v: {s.pole_id: s.votes for s in states if s.version_from == v} for v in (1, 2)}
        assert refs[2] == refs[1] and all(v is not None for v in refs[1].values())
        again = new.post("/v1/encoders/reembed", {}, key=new.admin).json()
        assert (again["map_version"], again["states"], again["observations"]) == (0, 0, 0)
        assert new.post("/v1/encoders/reembed", {}, key=new.operator).status_code == 403


def test_a_pending_removal_is_withdrawn_when_the_pole_is_seen_again(
    service: Service, small_drive: Drive
) -> None:
    _map_drive(service, small_drive, 12)
    assert service.post("/v1/changes/accept", {"kind": "new", "note": "first map"}).status_code == 200
    again = service.upload(small_drive.scan(0, 6), small_drive.meta(0, 6)).json()
    seen = [d["pole_id"] for d in again["detections"] if d["status"] == "identified"]
    assert seen
    rid = _propose(service, seen[0], "removed")
    service.upload(small_drive.scan(0, 6), {**small_drive.meta(0, 6), "session": "later"})
    ch = service.get(f"/v1/changes/{rid}").json()
    assert ch["status"] == "withdrawn" and ch["decided_by"] == "service"
    assert "again" in ch["decision_note"] or "returns at its place" in ch["decision_note"]
    assert service.post(f"/v1/changes/{rid}/accept", {"note": "too late"}).status_code == 409
    assert service.get("/v1/changes", status="withdrawn").json()["count"] == 1


def test_a_new_pole_s_proposal_says_what_tells_a_real_pole(service: Service, small_drive: Drive) -> None:
    _map_drive(service, small_drive, 8)
    change = service.get("/v1/changes", status="pending", kind="new").json()["data"][0]
    detail = service.get(f"/v1/changes/{change['id']}").json()
    c = detail["candidate"]
    obs = [service.get(f"/v1/observations/{i}").json() for i in change["observation_ids"]]
    assert c["sightings"] >= len(obs) >= 5 and (c["passes"], c["sessions"]) == (1, 1)
    assert c["height_max_m"] >= c["height_m"] > 0.5
    assert c["nearest_m"] == pytest.approx(min(o["range_m"] for o in obs))
    # a pole of the simulated town stands still: its sightings within a few centimetres of their mean
    assert c["scatter_m"] is not None and c["scatter_m"] < 0.1
    assert c["radius_m"] is not None and 0.0 < c["radius_m"] < 0.5
    assert c["lean_deg"] is None or c["lean_deg"] < 5.0
