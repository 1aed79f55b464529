"""/v1/keys, /v1/calibrations, /v1/audit: administration."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from app.admin.keys import issue_key, withdraw_key
from app.admin.schemas import (
    AuditsPublic,
    CalibrationCreate,
    CalibrationPublic,
    EncodersPublic,
    KeyCreate,
    KeyCreated,
    KeyPublic,
    KeysPublic,
    ReembedPublic,
)
from app.admin.service import (
    audit_page,
    calibrate_thresholds,
    encoders_page,
    keys_page,
    latest_calibration,
    reembed_map,
)
from app.core.deps import AdminDep, IdPath, RobotDep, SessionDep, StateDep, WriteSessionDep
from app.core.errors import NotFoundError
from app.core.paging import LimitQuery, OffsetQuery

router = APIRouter(tags=["admin"])


@router.post("/v1/keys", response_model=KeyCreated, status_code=201, tags=["admin"])
def make_key(db: WriteSessionDep, who: AdminDep, body: KeyCreate) -> dict[str, Any]:
    """Create an API key for a robot, an operator or an admin; the key is in this answer only."""
    row, plain = issue_key(db, who.name, body.name, body.role)
    return {**KeyPublic.model_validate(row, from_attributes=True).model_dump(), "key": plain}


@router.get("/v1/keys", response_model=KeysPublic)
def list_keys(
    db: SessionDep, _who: AdminDep, limit: LimitQuery = 100, offset: OffsetQuery = 0
) -> dict[str, Any]:
    """The keys, oldest first (never the keys themselves)."""
    rows, count = keys_page(db, limit, offset)
    return {"data": rows, "count": count}


@router.delete("/v1/keys/{key_id}", response_model=KeyPublic)
def delete_key(db: WriteSessionDep, who: AdminDep, key_id: IdPath) -> Any:
    """Revoke a key: it stops working at once."""
    return withdraw_key(db, who.name, key_id)


@router.post("/v1/calibrations", response_model=CalibrationPublic, status_code=201)
def calibrate_now(state: StateDep, who: AdminDep, body: CalibrationCreate) -> Any:
    """Calibrate thresholds from the unchanged mapped poles, for the running encoder: descriptor drift per
    observation, and the change evidence per pass (held until the next calibration)."""
    return calibrate_thresholds(state, who.name, body.false_alarm_rate)


@router.get("/v1/calibrations/latest", response_model=CalibrationPublic)
def get_calibration(state: StateDep, db: SessionDep, _who: RobotDep) -> Any:
    """The thresholds in force for the running encoder."""
    cal = latest_calibration(db, state.encoder.version)
    if cal is None:
        raise NotFoundError(f"no calibration for encoder {state.encoder.version} yet: POST /v1/calibrations")
    return cal


@router.get("/v1/encoders", response_model=EncodersPublic)
def list_encoders(
    state: StateDep, db: SessionDep, _who: RobotDep, limit: LimitQuery = 100, offset: OffsetQuery = 0
) -> dict[str, Any]:
    """The encoders that made descriptors here, oldest first; ``running`` marks the one this service uses."""
    rows, count = encoders_page(db, limit, offset)
    data = [
        {"id": e.id, "created_at": e.created_at, "meta": e.meta, "running": e.id == state.encoder.version}
        for e in rows
    ]
    return {"data": data, "count": count}


@router.post("/v1/encoders/reembed", response_model=ReembedPublic)
def reembed_now(state: StateDep, who: AdminDep) -> dict[str, Any]:
    """Re-encode the map and all observations with the running encoder from the stored Pole-Images (after
    a model upgrade); calibrate again afterwards."""
    return {"encoder_version": state.encoder.version, **reembed_map(state, who.name)}


@router.get("/v1/audit", response_model=AuditsPublic)
def list_audit(
    db: SessionDep, _who: AdminDep, limit: LimitQuery = 100, offset: OffsetQuery = 0
) -> dict[str, Any]:
    """The audit log, newest first: decisions, calibrations, keys."""
    rows, count = audit_page(db, limit, offset)
    return {"data": rows, "count": count}
