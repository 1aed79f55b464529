"""Keys and roles: 401 without a valid key, 403 for the wrong role, revoked keys stop working, and keys are
never stored in clear nor logged."""

from __future__ import annotations

import hashlib
import logging

import pytest
from sqlalchemy import select

from app.core.errors import INVALID_KEY, MISSING_KEY
from app.core.models import ApiKey
from tests.app.conftest import Service


def _altered(key: str) -> str:
    """The key with its last character changed (to another one, whatever it was)."""
    return key[:-1] + ("y" if key.endswith("x") else "x")


def test_no_key_or_a_wrong_key_answers_401(service: Service) -> None:
    res = service.client.get("/v1/poles")
    assert res.status_code == 401 and res.json()["detail"] == MISSING_KEY
    for bad in (
        "nonsense",
        "pik_00000000_guess",
        service.robot[:-1] + ("y" if service.robot.endswith("x") else "x"),
    ):
        res = service.client.get("/v1/poles", headers={"Authorization": f"Bearer {bad}"})
        assert res.status_code == 401 and res.json()["detail"] == INVALID_KEY
    assert service.client.get("/v1/poles", headers={"X-API-Key": service.robot}).status_code == 200


def test_roles_rank_robot_operator_admin(service: Service) -> None:
    body = {"kind": "new", "note": "x"}
    res = service.post("/v1/changes/accept", body, key=service.robot)
    assert res.status_code == 403 and "operator role" in res.json()["detail"]
    assert service.post("/v1/calibrations", {}, key=service.operator).status_code == 403
    assert service.post("/v1/keys", {"name": "r2", "role": "robot"}, key=service.operator).status_code == 403
    assert service.get("/v1/audit", key=service.robot).status_code == 403
    assert service.get("/v1/audit", key=service.admin).status_code == 200


def test_created_key_works_once_revoked_it_does_not(service: Service) -> None:
    made = service.post("/v1/keys", {"name": "robot-7", "role": "robot"}, key=service.admin)
    assert made.status_code == 201
    key = made.json()["key"]
    assert service.get("/v1/poles", key=key).status_code == 200
    assert (
        service.client.delete(
            f"/v1/keys/{made.json()['id']}", headers=service.auth(service.admin)
        ).status_code
        == 200
    )
    assert service.get("/v1/poles", key=key).status_code == 401
    listed = service.get("/v1/keys", key=service.admin).json()["data"]
    assert all("key" not in k and "key_hash" not in k for k in listed)


def test_keys_are_stored_only_as_hashes(service: Service) -> None:
    state = service.client.app.state.service  # type: ignore[attr-defined]
    with state.sessions() as db:
        rows = db.scalars(select(ApiKey)).all()
    stored = {r.key_hash for r in rows} | {r.prefix for r in rows} | {r.name for r in rows}
    by_prefix = {r.prefix: r.key_hash for r in rows}
    for key in (service.robot, service.operator, service.admin):
        assert key not in stored
        # found by its public prefix, kept as the SHA-256 of the whole key
        assert by_prefix[key.split("_")[1]] == hashlib.sha256(key.encode()).hexdigest()


def test_keys_are_never_logged(service: Service, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    made = service.post("/v1/keys", {"name": "robot-9", "role": "robot"}, key=service.admin).json()["key"]
    for key in (
        made,
        service.robot,
        service.robot[:-1] + ("y" if service.robot.endswith("x") else "x"),
        "pik_deadbeef_nonsense",
    ):
        service.get("/v1/poles", key=key)
        service.client.get("/v1/poles", headers={"X-API-Key": key})
    service.post("/v1/changes/accept", {"kind": "new", "note": "x"}, key=service.robot)  # 403
    logged = "\n".join(r.getMessage() for r in caplog.records)
    # the refusals are logged, by the keys' public prefixes and why
    robot_prefix = service.robot.split("_")[1]
    assert f"refused an API key (prefix {robot_prefix}): wrong secret" in logged
    assert "refused an API key (prefix deadbeef): no such key" in logged
    for key in (made, service.robot, service.operator, service.admin):
        secret = key.rsplit("_", 1)[1]
        assert secret not in logged


def test_keys_and_the_audit_log_page_like_every_list(service: Service) -> None:
    for n in range(3):
        assert (
            service.post("/v1/keys", {"name": f"robot-{n}", "role": "robot"}, key=service.admin).status_code
            == 201
        )
    first = service.get("/v1/keys", key=service.admin, limit=2).json()
    rest = service.get("/v1/keys", key=service.admin, limit=2, offset=2).json()
    assert first["count"] == rest["count"] == 6  # the fixture's three and these
    assert [k["name"] for k in first["data"] + rest["data"]] == ["robot", "operator", "admin", "robot-0"]
    audit = service.get("/v1/audit", key=service.admin, limit=1).json()
    assert audit["count"] == 3 and [a["target"] for a in audit["data"]] == ["key:6"]  # newest first
